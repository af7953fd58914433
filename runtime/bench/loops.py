"""The generated bank against its peers, sample by sample: its C loop against the hand-written
floor's (all N samples, and in adjacent pairs of short runs for their ratio), and the per-step
peers (a ctypes call per sample, ``Bank.run`` per sample, and a peer run estimator by
estimator: casadi, numpy, filterpy), each a :class:`~runtime.bench.measure.Method`."""

from __future__ import annotations

import numpy as np

from ..contract.loader import bind, c_ptr
from ..engine.bank import Bank
from .measure import Method, _timed, agreement


def time_c_loops(bank: Bank, floor, u, y, repeats: int) -> dict[str, Method]:
    """The compiled loops over all N samples, repeats interleaved so drift hits all alike."""
    n = len(u)
    big = n + 1                               # store only sample 0: no histories
    methods = {
        "bank": Method("bank", "generated bank, C loop", "bank", n),
        "bank_e1": Method("bank_e1", "generated bank, C loop", "E1", n),
        "floor": Method("floor", "hand-written C floor, C loop", "bank", n),
        "floor_e1": Method("floor_e1", "hand-written C floor, C loop", "E1", n),
    }
    runs = {
        "bank": lambda: bank.run(u, y, decimate=big, keep_P=False),
        "bank_e1": lambda: bank.run(u, y, decimate=big, keep_P=False, estimators=["E1"]),
    }
    if floor is not None:
        runs["floor"] = lambda: floor.run(u, y, decimate=0, active=floor.active())
        runs["floor_e1"] = lambda: floor.run(u, y, decimate=0, active=floor.active(["E1"]))
    keys = list(runs)
    for key in keys:                          # warm-up: caches, page faults, branch predictors
        runs[key]()
    for rep in range(repeats):
        order = keys[rep % len(keys):] + keys[:rep % len(keys)]
        for key in order:
            ns, _ = _timed(runs[key])
            methods[key].ns.append(ns / n)
    return methods


def time_bank_floor_pairs(bank: Bank, floor, u, y, pairs: int) -> list[float]:
    """``ratio_bank_to_floor``: the bank's C loop over the time of the floor's, in ``pairs``
    adjacent pairs of short runs over the same samples (the order alternating), one ratio a pair.

    This VM's speed swings by up to 2x between runs a tenth of a second apart (the C-loop rows:
    the bank 740-1,130 and the floor 505-863 ns per sample in one bench), so a ratio of the
    rows' medians moved from 1.28 to 1.47 between two benches an hour apart; two runs of a few
    milliseconds side by side see the same machine, and the median of 21 to 101 such ratios
    (of 100,000 to 10,000 samples) was 1.28-1.32 in seven runs, idle or with the suite running
    beside them (callgrind's instruction ratio of the two loops is 1.18: docs/performance.md)."""
    n = len(u)
    big = n + 1
    runs = (lambda: bank.run(u, y, decimate=big, keep_P=False),      # as in the C-loop row
            lambda: floor.run(u, y, decimate=0, active=floor.active()))
    for fn in runs:
        fn()
    ratios = []
    for i in range(pairs):
        order = (0, 1) if i % 2 else (1, 0)
        t = {}
        for k in order:
            t[k], _ = _timed(runs[k])
        ratios.append(t[0] / t[1])
    return ratios


def _check_bank_run(run, what: str) -> None:
    if np.any(run.status != 0):
        raise RuntimeError(f"the generated bank diverged on the benchmark data ({what}: status "
                           f"{run.status.tolist()}); the benchmark needs a healthy run")


