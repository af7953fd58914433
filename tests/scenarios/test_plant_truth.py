"""Plants that are not the model, in the compiled truth: each effect against an independent
reference (scipy solve_ivp of the same ODE, the closed-form second-order step response, the
force balance, the ADC grid), and the motivating fact of issue #13: the shipped bank, uncalibrated,
misdiagnoses a fault-free plant that differs from its model by a few per cent."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.io.plant import parse_plant, plant_vector
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study

CMD = (0.5, 0.5, 18.0)


@pytest.fixture(scope="module")
def truth():
    return Truth("eha_truth")


def run(truth, plant: dict, n: int, command=CMD, noise=True, seed=5):
    """Record and truth outputs of ``n`` samples of the plant ``plant`` ([plant] table)."""
    p = plant_vector(parse_plant("plant", plant), truth.manifest)
    carry = truth.start(np.random.SeedSequence(seed), p=p)
    std = None if noise else np.zeros(len(truth.columns))
    rec, out = truth.run(carry, n, command, noise_std=std)
    return rec, out, p


def col(truth, out, name):
    return out[:, truth.outputs.index(name)]


def reference_plant(c: dict):
    """The eha_truth plant written again from its equations (two chambers, square-root orifices,
    leakage, flex seal, friction, end stops, first-order valve), for solve_ivp."""
    def f(_t, s, i_c):
        x, v, P1, P2, i_v = s
        V1 = max(c["Vo"] / 2 + c["A"] * x, 1e-6)
        V2 = max(c["Vo"] / 2 - c["A"] * x, 1e-6)
        k = c["C1g"] * i_v * math.sqrt(2 / c["Ps"])
        if i_v >= 0:
            q1, q2 = k * math.sqrt(max(c["Ps"] - P1, 0)), k * math.sqrt(max(P2, 0))
        else:
            q1, q2 = k * math.sqrt(max(P1, 0)), k * math.sqrt(max(c["Ps"] - P2, 0))
        leak = c["C2g"] * (P1 - P2)
        f_stop = 0.0
        if x > c["stroke"] or x < -c["stroke"]:
            f_stop = c["k_stop"] * (x - math.copysign(c["stroke"], x)) + c["c_stop"] * v
        return [v,
                (c["A"] * (P1 - P2) - c["Ksd_nom"] / c["lT"] ** 2 * x - c["beq"] * v - f_stop) / c["m"],
                c["beta_nom"] / V1 * (q1 - c["A"] * v - leak),
                c["beta_nom"] / V2 * (-q2 + c["A"] * v + leak),
                c["wv"] * (i_c - i_v)]
    return f


def integrate_reference(truth, c: dict, u: np.ndarray, n: int) -> np.ndarray:
    """The plant driven by the truth's held input ``u`` (one value per sample), sample by sample
    with DOP853: states at the sample times, (n, 5)."""
    f = reference_plant(c)
    T = truth.T
    s = np.array(truth.manifest["initial_state"][:5], dtype=float)
    out = np.empty((n, 5))
    for k in range(n):
        out[k] = s
        sol = solve_ivp(f, (k * T, (k + 1) * T), s, method="DOP853", args=(u[k],), rtol=1e-11,
                        atol=[1e-12, 1e-10, 1e-3, 1e-3, 1e-12])
        s = sol.y[:, -1]
    return out


def test_piston_area_changes_the_pressure_as_the_ode_predicts(truth):
    """A +0.5 %: the C truth's recorded pm matches solve_ivp of the same ODE with the plant's A
    to 1e-6 of its range, and differs from the nominal-A prediction by far more."""
    n = 1500                                   # 15 ms from rest: saturated current, then PI
    rec, out, p = run(truth, {"A": {"rel": 0.005}}, n, noise=False)
    u = col(truth, out, "u_true")
    c = dict(zip(truth.constant_names, p))
    assert c["A"] == pytest.approx(1.005 * truth.constant("A"), rel=1e-15)
    ref = integrate_reference(truth, c, u, n)
    pm_c = rec[:, truth.columns.index("pm")]
    scale = np.max(np.abs(pm_c))
    err = np.max(np.abs(pm_c - (ref[:, 2] - ref[:, 3]))) / scale
    assert scale > 1e6 and err < 1e-6
    ref_nominal = integrate_reference(truth, dict(c, A=truth.constant("A")), u, n)
    err_nominal = np.max(np.abs(pm_c - (ref_nominal[:, 2] - ref_nominal[:, 3]))) / scale
    assert err_nominal > 1e-3 > 1000 * err


def test_second_order_valve_step_response_matches_theory(truth):
    """With the controller saturated (a 2 deg step: the current sits at i_rated) the spool
    follows the closed-form step response of wn^2 / (s^2 + 2 zeta wn s + wn^2); its first peak
    is at pi / wd with the overshoot exp(-zeta pi / sqrt(1 - zeta^2))."""
    hz, zeta = 120.0, 0.3
    n = 1500
    _, out, p = run(truth, {"valve_hz": hz, "valve_damping": zeta}, n, command=(2.0, 0.0, 0.0))
    u, i_v = col(truth, out, "u_true"), col(truth, out, "i_v")
    i_rated = truth.constant("i_rated")
    assert np.all(u == i_rated)                # a pure step over the window (precondition)
    wn = 2 * math.pi * hz
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(n) * truth.T
    step = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                          * np.sin(wd * t))
    assert np.max(np.abs(i_v / i_rated - step)) < 1e-8
    k_peak = int(np.argmax(i_v))
    assert abs(k_peak * truth.T - math.pi / wd) <= truth.T
    assert i_v[k_peak] / i_rated - 1 == pytest.approx(math.exp(-zeta * math.pi /
                                                               math.sqrt(1 - zeta ** 2)), rel=1e-4)
    # absent valve_hz: the model's first-order lag wv, and the spool-rate state stays 0
    _, out1, _ = run(truth, {}, n, command=(2.0, 0.0, 0.0))
    wv = truth.constant("wv")
    assert np.max(np.abs(col(truth, out1, "i_v") / i_rated - (1 - np.exp(-wv * t)))) < 1e-8
    assert not np.any(col(truth, out1, "i_v_rate"))


def test_coulomb_force_opposes_the_velocity(truth):
    """The force the plant applies beyond the pressure, seal, friction and stop forces is
    -coulomb_N tanh(v / v_coulomb): recovered from the truth's own trajectory (midpoint of each
    sample) it has the opposite sign of v and the declared magnitude."""
    n = 30000
    _, out, p = run(truth, {"coulomb_N": 600}, n, noise=False)
    c = dict(zip(truth.constant_names, p))
    g = {k: col(truth, out, k) for k in ("x", "v", "P1", "P2", "Ksd")}
    mid = {k: (g[k][1:] + g[k][:-1]) / 2 for k in g}
    accel = np.diff(g["v"]) / truth.T
    rest = (c["A"] * (mid["P1"] - mid["P2"]) - mid["Ksd"] / c["lT"] ** 2 * mid["x"]
            - c["beq"] * mid["v"])
    f_extra = c["m"] * accel - rest
    moving = np.abs(mid["v"]) > 20 * c["v_coulomb"]
    assert moving.sum() > 10000 and (mid["v"][moving] > 0).any() and (mid["v"][moving] < 0).any()
    assert np.all(np.sign(f_extra[moving]) == -np.sign(mid["v"][moving]))
    assert np.abs(f_extra[moving]).mean() == pytest.approx(600, rel=0.01)
    _, out0, p0 = run(truth, {}, 3000, noise=False)          # without it: no extra force
    c0 = dict(zip(truth.constant_names, p0))
    g0 = {k: col(truth, out0, k) for k in ("x", "v", "P1", "P2", "Ksd")}
    m0 = {k: (g0[k][1:] + g0[k][:-1]) / 2 for k in g0}
    extra0 = c0["m"] * np.diff(g0["v"]) / truth.T - (
        c0["A"] * (m0["P1"] - m0["P2"]) - m0["Ksd"] / c0["lT"] ** 2 * m0["x"] - c0["beq"] * m0["v"])
    assert np.max(np.abs(extra0)) < 6.0


def test_quantisation_step_is_range_over_two_to_the_bits(truth):
    """Each quantised channel reads on the grid lo + k (hi - lo) / 2^bits of its declared range,
    within half a step of the unquantised reading; the other channels are untouched."""
    n = 20000
    raw, _, _ = run(truth, {}, n)
    for key, bits in (("pressure_bits", 8), ("lvdt_bits", 10), ("current_bits", 12)):
        rec, _, _ = run(truth, {key: bits}, n)
        for s in truth.manifest["sensors"]:
            j = truth.columns.index(s["column"])
            if s["bits_effect"] != key:
                if key == "pressure_bits":   # pm feeds nothing back: the run is otherwise equal
                    assert np.array_equal(rec[:, j], raw[:, j])
                continue
            lo, hi = s["range"]
            step = (hi - lo) / 2 ** bits
            codes = (rec[:, j] - lo) / step
            assert np.max(np.abs(codes - np.round(codes))) < 1e-6
            levels = np.unique(np.round(codes))
            assert np.min(np.diff(levels)) == 1 and len(levels) > 3
            if key == "pressure_bits":
                assert np.max(np.abs(rec[:, j] - raw[:, j])) <= step / 2 * (1 + 1e-9)


def test_uncalibrated_bank_misdiagnoses_a_fault_free_plant(tmp_path):
    """Issue #13's motivating fact: a fault-free run is diagnosed 'none' on the nominal plant and
    raises a false alarm (diagnosis not 'none') when the valve flow gain C1g is 5 % low."""
    bank = Bank("eha")
    base = {"name": "ff", "duration_s": 0.5, "seed": 1}
    nominal = run_study(parse_scenario(base), tmp_path / "n", figures=False, recording=False,
                        bank=bank)
    plant = run_study(parse_scenario({**base, "plant": {"C1g": {"rel": -0.05}}}), tmp_path / "p",
                      figures=False, recording=False, bank=bank)
    assert nominal["diagnosis"] == "none" and not nominal["false_alarm"]
    assert plant["diagnosis"] != "none" and plant["false_alarm"]
    assert plant["plant"]["constants"]["C1g"]["rel"] == pytest.approx(-0.05)
    assert nominal["plant"]["nominal"] is True


def test_a_campaign_run_simulates_and_records_its_drawn_plant():
    """The campaign hook end to end: a drawn plant reaches the truth (its fault-free run on a
    5 % low C1g is not clean, as above) and the run's record names it."""
    from runtime.io.campaign_file import parse_campaign, plan_runs
    from runtime.studies.campaign import run_one
    from runtime.io.detector_config import parse_detectors
    camp = parse_campaign({"name": "c", "seed": 1, "duration_s": 0.5, "fault_free": {"runs": 1},
                           "plant": {"C1g": {"rel": [-0.05, -0.05]}}})
    spec = plan_runs(camp)[0]
    bank = Bank("eha")
    det = parse_detectors(None, bank.manifest, bank.config.residuals)
    rec = run_one(spec, bank, Truth("eha_truth"), det)
    assert rec["plant"] == {"C1g": {"rel": -0.05}} and rec["error"] is None
    nominal = run_one({**spec, "scenario": {**spec["scenario"], "plant": {}}}, bank,
                      Truth("eha_truth"), det)
    assert nominal["plant"] is None
    assert rec["tests"]["threshold"]["false_alarm"] and rec["tests"]["threshold"]["diagnosis"] != "none"
    assert not nominal["tests"]["threshold"]["false_alarm"]
    assert nominal["tests"]["threshold"]["diagnosis"] == "none"


