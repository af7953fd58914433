"""The bank's peers in ``ehafdd bench``: the hand-written floor and the numpy and filterpy EKFs
(benchmark code of a source checkout, ``benchmarks/eha_peers.py`` and
``benchmarks/floor_eha.c``, imported by path), and the generated steps called through
``casadi.external``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from ..contract.build import build_library
from ..contract.loader import c_ptr, generated_dir
from ..engine.bank import Bank


def benchmarks_dir() -> Path:
    """``$EHAFDD_BENCHMARKS_DIR``, else ``benchmarks/`` of the source checkout."""
    env = os.environ.get("EHAFDD_BENCHMARKS_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "benchmarks"


def load_peers():
    """The hand-written peers (``benchmarks/eha_peers.py``: numpy and filterpy EKFs, the C floor),
    imported by path; ``FileNotFoundError`` without a source checkout."""
    import importlib.util
    path = benchmarks_dir() / "eha_peers.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: the peers are benchmark code of a source "
                                "checkout (set EHAFDD_BENCHMARKS_DIR to its benchmarks/)")
    if "ehafdd_eha_peers" in sys.modules:
        return sys.modules["ehafdd_eha_peers"]
    spec = importlib.util.spec_from_file_location("ehafdd_eha_peers", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["ehafdd_eha_peers"] = module
    spec.loader.exec_module(module)
    return module


def floor_bank(bank: Bank):
    """The hand-written floor for ``bank`` (see :func:`load_peers`)."""
    return load_peers().FloorBank(bank, build_library, c_ptr)


def casadi_steps(bank: Bank) -> tuple[dict, str]:
    """``casadi.external`` of each estimator's full-measurement step; returns ``(functions, note)``.

    The bank's library holds its own emitted steps (static, not CasADi's calling convention), so
    ``casadi.external`` finds no ``<m>_<e>_step_m<mask>`` there; the generated ``<m>_casadi.c``
    (CasADi's code of the same steps) is then compiled alone with ``-Dcasadi_int=long long``
    (casadi reads 64-bit sparsity patterns) for this peer; nothing is generated.
    """
    import casadi

    m = bank.manifest
    names = {e["name"]: f"{bank.model}_{e['name'].lower()}_step_m{2 ** len(e['measurements']) - 1}"
             for e in m["bank"]}
    try:
        return {e: casadi.external(s, str(bank.library_path)) for e, s in names.items()}, \
            f"casadi.external on the bank library {bank.library_path.name}"
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1]
    src = generated_dir() / bank.model / f"{bank.model}_casadi.c"
    if not src.is_file():
        raise FileNotFoundError(f"casadi.external failed on the bank library ({first}) and "
                                f"{src} is not there to rebuild")
    lib = build_library(f"{bank.model}_casadi_ext", src.parent, [src.name],
                        extra_flags=("-Dcasadi_int=long long",))
    return {e: casadi.external(s, str(lib)) for e, s in names.items()}, \
        (f"not in the bank library ({first}): CasADi's own {src.name} built with "
         f"-Dcasadi_int='long long' ({lib.name})")


def casadi_run(fn, bank: Bank, e: int, u, y):
    """Call one generated step per sample through casadi; returns the lists of DM z and P.

    As a casadi user would: constants as DM once, the state carried as the DM outputs, the
    measurements converted to DM once and sliced per step (a numpy-to-DM conversion per step
    would add about 14 us).
    """
    import casadi

    cfg = bank.config
    DM = casadi.DM
    p, q, r = DM(bank.p), DM(cfg.q[e]), DM(cfg.r[e])
    lo, hi = DM(cfg.lo), DM(cfg.hi)
    z, P, w = DM(cfg.z0[e]), DM(cfg.p0[e]), DM(np.zeros(max(bank.dims["n_w"], 1)))
    n = len(u)
    Y = DM(np.ascontiguousarray(y.T))          # converted once; one column per step
    zs, Ps = [z], [P]
    for k in range(1, n):
        out = fn(z, P, w, float(u[k - 1, 0]), Y[:, k], p, q, r, lo, hi)
        z, P, w = out[0], out[1], out[2]
        zs.append(z)
        Ps.append(P)
    return zs, Ps


def casadi_histories(result) -> tuple[np.ndarray, np.ndarray]:
    """The DM histories of :func:`casadi_run` as arrays (outside the timed loop)."""
    zs, Ps = result
    return (np.array([np.asarray(v.full()).ravel() for v in zs]),
            np.array([np.asarray(v.full()) for v in Ps]))
