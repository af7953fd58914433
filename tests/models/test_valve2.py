"""``eha_valve2``: the servo valve second order, as declared input dynamics, against the textbook
step response; its constants are calibratable and it is ``eha`` everywhere else."""

from __future__ import annotations

import math

import numpy as np
import pytest

from modelgen.derive import symbolic
from modelgen.models import get_model


def _step_response(wn: float, zeta: float, t: np.ndarray) -> np.ndarray:
    """Unit-step response of ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``, underdamped (closed form)."""
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                         * np.sin(wd * t))


def test_input_dynamics_is_the_second_order_valve():
    spec = get_model("eha_valve2")
    assert [q.name for q in spec.input_states] == ["i_v", "i_v_dot"]
    names = [c.name for c in spec.constants]
    p = np.array([c.value for c in spec.constants])
    wn, zeta = 2 * math.pi * 100.0, 0.7            # set apart from the nominals
    p[names.index("valve_wn")], p[names.index("valve_zeta")] = wn, zeta
    step = symbolic.model_functions(symbolic.discrete_model(spec))["model_step"]
    n = 2000                                        # 20 ms at T = 10 us
    run = step.mapaccum("run", n, 2, {})          # accumulates (z, w)
    i_c = 2e-3
    z = np.array([0.0, 0.0, 0.0, 1.0, 1.0])         # at rest, parameters at nominal
    _, W = run(z, np.zeros(2), np.full((1, n), i_c), p)
    W = np.asarray(W)
    t = np.arange(1, n + 1) * spec.T
    # forward Euler at T: 0.16 % of the step (a 5 % error of wn or 7 % of zeta: 3.5 %, 3.1 %)
    assert np.max(np.abs(W[0] / i_c - _step_response(wn, zeta, t))) < 3e-3
    # the rate state is the derivative of the spool position
    assert np.allclose(np.diff(W[0]) / spec.T, W[1, :-1], rtol=0,
                       atol=1e-9 + 1e-6 * np.abs(W[1]).max())
    assert W[0, -1] / i_c == pytest.approx(1.0, abs=1e-3)


def test_it_is_eha_with_the_valve_constants_calibratable():
    eha, v2 = get_model("eha"), get_model("eha_valve2")
    assert [c.name for c in v2.calibratable()] == ["m", "A", "Vo", "beq", "C1g", "C2g",
                                                   "valve_wn", "valve_zeta", "Fc"]
    assert "wv" not in {c.name for c in v2.constants}
    for c in v2.calibratable():
        lo, hi = c.calibrate
        assert lo <= c.value <= hi
    # same states, parameters, bank, tuning and shared constants as eha
    assert [q.name for q in v2.estimator_states] == [q.name for q in eha.estimator_states]
    assert [(e.name, e.measurements) for e in v2.bank] == [(e.name, e.measurements)
                                                           for e in eha.bank]
    shared = {c.name: c.value for c in eha.constants if c.name != "wv"}
    assert {c.name: c.value for c in v2.constants if c.name in shared} == shared
    assert v2.tuning["filter"] == eha.tuning["filter"]
    assert v2.tuning["residuals"] == eha.tuning["residuals"]
    # the nominal valve has the group delay of eha's first-order lag (2 zeta / wn = 1 / wv)
    assert 2 * v2.constant("valve_zeta").value / v2.constant("valve_wn").value == \
        pytest.approx(1 / eha.constant("wv").value, rel=0.01)
