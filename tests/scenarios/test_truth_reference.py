"""The compiled truth equals, bit for bit, its own CasADi functions stepped in Python.

The reference is written again from the loop's definition (modelgen/truth.py: the module notes
and the sim template): xoshiro256** and Box-Muller on Python integers and ``math``, the schedules,
the sensor faults, the ADC, the feedback hold, and the CasADi functions ``sensors``,
``controller`` and ``rk4`` of the spec evaluated by CasADi's own virtual machine, sample by
sample.  Every recorded reading, every truth output and the carried state must be *equal*
(``==`` on the bits, NaN where a dropout leaves one): the truth's generated C may be rewritten for
speed (inlined helpers, one sensor read fewer, tables hoisted out of the loop) only as long as not
one result changes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from modelgen.models import TRUTH_MODELS
from modelgen.truth import truth_functions
from runtime.engine.truth import Schedule, SensorFault, Truth

MASK = (1 << 64) - 1
N_FIRST, N_SECOND = 260, 140            # two chunks: the carried state must resume exactly
COMMAND = (0.5, 0.5, 18.0)


class Noise:
    """xoshiro256** with Box-Muller, both variates used: the generated C's noise."""

    def __init__(self, words):
        self.s = [int(w) for w in words[:4]]
        self.cached = None

    def _next(self) -> int:
        s = self.s
        rotl = lambda x, k: ((x << k) | (x >> (64 - k))) & MASK  # noqa: E731
        result = (rotl((s[1] * 5) & MASK, 7) * 9) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
        return result

    def _uniform(self) -> float:
        return ((self._next() >> 11) + 1) * (1.0 / 9007199254740992.0)

    def normal(self) -> float:
        if self.cached is not None:
            z, self.cached = self.cached, None
            return z
        a = math.sqrt(-2.0 * math.log(self._uniform()))
        b = 6.283185307179586 * self._uniform()
        self.cached = a * math.sin(b)
        return a * math.cos(b)


def reference_run(spec, manifest, p, carry, n, command, faults, schedules, noise_std, noise, mem):
    """``n`` samples of the loop from ``carry`` (state list, updated): (rec (n, n_ch), truth)."""
    fns = truth_functions(spec)
    sensors, controller, rk4 = fns["sensors"], fns["controller"], fns["rk4"]
    lay = manifest["state_layout"]
    cols = [s["column"] for s in manifest["sensors"]]
    n_ch, n_s, n_f = len(cols), len(manifest["states"]), len(faults)
    fb_ch = cols.index(manifest["feedback"])
    in_ch = sensors.jac_sparsity(0, 1).row()[0]     # the channel that reads the input u
    names = manifest["constants"] + manifest["effects"]
    theta_idx = [[c["name"] for c in manifest["constants"]].index(s["nominal_constant"])
                 for s in manifest["scheduled"]]
    bits_idx = {e["name"]: e["index"] for e in manifest["effects"]}
    adc = []
    for s in manifest["sensors"]:
        bits = p[bits_idx[s["bits_effect"]]] if s["bits_effect"] else 0.0
        adc.append((s["range"], bits))
    assert len(names) == len(p)
    gain = manifest["command"]["reference_gain"]
    fb_faulted = any(f.channel == fb_ch and f.feedback for f in faults)

    def quantise(ch, m):
        rng, bits = adc[ch]
        if rng is None or math.isnan(m) or not bits > 0.0:
            return m
        lo, hi = rng
        levels = math.ldexp(1.0, int(bits))
        step = (hi - lo) / levels
        code = float(math.floor((m - lo) / step + 0.5))
        code = min(max(code, 0.0), levels - 1.0)
        return lo + code * step

    def apply_faults(ch, m, t):
        for i, f in enumerate(faults):
            if f.channel != ch or t < f.start or t >= f.end:
                continue
            if f.mode == 0:
                m = 0.0
            elif f.mode == 1:
                if math.isnan(mem[i]):
                    mem[i] = mem[n_f + ch]
                m = mem[i]
            elif f.mode == 2:
                m += f.value
            elif f.mode == 3:
                m *= f.value
            elif f.mode == 4:
                m += f.value * (t - f.start)
            elif f.mode == 5:
                m += f.value * noise.normal()
            elif f.mode == 6:
                m = math.nan
        return m

    st = carry
    rec, out = np.empty((n, n_ch)), []
    for k in range(n):
        kg = int(st[lay["k"]])
        t = kg * manifest["T"]
        r = gain * (command[0] + command[1] * math.sin(command[2] * t))
        theta = [p[i] for i in theta_idx]
        for s in schedules:
            if t < s.t0:
                theta[s.parameter] = s.v0
            elif t >= s.t1 or s.t1 <= s.t0:
                theta[s.parameter] = s.v1
            else:
                theta[s.parameter] = s.v0 + (s.v1 - s.v0) * (t - s.t0) / (s.t1 - s.t0)
        xs = st[:n_s]
        y = np.asarray(sensors(xs, st[lay["u_hold"]], theta, p)).ravel()
        meas, faulted = [0.0] * n_ch, [0.0] * n_ch
        for c in range(n_ch):
            if c != in_ch:
                meas[c] = float(y[c]) + noise_std[c] * noise.normal()
                faulted[c] = apply_faults(c, meas[c], t)
        fb = quantise(fb_ch, faulted[fb_ch] if fb_faulted else meas[fb_ch])
        if math.isfinite(fb):
            st[lay["fb_hold"]] = fb
        else:
            fb = st[lay["fb_hold"]]
        u_new, integ_new = (float(v) for v in controller(fb, r, st[lay["integ"]], p))
        st[lay["u_hold"]], st[lay["integ"]] = u_new, integ_new
        y = np.asarray(sensors(xs, u_new, theta, p)).ravel()
        meas[in_ch] = float(y[in_ch]) + noise_std[in_ch] * noise.normal()
        faulted[in_ch] = apply_faults(in_ch, meas[in_ch], t)
        for c in range(n_ch):
            mem[n_f + c] = meas[c]
            rec[k, c] = quantise(c, faulted[c])
        out.append([*xs, *theta, u_new, r])
        st[:n_s] = [float(v) for v in np.asarray(rk4(xs, u_new, theta, p)).ravel()]
        st[lay["k"]] = kg + 1
    return rec, np.array(out)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.uint64)


