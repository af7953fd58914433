"""The residual tests' statistics, peaks and flags, the flag gating and the excitation monitor in
compiled C (``native/detectors.c``).

This module owns compiling (through :func:`runtime.contract.build.build_library`, cached by
content hash like the generated code) and calling the runtime's own detector loop.  It computes
what :func:`runtime.fdi.detectors.evaluate_run` computes with numpy -- the threshold test's
persisted peaks, and the CUSUM, GLR and NIS statistics on the detector grid with their peaks and
persisted flags -- in one pass per column, bit for bit the same numbers (the numpy code stays the
reference: ``evaluate_run(..., compiled=False)``; ``tests/campaign/test_native_detectors.py``
compares both on real runs).  Sizes and columns are arguments read from the manifest by the
caller; the C names no model's parameter or sensor.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

from ..contract.loader import c_ptr

_L, _I, _D, _P = ctypes.c_long, ctypes.c_int, ctypes.c_double, ctypes.c_void_p


@functools.lru_cache(maxsize=1)
def _library() -> ctypes.CDLL:
    """The compiled ``native/detectors.c`` (built once into the cache, loaded once a process)."""
    from ..contract.build import build_library
    lib = ctypes.CDLL(str(build_library("ehafdd_detectors", Path(__file__).parent / "native",
                                        ["detectors.c"])))
    lib.ehafdd_detectors.restype = _I
    lib.ehafdd_detectors.argtypes = [_L, _I, _I, _I, _P, _P, _P, _P, _P, _P, _L, _L, _L, _L, _L,
                                     _L, _D, _D, _L, _L, _P, _P, _P, _P, _P, _P, _P]
    lib.ehafdd_gate_flags.restype = None
    lib.ehafdd_gate_flags.argtypes = [_L, _I, _I, _L, _P, _P, _P, _P, _P, _P, _P, _P]
    lib.ehafdd_noise_blocks.restype = None
    lib.ehafdd_noise_blocks.argtypes = [_L, _I, _P, _L, _P, _P, _P]
    lib.ehafdd_excitation_blocks.restype = None
    lib.ehafdd_excitation_blocks.argtypes = [_L, _I, _P, _L, _L, _I, _L, _P, _P, _L, _P, _P, _L,
                                             _P]
    return lib


def detector_statistics(est: np.ndarray, nis: np.ndarray, idx, nominal, scale, first_invalid,
                        k_warm: int, split: int, n_on_threshold: int, d: int, kw: int,
                        split_g: int, drift: float, dtg: float, glr_window: int,
                        nis_window: int, thresholds: dict, n_on: dict, n_off: dict):
    """Peaks and flags of the threshold, CUSUM, GLR and NIS tests of one run.

    Parameters
    ----------
    est : (n_t, n_e, n_x) ndarray
        Stored estimates, SI (NaN once an estimator diverged).
    nis : (n_t, n_e) ndarray
        Normalised innovation squared at the stored samples (NaN: no update).
    idx, nominal, scale : (n_p,) sequences
        Parameter columns of ``est``, their nominal values, the residual that makes ``z = 1``.
    first_invalid : (n_e,) sequence of int
        First stored sample at which each estimator's flags are invalid (``n_t``: never).
    k_warm, split, n_on_threshold : int
        First stored sample after the warm-up, first at or after the fault start, and the
        threshold test's persistence (stored samples).
    d, kw, split_g : int
        The detector grid (every ``d``-th stored sample), its first sample after the warm-up and
        its first at or after the fault start.
    drift, dtg, glr_window, nis_window
        CUSUM reference value, grid period (s), GLR window (grid samples), NIS window (stored
        samples).
    thresholds, n_on, n_off : dict
        Per test ``cusum``, ``glr``, ``nis``: thresholds per column, persistence and clearing
        in grid samples.

    Returns
    -------
    peaks : dict
        Test -> ``(pre, post)`` arrays, for ``threshold``, ``cusum``, ``glr``, ``nis``.
    flags : dict
        ``cusum``, ``glr``: (n_g, n_p * n_e) bool; ``nis``: (n_g, n_e) bool.
    """
    est = np.ascontiguousarray(est, dtype=np.float64)
    nis = np.ascontiguousarray(nis, dtype=np.float64)
    n_t, n_e, n_x = est.shape
    n_p = len(idx)
    n_pc = n_p * n_e
    n_g = (n_t - 1) // d + 1 if n_t else 0
    idx_a = np.ascontiguousarray(idx, dtype=np.intc)
    nom = np.ascontiguousarray(nominal, dtype=np.float64)
    sc = np.ascontiguousarray(scale, dtype=np.float64)
    bad = np.ascontiguousarray(first_invalid, dtype=np.int_)
    tests = ("cusum", "glr", "nis")
    thr = np.ascontiguousarray(np.concatenate([np.asarray(thresholds[t], dtype=float)
                                               for t in tests]))
    on = np.array([n_on[t] for t in tests], dtype=np.int_)
    off = np.array([n_off[t] for t in tests], dtype=np.int_)
    peaks = np.empty((3, 2, n_pc))
    nis_peaks = np.empty((2, n_e))
    flags = np.empty((2, n_g, n_pc), dtype=np.uint8)
    nis_flags = np.empty((n_g, n_e), dtype=np.uint8)
    got = _library().ehafdd_detectors(n_t, n_e, n_x, n_p, c_ptr(est), c_ptr(nis), c_ptr(idx_a), c_ptr(nom),
                     c_ptr(sc), c_ptr(bad), k_warm, split, n_on_threshold, d, kw, split_g,
                     float(drift), float(dtg), glr_window, nis_window, c_ptr(thr), c_ptr(on),
                     c_ptr(off), c_ptr(peaks), c_ptr(nis_peaks), c_ptr(flags), c_ptr(nis_flags))
    if got != 0:
        raise MemoryError("the compiled detectors could not allocate their work arrays")
    return ({"threshold": (peaks[0, 0], peaks[0, 1]), "cusum": (peaks[1, 0], peaks[1, 1]),
             "glr": (peaks[2, 0], peaks[2, 1]), "nis": (nis_peaks[0], nis_peaks[1])},
            {"cusum": flags[0].view(bool), "glr": flags[1].view(bool),
             "nis": nis_flags.view(bool)})


MAX_CODED_COLUMNS = 64


def gate_flags(flags: np.ndarray, est_of=None, valid: np.ndarray | None = None,
               enabled: np.ndarray | None = None, src=None,
               informed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The flags gated by the estimators' health and the excitation, each row coded as an integer.

    A column reads 0 where its estimator is not live (``valid``); the flag where the sample is
    excited (``enabled``) or the column informed (``informed``: the filter still knows that
    parameter); elsewhere its previous gated value, held (0 before the first row): lost
    excitation neither raises nor clears a flag.

    Parameters
    ----------
    flags : (n_t, width) bool ndarray
        Without ``src``, width = n_cols <= 64.
    est_of : (n_cols,) int, optional
        Estimator of each column (for ``valid``).
    valid : (n_t, n_e) bool ndarray, optional
        Live estimators (default: all).
    enabled : (n_t,) bool ndarray, optional
        Excited samples (default: all).
    informed : (n_t, width) bool ndarray, optional
        Read like ``flags`` (through ``src``).
    src : (n_cols,) int, optional
        The column of ``flags`` each column of the result is read from (default all, in
        order): the compiled loop's (n_t, n_est * n_par) flags are read in D-matrix column order
        without a transposed copy.

    Returns
    -------
    gated : (n_t, n_cols) bool ndarray (a new array)
    code : (n_t,) uint64 ndarray
        ``sum_c gated[:, c] << c``: rows differ exactly where their codes do.
    """
    f = np.ascontiguousarray(flags, dtype=bool)
    n_t, width = f.shape
    sc = None if src is None else np.ascontiguousarray(src, dtype=np.intc)
    n_cols = width if sc is None else len(sc)
    if n_cols > MAX_CODED_COLUMNS:
        raise ValueError(f"flags: at most {MAX_CODED_COLUMNS} columns can be coded, got {n_cols}")
    if sc is not None and n_cols and not (0 <= sc.min() and sc.max() < width):
        raise ValueError(f"internal: src: columns 0 .. {width - 1}, got {sc.min()} .. {sc.max()}")
    out = np.empty((n_t, n_cols), dtype=np.uint8)
    code = np.empty(n_t, dtype=np.uint64)
    if valid is not None:
        v = np.ascontiguousarray(valid, dtype=bool)
        eo = np.ascontiguousarray(est_of, dtype=np.intc)
        n_e = v.shape[1]
    else:
        v, eo, n_e = None, None, 1
    en = None if enabled is None else np.ascontiguousarray(enabled, dtype=bool)
    inf = None if informed is None else np.ascontiguousarray(informed, dtype=bool)
    if inf is not None and inf.shape != f.shape:
        raise ValueError(f"internal: informed: expected {f.shape}, got {inf.shape}")
    _library().ehafdd_gate_flags(n_t, n_cols, n_e, width, c_ptr(sc), c_ptr(f), c_ptr(eo),
                                 c_ptr(v), c_ptr(en), c_ptr(inf), c_ptr(out), c_ptr(code))
    return out.view(bool), code


