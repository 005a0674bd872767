"""Writer throughput for ``solution.mcap`` (and the whole ``write_run`` output folder).

Builds a synthetic RunResult (default: 1 hour at 10 Hz, forward and smoothed solutions,
gnss_pos / gnss_vel at 5 Hz and baro at 10 Hz innovations, an onboard reference at 5 Hz; the
builders of the writer tests) and times ``write_solution_mcap`` for both flavors and
``write_run``, printing messages/s and MB/s of the written file. A first, untimed write of a
short run warms numba's on-disk cache, so compile time is excluded.

    python benchmarks/bench_write_mcap.py [--minutes 60] [--rate 10] [--no-reference]
        [--flavors foxglove,ros2] [--no-run]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insproc.log import Log
from insproc.writers.mcap import write_solution_mcap
from insproc.writers.run import write_run
from tests.synthetic import make_reference, make_run


def _report(what: str, seconds: float, messages: int, path: Path) -> None:
    mb = path.stat().st_size / 1e6
    print(f"{what:<28} {seconds:7.2f} s  {messages:8d} msgs  {messages / seconds:9.0f} msg/s  "
          f"{mb:7.1f} MB  {mb / seconds:6.1f} MB/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=10.0, help="solution rate, Hz")
    ap.add_argument("--no-reference", action="store_true", help="no onboard reference")
    ap.add_argument("--flavors", default="foxglove,ros2")
    ap.add_argument("--no-run", action="store_true", help="skip timing write_run")
    args = ap.parse_args()

    result = make_run(duration=args.minutes * 60.0, rate=args.rate)
    reference = None if args.no_reference else make_reference(result)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        warm = make_run(duration=5.0)
        for flavor in args.flavors.split(","):
            write_solution_mcap(warm, tmp / "warm.mcap", flavor, make_reference(warm))
        print(f"run: {args.minutes:g} min at {args.rate:g} Hz, epochs {len(result.best)}, "
              f"reference {'no' if reference is None else len(reference)}")
        for flavor in args.flavors.split(","):
            path = tmp / f"{flavor}.mcap"
            t0 = time.perf_counter()
            counts = write_solution_mcap(result, path, flavor, reference)
            _report(f"write_solution_mcap {flavor}", time.perf_counter() - t0,
                    sum(counts.values()), path)
        if not args.no_run:
            log = Log(source=str(tmp / "missing.bin"), format="test", reference=reference)
            t0 = time.perf_counter()
            write_run(result, log, tmp / "run", mcap_flavor="foxglove")
            dt = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in (tmp / "run").iterdir()) / 1e6
            print(f"{'write_run foxglove':<28} {dt:7.2f} s  (all files {size:.1f} MB)")


if __name__ == "__main__":
    main()