@pytest.mark.parametrize("model", sorted(TRUTH_MODELS))
def test_compiled_truth_equals_its_casadi_functions_bit_for_bit(model):
    truth = Truth(model)
    spec = TRUTH_MODELS[model]()
    m = truth.manifest
    names = truth.constant_names + [e["name"] for e in truth.effects]
    cols = truth.columns
    fb = cols.index(m["feedback"])
    p = truth.p.copy()
    p[names.index("valve_hz")] = 150.0           # the second-order valve
    p[names.index("coulomb_N")] = 300.0
    p[names.index(m["sensors"][fb]["bits_effect"])] = 12.0
    p[names.index(m["sensors"][1]["bits_effect"])] = 10.0
    T = truth.T
    u_ch = truth_functions(spec)["sensors"].jac_sparsity(0, 1).row()[0]
    other = next(c for c in range(len(cols)) if c not in (fb, u_ch))
    faults = [SensorFault(fb, 2, 40 * T, 90 * T, 2e-4, feedback=True),        # bias, fed back
              SensorFault(fb, 6, 120 * T, 135 * T, 0.0, feedback=True),       # dropout: hold
              SensorFault(other, 5, 30 * T, 200 * T, 3e4),                     # noise
              SensorFault(other, 1, 210 * T, 300 * T, 0.0),                    # stuck
              SensorFault(other, 4, 320 * T, 380 * T, 1e8),                    # drift
              SensorFault(u_ch, 3, 50 * T, 150 * T, 1.05)]                       # gain
    beta = truth.constant("beta_nom")
    schedules = [Schedule(truth.scheduled.index("beta"), 100 * T, 220 * T, beta, 0.6 * beta)]
    carry = truth.start(np.random.SeedSequence(17), p=p)
    state = [float(v) for v in carry["state"]]
    noise = Noise(carry["rng"])
    mem = [math.nan] * len(faults) + [0.0] * len(cols)

    got, want = [], []
    for n in (N_FIRST, N_SECOND):
        got.append(truth.run(carry, n, COMMAND, faults, schedules))
        want.append(reference_run(spec, m, list(p), state, n, COMMAND, faults, schedules,
                                  list(truth.noise_std), noise, mem))
    rec, out = (np.concatenate(x) for x in zip(*got))
    rec_ref, out_ref = (np.concatenate(x) for x in zip(*want))
    assert np.isnan(rec[:, fb]).sum() == 15                     # the dropout left no sample
    lo, hi = m["sensors"][fb]["range"]
    codes = (rec[:, fb][~np.isnan(rec[:, fb])] - lo) / ((hi - lo) / 2 ** 12)
    assert np.all(np.abs(codes - np.round(codes)) < 1e-6)       # on the 12-bit ADC's grid
    assert np.any(out[:, truth.outputs.index("i_v_rate")] != 0)     # the second-order valve ran
    np.testing.assert_array_equal(bits(rec), bits(rec_ref))
    np.testing.assert_array_equal(bits(out), bits(out_ref))
    np.testing.assert_array_equal(bits(carry["state"]), bits(state))
    np.testing.assert_array_equal(bits(carry["mem"]), bits(mem))