def changes(code: np.ndarray) -> np.ndarray:
    """Rows ``k >= 1`` whose code differs from row ``k - 1``'s."""
    return np.flatnonzero(code[1:] != code[:-1]) + 1


def noise_blocks(y: np.ndarray, block: int, limit, state: np.ndarray, pos: int) -> int:
    """One chunk of the noise monitor (``native/detectors.c``,
    :class:`runtime.fdi.health.NoiseTracker`): ``state`` (n_c, 5) -- last value, sum, count,
    noisy, level per channel -- updated in place; returns the samples of the current block."""
    y = np.ascontiguousarray(y, dtype=np.float64)
    lim = np.ascontiguousarray(limit, dtype=np.float64)
    if state.dtype != np.float64 or not state.flags.c_contiguous:
        raise ValueError("internal: the noise state must be C-contiguous float64")
    p = ctypes.c_long(int(pos))
    _library().ehafdd_noise_blocks(y.shape[0], y.shape[1], c_ptr(y), int(block), c_ptr(lim),
                                   c_ptr(state), ctypes.byref(p))
    return int(p.value)


EXC_HEAD = 10   # per-input state of the excitation monitor before its ring of blocks


def excitation_state(n_u: int, nb: int) -> np.ndarray:
    """The zeroed carried state of :func:`excitation_blocks`: (n_u, EXC_HEAD + 3 (nb - 1))."""
    return np.zeros((n_u, EXC_HEAD + 3 * (nb - 1)))