def time_ctypes_call(bank: Bank, u, y, repeats: int) -> Method:
    """One ctypes call of ``<m>_bank_run`` per sample, state carried: the per-call overhead."""
    meth = Method("ctypes_call", "ctypes call of bank_run per sample", "bank", len(u))
    sig = bank.manifest["functions"]["bank_run"]
    fn = bind(bank.cdll, sig)
    cfg = bank.config
    keep = [np.ascontiguousarray(bank.p, dtype=float), np.ascontiguousarray(cfg.q),
            np.ascontiguousarray(cfg.r), cfg.lo, cfg.hi]
    fixed = {"n": 1, "p": c_ptr(keep[0]), "q": c_ptr(keep[1]), "r": c_ptr(keep[2]),
             "lo": c_ptr(keep[3]), "hi": c_ptr(keep[4]), "active": (1 << len(bank.names)) - 1,
             "decim": 0, "z_hist": None, "P_hist": None, "nu_hist": None, "nis_hist": None}
    names = [a for a, _ in sig["args"]]
    unknown = [a for a in names if a not in fixed and a not in ("u", "y", "state")]
    if unknown:
        meth.reason = f"bank_run has arguments this benchmark does not know: {unknown}"
        return meth
    iu, iy, ist = names.index("u"), names.index("y"), names.index("state")
    du, dy = u.strides[0], y.strides[0]
    u0, y0 = c_ptr(u), c_ptr(y)
    z_off = bank.layout["z"]
    final = None
    for _ in range(repeats):
        st = bank.initial_state()
        args = [fixed.get(a) for a in names]
        args[ist] = c_ptr(st)

        def loop():
            for k in range(len(u)):
                args[iu] = u0 + k * du
                args[iy] = y0 + k * dy
                fn(*args)
        ns, _ = _timed(loop)
        meth.ns.append(ns / len(u))
        final = st[:, z_off:z_off + bank.dims["n_x"]].copy()
    meth.final_z = final
    return meth


def time_bank_api_call(bank: Bank, u, y, repeats: int) -> tuple[Method, np.ndarray]:
    """``Bank.run`` on one sample at a time (the Python API per sample)."""
    meth = Method("bank_api_call", "Bank.run per sample (Python API)", "bank", len(u))
    z = None
    for _ in range(repeats):
        st = bank.initial_state()
        zs = np.empty((len(u), len(bank.names), bank.dims["n_x"]))

        def loop():
            for k in range(len(u)):
                zs[k] = bank.run(u[k:k + 1], y[k:k + 1], state=st, decimate=1, keep_P=False).z[0]
        ns, _ = _timed(loop)
        meth.ns.append(ns / len(u))
        z = zs
    return meth, z


def time_per_estimator(key: str, label: str, runner, bank: Bank, u, y, repeats: int,
                       ref_z, ref_P, finish=None) -> tuple[Method, Method]:
    """A per-step peer run estimator by estimator; returns its bank and E1 records.

    ``runner(e, rows)`` is timed; ``finish(result) -> (z, P)`` (untimed) makes arrays of it.
    """
    rows_of = {e["name"]: e["measurement_indices"] for e in bank.manifest["bank"]}
    whole = Method(key, label, "bank", len(u))
    e1 = Method(f"{key}_e1", label, "E1", len(u))
    per_e: dict[str, list[float]] = {name: [] for name in bank.names}
    results = {}
    for _ in range(repeats):
        for e, name in enumerate(bank.names):
            ns, res = _timed(lambda: runner(e, rows_of[name]))
            per_e[name].append(ns / len(u))
            results[name] = res
    whole.ns = [sum(per_e[name][r] for name in bank.names) for r in range(repeats)]
    e1.ns = list(per_e[bank.names[0]])
    arrays = {name: (finish or (lambda res: res))(res) for name, res in results.items()}
    errs = [agreement(arrays[name][0], ref_z[:, e], arrays[name][1], ref_P[:, e], len(u))
            for e, name in enumerate(bank.names)]
    whole.agree = {"z": max(a["z"] for a in errs), "P": max(a["P"] for a in errs),
                   "over_samples": len(u), "ok": all(a["ok"] for a in errs)}
    e1.agree = errs[0]
    return whole, e1
