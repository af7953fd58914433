"""Running the compiled truth (reference) simulation with sensor and process faults.

The loop over samples is in C (``<truth>_run``); this module translates fault descriptions into the
records the C expects, seeds the noise generator from a numpy SeedSequence, and carries the state
between chunks so long runs are simulated chunk by chunk without holding every sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ManifestError
from ..contract.loader import bind, c_ptr, load_library


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault in the truth's terms: channel index, mode index, times (s), value."""

    channel: int
    mode: int
    start: float
    end: float
    value: float
    feedback: bool = False


@dataclass(frozen=True)
class Schedule:
    """A scheduled parameter: index, ramp from v0 at t0 to v1 at t1 (t1 == t0 is a step)."""

    parameter: int
    t0: float
    t1: float
    v0: float
    v1: float


class Truth:
    """A loaded truth model.

    Parameters
    ----------
    model : str
        Truth model folder in ``generated/`` (e.g. ``eha_truth``).
    """

    def __init__(self, model: str = "eha_truth", library=None):
        self.cdll, self.manifest, self.library_path = load_library(model, library)
        m = self.manifest
        self.model = model
        self.T = m["T"]
        self.columns = [s["column"] for s in m["sensors"]]
        self.targets = [s["target"] for s in m["sensors"]]
        self.noise_std = np.array([s["noise_std"] for s in m["sensors"]], dtype=float)
        self.constant_names = [c["name"] for c in m["constants"]]
        # the run-time vector p: the constants, then the unmodelled effects (each at the value
        # that leaves it off) -- see modelgen/truth.py and the manifest's "effects"
        self.effects = list(m.get("effects", []))
        self.p = np.array([c["value"] for c in m["constants"]]
                          + [e["absent"] for e in self.effects], dtype=float)
        self.outputs = m["truth_outputs"]
        self.scheduled = [s["name"] for s in m["scheduled"]]
        self.reference_name = (m.get("reference") or {}).get("name")
        self._run = bind(self.cdll, m["functions"]["run"])
        init = m["functions"].get("initial_state")
        self._initial = bind(self.cdll, init) if init else None

    def constant(self, name: str) -> float:
        """The value of the truth's plant constant ``name`` (SI), as the truth runs it."""
        return float(self.p[self.constant_names.index(name)])

    def reference(self, k0: int, n: int, command) -> np.ndarray:
        """The controller's reference at samples ``k0 .. k0 + n - 1``, SI: (n,) ndarray.

        ``r[k] = reference_gain * (offset + amplitude * sin(omega * k * T))``, as the generated
        loop computes it (the manifest's ``reference``); ``command`` as for :meth:`run`.
        """
        offset, amplitude, omega = command
        t = np.arange(k0, k0 + n, dtype=np.int64) * self.T
        return self.manifest["command"]["reference_gain"] * (offset + amplitude * np.sin(omega * t))

    def signals(self, names, rec: np.ndarray, k0: int, command) -> np.ndarray:
        """Columns ``names`` of a chunk: sensor columns of ``rec`` (from :meth:`run`, starting at
        sample ``k0``) or the known reference (``reference_name``); (n, len(names)) ndarray."""
        out = np.empty((rec.shape[0], len(names)))
        for j, name in enumerate(names):
            if name in self.columns:
                out[:, j] = rec[:, self.columns.index(name)]
            elif name == self.reference_name:
                out[:, j] = self.reference(k0, rec.shape[0], command)
            else:
                known = self.columns + ([self.reference_name] if self.reference_name else [])
                raise ManifestError(f"{name!r}: the truth model {self.model} records "
                                    f"{', '.join(known)}; a bank input or measurement must be "
                                    "named after one of them (regenerate the model)")
        return out

    def start(self, seed_sequence: np.random.SeedSequence, p=None):
        """Fresh carried state: plant state, controller, sample counter, RNG, fault memory.

        ``p`` is the plant: ``len(constant_names)`` constants (the effects off), or the whole
        run-time vector (constants then effects, as :func:`runtime.io.plant.plant_vector` makes it);
        default the nominal plant :attr:`p`.
        """
        lay = self.manifest["state_layout"]
        st = np.zeros(lay["length"])
        st[:len(self.manifest["initial_state"])] = self.manifest["initial_state"]
        rng = np.zeros(self.manifest["rng_words"], dtype=np.uint64)
        rng[:4] = seed_sequence.generate_state(4, dtype=np.uint64)
        if not rng[:4].any():
            rng[0] = 1
        if p is None:
            p = self.p.copy()
        else:
            p = np.array(p, dtype=float).ravel()
            if p.size == len(self.constant_names):
                p = np.concatenate([p, self.p[p.size:]])
            if p.size != self.p.size:
                raise ValueError(f"p: expected {len(self.constant_names)} constants or "
                                 f"{self.p.size} values (constants and effects) for "
                                 f"{self.model}, got {p.size}")
        if self._initial is not None:       # the plant's own initial state (e.g. its Ps / 2)
            xs = np.empty(len(self.manifest["initial_state"]))
            self._initial(c_ptr(p), c_ptr(xs))
            st[:xs.size] = xs
        return {"state": st, "rng": rng, "p": p}

    def run(self, carry, n: int, command, faults=(), schedules=(), noise_std=None,
            decimate: int = 1, keep_truth: bool = True):
        """Simulate ``n`` samples from ``carry``; return ``(recording (n, n_ch), truth or None)``.

        ``command`` is ``(offset, amplitude, omega_rad_s)`` in the manifest's command unit.
        """
        m = self.manifest
        cmd = np.array([m["command"]["reference_gain"], *command], dtype=float)
        f = np.array([[x.channel, x.mode, x.start, x.end, x.value, float(x.feedback)]
                      for x in faults], dtype=float).reshape(-1, 6)
        s = np.array([[x.parameter, x.t0, x.t1, x.v0, x.v1] for x in schedules],
                     dtype=float).reshape(-1, 5)
        if "mem" not in carry:
            carry["mem"] = np.concatenate([np.full(len(f), np.nan), np.zeros(len(self.columns))])
        noise = np.ascontiguousarray(self.noise_std if noise_std is None else noise_std, dtype=float)
        rec = np.empty((n, len(self.columns)))
        st = carry["state"]
        k0 = int(st[m["state_layout"]["k"]])
        first = (-k0) % decimate
        n_out = 0 if (not keep_truth or first >= n) else (n - 1 - first) // decimate + 1
        truth = np.empty((n_out, len(self.outputs))) if keep_truth else None
        got = self._run(n, c_ptr(carry["p"]), c_ptr(cmd), c_ptr(s), len(s), c_ptr(f), len(f),
                        c_ptr(noise), c_ptr(st), c_ptr(carry["rng"]), c_ptr(carry["mem"]),
                        c_ptr(rec), decimate if keep_truth else 0, c_ptr(truth))
        if got < 0:
            raise FloatingPointError(f"truth simulation became non-finite at sample {k0 - got - 1}")
        return rec, truth
