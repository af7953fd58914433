"""Recordings as a test stand writes them: column maps and units, sample periods that are a
multiple of T, jitter and gaps in the time stamps, and the model-rate rows the bank is fed.
Pure (no compiler)."""

import math

import numpy as np
import pytest

from runtime.errors import RecordingError
from runtime.io.columns import (UNITS, column_map_from_options, parse_column_option,
                                resolve_columns)
from runtime.io.recording import JITTER_TOLERANCE, read_recording, to_model_rate

T = 1e-5
SIGNALS = {"i_c": "A", "x": "m", "pm": "Pa"}


def write(path, t, rows, header="t,i_c,x,pm"):
    lines = [header] + [",".join(repr(float(v)) for v in (tk, *r)) for tk, r in zip(t, rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


def signals(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.normal(0, 1e-3, n), rng.normal(0, 1e-3, n),
                            rng.normal(0, 1e6, n)])


# -- units and column maps ---------------------------------------------------------------------

def test_unit_factors_against_their_definitions():
    """Independent definitions: 1 psi = 1 lbf/in^2 = 0.45359237 kg * 9.80665 m/s^2 / (0.0254 m)^2;
    1 kgf/cm^2 = 9.80665 N / 1e-4 m^2; 1 bar = 1e5 Pa; 1 deg = pi/180 rad."""
    assert UNITS["psi"] == ("Pa", pytest.approx(0.45359237 * 9.80665 / 0.0254 ** 2, rel=1e-14))
    assert UNITS["psi"][1] == pytest.approx(6894.757, abs=1e-3)
    assert UNITS["kgf/cm^2"] == ("Pa", pytest.approx(98066.5, rel=1e-15))
    assert UNITS["bar"] == ("Pa", 1e5) and UNITS["MPa"] == ("Pa", 1e6) and UNITS["Pa"] == ("Pa", 1.0)
    assert UNITS["mm"] == ("m", 1e-3) and UNITS["um"] == ("m", 1e-6) and UNITS["m"] == ("m", 1.0)
    assert UNITS["mA"] == ("A", 1e-3) and UNITS["A"] == ("A", 1.0)
    assert UNITS["deg"] == ("rad", pytest.approx(math.pi / 180, rel=1e-15))
    assert UNITS["ms"] == ("s", 1e-3)


def test_a_unit_that_does_not_fit_is_refused_naming_the_column():
    with pytest.raises(RecordingError) as err:
        resolve_columns({"x": {"column": "lvdt", "unit": "bar"}}, {"t": "s", **SIGNALS}, "map.toml")
    msg = str(err.value)
    assert "map.toml: x (column 'lvdt'): unit 'bar' is in Pa, but x is in m" in msg
    assert "use one of m, cm, mm, um" in msg
    with pytest.raises(RecordingError, match=r"pm \(column 'dp'\): unknown unit 'atm'; for Pa"):
        resolve_columns({"pm": {"column": "dp", "unit": "atm"}}, {"t": "s", **SIGNALS})
    with pytest.raises(RecordingError, match="'y' is not a signal of this bank; map t, i_c, x, pm"):
        resolve_columns({"y": {"column": "a"}}, {"t": "s", **SIGNALS})
    with pytest.raises(RecordingError, match="x and pm are both read from column 'a'"):
        resolve_columns({"x": {"column": "a"}, "pm": {"column": "a"}}, {"t": "s", **SIGNALS})
    with pytest.raises(RecordingError, match="deg"):   # an angle unit for a position
        resolve_columns({"x": {"unit": "deg"}}, {"t": "s", **SIGNALS})


def test_command_line_columns(tmp_path):
    assert parse_column_option("x=lvdt_mm:mm") == ("x", {"column": "lvdt_mm", "unit": "mm"})
    assert parse_column_option("pm=:bar") == ("pm", {"unit": "bar"})
    assert parse_column_option("i_c=coil") == ("i_c", {"column": "coil"})
    for bad, needle in (("x", "SIGNAL=COLUMN"), ("=a:mm", "no signal name"), ("x=a:", "no unit")):
        with pytest.raises(RecordingError, match=needle):
            parse_column_option(bad)
    f = tmp_path / "map.toml"
    f.write_text('x = { column = "lvdt_mm", unit = "mm" }\npm = { column = "dp", unit = "MPa" }\n')
    cmap = column_map_from_options(str(f), ["pm=dp_bar:bar"])     # replaces the file's entry
    assert cmap == {"x": {"column": "lvdt_mm", "unit": "mm"},
                    "pm": {"column": "dp_bar", "unit": "bar"}}
    assert column_map_from_options(None, None) is None
    f.write_text('x = { column = "lvdt_mm", units = "mm" }\n')
    with pytest.raises(RecordingError, match="map.toml: x: unknown key 'units'"):
        column_map_from_options(str(f), None)


def test_mapped_columns_and_units_are_read_in_si(tmp_path):
    n = 50
    si = signals(n)
    t = np.arange(n) * 10 * T
    eng = np.column_stack([si[:, 0] * 1e3, si[:, 1] * 1e3, si[:, 2] / 1e5])
    write(tmp_path / "r.csv", t * 1e3, [(*r, 7.0) for r in eng],
          header='"time_ms",coil_mA,lvdt_mm,dp_bar,temperature')
    cmap = {"t": {"column": "time_ms", "unit": "ms"}, "i_c": {"column": "coil_mA", "unit": "mA"},
            "x": {"column": "lvdt_mm", "unit": "mm"}, "pm": {"column": "dp_bar", "unit": "bar"}}
    rec = read_recording(tmp_path / "r.csv", SIGNALS, T, cmap)
    assert rec.ratio == 10 and rec.period == pytest.approx(10 * T, rel=1e-12)
    assert np.allclose(rec.data, si, rtol=1e-14, atol=0)
    assert rec.ignored == ("temperature",)
    assert rec.info()["columns"]["pm"] == {"column": "dp_bar", "unit": "bar", "factor": 1e5}


# -- periods, jitter, gaps --------------------------------------------------------------------

@pytest.mark.parametrize("ratio", [1, 2, 10, 100])
def test_integer_multiples_of_T_are_accepted(tmp_path, ratio):
    n = 40
    rec = read_recording(write(tmp_path / "r.csv", np.arange(n) * ratio * T, signals(n)),
                         SIGNALS, T)
    assert rec.ratio == ratio and len(rec.t) == n and rec.filled == 0


@pytest.mark.parametrize("period, needle", [
    (1.6 * T, "not an integer multiple of it (nearest: 2 x T"),
    (1.5 * T, "differs from the model's T"),
    (10.3 * T, "nearest: 10 x T"),
    (0.5 * T, "shorter than the bank's T = 1e-05 s; decimate the recording to T or run the bank generated for the recording's period (sample period 5e-06 s)"),
    (200 * T, "down to 100 x T (1000 Hz): record faster"),
])
def test_other_periods_are_refused(tmp_path, period, needle):
    with pytest.raises(RecordingError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        read_recording(write(tmp_path / "r.csv", np.arange(20) * period, signals(20)), SIGNALS, T)


def test_jitter_below_one_percent_is_tolerated_and_above_refused_with_the_line(tmp_path):
    n, P = 200, 10 * T
    rng = np.random.default_rng(3)
    t = np.arange(n) * P + rng.uniform(-0.008, 0.008, n) * P
    rec = read_recording(write(tmp_path / "r.csv", t, signals(n)), SIGNALS, T)
    assert rec.ratio == 10 and 0.005 < rec.max_jitter < JITTER_TOLERANCE
    assert np.allclose(np.diff(rec.t), rec.period)         # samples placed on the grid
    t[57] += 0.03 * P                                      # line 59 (header is line 1)
    with pytest.raises(RecordingError) as err:
        read_recording(write(tmp_path / "r.csv", t, signals(n)), SIGNALS, T)
    assert "r.csv, line 59:" in str(err.value) and "% of the sample period" in str(err.value)


def test_a_clock_a_little_off_its_rate_is_not_jitter(tmp_path):
    """A time base 300 ppm fast is a constant scale: accepted, no sample off the fitted grid."""
    n = 5000
    rec = read_recording(write(tmp_path / "r.csv", np.arange(n) * 10 * T * 1.0003, signals(n)),
                         SIGNALS, T)
    assert rec.ratio == 10 and rec.max_jitter < 1e-6


def test_short_gap_is_filled_with_missing_samples_long_gap_refused(tmp_path):
    n, P = 100, 10 * T
    keep = np.r_[0:40, 45:n]                               # 5 samples (0.5 ms) missing
    rec = read_recording(write(tmp_path / "r.csv", np.arange(n)[keep] * P, signals(n)[keep]),
                         SIGNALS, T, max_gap_s=0.01)
    assert len(rec.t) == n and rec.filled == 5
    assert rec.gaps == ({"line": 42, "t_s": pytest.approx(39 * P), "missing_samples": 5},)
    assert np.all(np.isnan(rec.data[40:45])) and not np.isnan(rec.data[keep]).any()
    keep = np.r_[0:40, 160:300]                            # 120 samples = 12 ms > dropout_s
    with pytest.raises(RecordingError) as err:
        read_recording(write(tmp_path / "r.csv", np.arange(300)[keep] * P, signals(300)[keep]),
                       SIGNALS, T, max_gap_s=0.01)
    msg = str(err.value)
    assert "line 42: the time stamps jump from 0.0039 s to 0.016 s: 120 samples" in msg
    assert "dropout_s = 0.01 s" in msg and "split the recording at line 42" in msg


def test_non_monotonic_time_is_refused_with_the_line(tmp_path):
    t = np.arange(30) * 10 * T
    t[[12, 13]] = t[[13, 12]]
    with pytest.raises(RecordingError, match=r"r.csv, line 15: time stamps must increase strictly"):
        read_recording(write(tmp_path / "r.csv", t, signals(30)), SIGNALS, T)


# -- the rows the bank is fed ---------------------------------------------------------------

def test_model_rate_rows_interpolate_inputs_and_leave_measurements_missing():
    u = np.array([[0.0], [1.0], [np.nan], [4.0]])
    y = np.arange(8.0).reshape(4, 2)
    uT, yT, between, hold = to_model_rate(u, y, 4, np.array([np.nan]), None)
    assert uT.shape == (13, 1) and yT.shape == (13, 2) and between == 9
    # 0 -> 1 linear; the missing sample stays missing at its own step, the steps around it run
    # from the last finite input (1) to the next one (4) or hold it
    expect = [0, .25, .5, .75, 1, 1, 1, 1, np.nan, 1.75, 2.5, 3.25, 4]
    assert np.array_equal(uT[:, 0], expect, equal_nan=True)
    assert np.array_equal(yT[::4], y) and np.isnan(np.delete(yT, np.s_[::4], axis=0)).all()
    assert hold[0] == 4
    # chunked: the same rows when the next chunk's first input is passed on
    a = to_model_rate(u[:2], y[:2], 4, np.array([np.nan]), u[2])
    b = to_model_rate(u[2:], y[2:], 4, a[3], None)
    assert np.array_equal(np.concatenate([a[0], b[0]]), uT, equal_nan=True)
    assert a[2] + b[2] == between


def test_innovation_consistency_is_not_diluted_by_steps_without_a_measurement():
    """The same NIS history, once at every step and once every 10th step (NaN between, as a
    10 kHz replay gives): both inconsistent from the same time; NaN alone is not 'high'."""
    from runtime.fdi.health import innovation_consistency
    t = np.arange(20000) * T
    dense = np.where(t >= 0.1, 50.0, 1.0)[:, None]
    sparse = np.full_like(dense, np.nan)
    sparse[::10] = dense[::10]
    a = innovation_consistency(t, dense, [1], 0.005, 10.0, 0.02)[0]
    b = innovation_consistency(t, sparse, [1], 0.005, 10.0, 0.02)[0]
    assert a["inconsistent"] and b["inconsistent"]
    assert abs(a["since_s"] - b["since_s"]) <= 0.0001
    empty = innovation_consistency(t, np.full_like(dense, np.nan), [1], 0.005, 10.0, 0.02)[0]
    assert not empty["inconsistent"]
