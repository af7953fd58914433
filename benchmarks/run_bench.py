"""The benchmark as a developer runs it from a source checkout (no install needed).

    python benchmarks/run_bench.py                   # the full run: same as `ehafdd bench`
    python benchmarks/run_bench.py --quick           # a smoke run (seconds)
    python benchmarks/run_bench.py --json out.json   # also write the measurements
    python benchmarks/run_bench.py --profile-data /tmp/eha.bin [--n 100000]
        # write the benchmark's data for benchmarks/profile_driver.c (perf, valgrind) and exit

Everything is measured by :mod:`runtime.bench`; this script only puts the checkout on
``sys.path`` and adds the data export for the C profiling driver.  Benchmarks are never timed
assertions of the test suite (tests/unit/test_bench.py only checks that a quick run works and
that every method agrees).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def write_profile_data(path: str, n: int) -> Path:
    """The data file of profile_driver.c: N, u, y, floor constants, scales, T, q, r, lo, hi, z0,
    P0, then the bank's constants (doubles, native byte order)."""
    import numpy as np

    from runtime.engine.bank import Bank
    from runtime.bench.measure import bench_data
    from runtime.bench.peers import load_peers
    FLOOR_CONSTANTS = load_peers().FLOOR_CONSTANTS
    from runtime.engine.truth import Truth

    bank = Bank("eha")
    truth = Truth(bank.manifest["truth"])
    u, y = bench_data(n, bank, truth)
    m, c = bank.manifest, bank.config
    value = {k["name"]: k["value"] for k in m["constants"]}
    scales = [s["scale"] for s in m["states"]] + [s["scale"] for s in m["measurements"]]
    blob = np.concatenate([[n], u[:, 0], y.ravel(), [value[k] for k in FLOOR_CONSTANTS], scales,
                           [m["T"]], c.q.ravel(), c.r.ravel(), c.lo, c.hi, c.z0.ravel(),
                           c.p0.ravel(), bank.p]).astype(float)
    out = Path(path)
    blob.tofile(out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    ap.add_argument("--json", help="write the measurements as JSON to this path")
    ap.add_argument("--campaign", action="store_true",
                    help="also time the 1,000-run campaign (serial, pool, Dask; minutes)")
    ap.add_argument("--profile-data", metavar="PATH",
                    help="write the data file of benchmarks/profile_driver.c and exit")
    ap.add_argument("--n", type=int, default=100_000, help="samples for --profile-data")
    args = ap.parse_args(argv)
    if args.profile_data:
        print(f"wrote {write_profile_data(args.profile_data, args.n)} ({args.n} samples)")
        return 0
    from runtime.cli import cmd_bench
    return cmd_bench(args)


if __name__ == "__main__":
    sys.exit(main())
