"""Min/max decimation of the HTML report (runtime.report.decimate): every bucket keeps each
trace's minimum, maximum and a missing sample, the window is kept whole; flag stretches are
lossless.  The reference is a plain loop over the buckets."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from runtime.report.decimate import bucket_size, intervals, minmax_indices
from runtime.report.html import _merged

values = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32)


@st.composite
def traces(draw):
    n = draw(st.integers(1, 400))
    m = draw(st.integers(1, 3))
    v = draw(arrays(np.float64, (n, m), elements=values))
    holes = draw(arrays(np.bool_, (n, m), elements=st.booleans()))
    if draw(st.booleans()):                          # some traces with missing samples
        v[holes & (np.arange(n)[:, None] % 3 == 0)] = np.nan
    return v


@settings(max_examples=80, deadline=None)
@given(v=traces(), n_buckets=st.integers(1, 60), window=st.one_of(
    st.none(), st.tuples(st.integers(-5, 400), st.integers(0, 60))))
def test_every_bucket_keeps_its_min_max_and_a_gap(v, n_buckets, window):
    keep = None if window is None else (window[0], window[0] + window[1])
    rows = minmax_indices(v, n_buckets, keep)
    n = len(v)
    assert np.all(np.diff(rows) > 0) and rows[0] == 0 and rows[-1] == n - 1
    kept = set(rows.tolist())
    s = bucket_size(n, n_buckets)
    assert -(-n // s) <= n_buckets
    for a in range(0, n, s):                          # the reference: one bucket at a time
        cell = v[a:a + s]
        in_cell = [r - a for r in rows if a <= r < a + s]
        for j in range(v.shape[1]):
            col = cell[:, j]
            kept_vals = col[in_cell]
            fin = np.isfinite(col)
            if fin.any():
                assert np.nanmin(kept_vals) == col[fin].min()
                assert np.nanmax(kept_vals) == col[fin].max()
            if (~fin).any():
                assert np.isnan(kept_vals).any()
    # the kept samples are few: at most 3 per bucket and trace, the ends and the window
    whole = set() if keep is None else set(range(max(0, keep[0]), min(n, keep[1])))
    assert whole <= kept
    assert len(kept - whole) <= 3 * v.shape[1] * -(-n // s) + 2


def test_a_long_trace_is_cut_to_a_few_thousand_samples_and_keeps_its_spike():
    rng = np.random.default_rng(3)
    y = np.cumsum(rng.normal(size=50_001))
    y[31_234] = 1e3                                   # one sample: must survive
    y[40_000:40_010] = np.nan                         # a gap: must stay a gap
    rows = minmax_indices(y, 500, (15_000, 18_000))
    assert len(rows) <= 2 * 500 + 500 + 3_000 + 2
    assert 31_234 in rows and np.isnan(y[rows]).any()
    assert set(range(15_000, 18_000)) <= set(rows.tolist())


@settings(max_examples=60, deadline=None)
@given(on=arrays(np.bool_, st.integers(0, 200), elements=st.booleans()))
def test_stretches_give_back_every_sample(on):
    t = 0.25 + np.arange(len(on)) * 1e-5
    got = np.zeros(len(on), dtype=bool)
    for a, b in intervals(on, t):
        assert a < b
        got |= (t >= a) & (t < b)
    assert np.array_equal(got, on)


def test_bucket_size_rejects_no_buckets():
    with pytest.raises(ValueError, match="n_buckets"):
        bucket_size(10, 0)


@settings(max_examples=60, deadline=None)
@given(on=arrays(np.bool_, st.integers(1, 300), elements=st.booleans()), limit=st.integers(1, 12))
def test_merged_gap_stretches_stay_few_and_cover_every_missing_sample(on, limit):
    t = np.arange(len(on)) * 1e-3
    exact = intervals(on, t)
    merged = _merged([list(s) for s in exact], limit)
    assert len(merged) <= limit
    assert merged == exact if len(exact) <= limit else merged[0][0] == exact[0][0]
    for a, b in exact:                                 # every missing sample still shaded
        assert any(m0 <= a and b <= m1 for m0, m1 in merged)
    assert all(m[0] < m[1] for m in merged) and all(x[1] <= y[0] for x, y in zip(merged, merged[1:]))


def test_uneven_times_are_sent_as_they_are():
    from runtime.report.html import decode, time_base
    t = np.arange(1000) * 1e-4
    rows = np.array([0, 10, 999])
    assert time_base(t, rows) == {"t0": 0.0, "dt": pytest.approx(1e-4, rel=1e-12)}
    jittered = t + np.where(np.arange(1000) % 7 == 3, 1e-6, 0.0)     # 1 % of the period
    got = time_base(jittered, rows)
    assert set(got) == {"t"}
    np.testing.assert_array_equal(decode(got["t"], "<f8"), jittered[rows])
