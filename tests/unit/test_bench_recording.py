"""``ehafdd bench --recording``: the launcher reports a child's own peak memory (not the large
parent's it was forked from), the rows print their ratios, the targets judge them.  No timing is
asserted: benchmarks are never timed assertions of the suite."""

import sys

import numpy as np

from runtime.bench.recording import _timed, format_recording, recording_targets


def test_the_launcher_reports_the_childs_peak_not_the_parents():
    """This process holds 400 MiB more than the child; the child allocates 64 MiB."""
    ballast = np.ones(50 * 2 ** 20)                    # 400 MiB resident here
    wall, mb = _timed([sys.executable, "-S", "-c",
                       "b = bytearray(64 * 2 ** 20); b[::4096] = b'x' * len(b[::4096])"])
    assert ballast.sum() > 0 and wall > 0
    assert 64 <= mb < 200


def _result(duration_s, csv_ratio, mdf_ratio, rss):
    row = lambda r, mb: {"file_mb": 30.0, "s": [2.0 * r], "ratio": [r], "peak_rss_mb": [mb],
                         "diagnosis": "none", "ratio_median": r, "s_median": 2.0 * r,
                         "peak_rss_max_mb": mb}
    return {"model": "eha", "duration_s": duration_s, "samples": 1_000_001, "rate_hz": 1e5,
            "rounds": 1, "replay_s_median": 2.0, "replay_peak_rss_mb": 130.0,
            "rows": {"csv": row(csv_ratio, rss), "mdf": row(mdf_ratio, 250.0),
                     "parquet": {"reason": "pyarrow not installed: pip install "
                                           "'ehafdd[formats]'"}}}


def test_targets_and_rows():
    res = _result(10.0, 1.8, 2.5, 231.0)
    t = {x["name"]: x for x in recording_targets(res)}
    assert t["recording_csv_to_replay"]["met"] is True
    assert t["recording_csv_peak_rss_mb"]["met"] is True
    assert t["recording_formats_not_slower"]["met"] is False
    assert t["recording_formats_not_slower"]["note"] == "slower: mdf"
    text = format_recording(res)
    assert "csv" in text and "1.80x" in text and "parquet" in text and "n/a" in text
    assert not recording_targets(_result(10.0, 2.2, 1.0, 320.0))[0]["met"]
    quick = recording_targets(_result(1.0, 5.0, 1.0, 100.0))
    assert quick[0]["met"] is None and "not checked" in quick[0]["note"]