def test_a_plant_starts_at_its_own_initial_state(truth):
    """The initial state is a function of the plant's constants (generated with the truth): a
    supply 10 % high puts both chambers at its own Ps / 2, not the nominal's."""
    p = plant_vector(parse_plant("plant", {"Ps": {"rel": 0.1}}), truth.manifest)
    st = truth.start(np.random.SeedSequence(1), p=p)["state"]
    names = [s["name"] for s in truth.manifest["states"]]
    assert st[names.index("P1")] == st[names.index("P2")] == pytest.approx(1.1 * truth.constant("Ps") / 2, rel=1e-15)
    nominal = truth.start(np.random.SeedSequence(1))["state"]
    assert np.array_equal(nominal[:len(names)], truth.manifest["initial_state"])


def test_a_truth_whose_constants_were_changed_in_python_is_simulated_as_changed(tmp_path):
    """``Truth.p`` changed by a caller (the Python API's way) is the plant a study runs, with a
    scenario's [plant] applied on top; result.json records the effective differences."""
    from runtime.studies.study import simulate
    bank = Bank("eha")
    tr = Truth("eha_truth")
    tr.p[tr.constant_names.index("C1g")] *= 0.95
    sc = parse_scenario({"name": "s", "duration_s": 0.5, "seed": 1,
                         "plant": {"valve_hz": 120}}, "s")
    data = simulate(sc, bank, tr)
    assert data.plant["constants"]["C1g"]["rel"] == pytest.approx(-0.05)
    assert data.plant["effects"]["valve_hz"]["value"] == 120
    assert data.plant["effects"]["valve_damping"]["default"] is True
    rate = data.truth[:, data.truth_names.index("i_v_rate")]
    assert np.any(rate != 0)                        # the second-order valve ran
    assert data.evaluation.first_flag_at is not None    # and the 5 % low C1g: a false alarm
    nominal = simulate(parse_scenario({"name": "s", "duration_s": 0.5, "seed": 1}, "s"), bank,
                       Truth("eha_truth"))
    assert nominal.evaluation.first_flag_at is None and nominal.plant["nominal"] is True