def excitation_blocks(u: np.ndarray, k0: int, block: int, nb: int, min_n: int, limit2,
                      state: np.ndarray, pos, warm_n: int) -> tuple[np.ndarray, int]:
    """One chunk of the constant-memory excitation monitor (``native/detectors.c``,
    :class:`runtime.fdi.health.ExcitationMonitor`).

    Parameters
    ----------
    u : (n, n_u) inputs of the chunk (non-finite: missing, the last finite value is held)
    k0 : global index of the chunk's first sample
    block, nb, min_n : samples per block, blocks per window, samples needed
    limit2 : (n_u,) variance limits
    state : (n_u, EXC_HEAD + 3 (nb - 1)) carried state, updated in place
    pos : (n_pos,) ascending chunk positions whose excitation is returned
    warm_n : the count of excited samples counts those at global index >= warm_n

    Returns
    -------
    ok : (n_pos,) bool
    excited : int, excited samples after ``warm_n`` in this chunk
    """
    u = np.ascontiguousarray(u, dtype=np.float64)
    if state.dtype != np.float64 or not state.flags.c_contiguous:
        raise ValueError("internal: the excitation state must be C-contiguous float64")
    p = np.ascontiguousarray(pos, dtype=np.int_)
    lim = np.ascontiguousarray(limit2, dtype=np.float64)
    ok = np.empty(len(p), dtype=np.uint8)
    count = ctypes.c_long(0)
    _library().ehafdd_excitation_blocks(u.shape[0], u.shape[1], c_ptr(u), int(k0), int(block),
                                        int(nb), int(min_n), c_ptr(lim), c_ptr(state), len(p),
                                        c_ptr(p), c_ptr(ok), int(warm_n), ctypes.byref(count))
    return ok.view(bool), int(count.value)
