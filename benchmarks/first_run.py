"""First-run cost of `insproc solve`: the kernel compile on an empty cache, per log format.

    python benchmarks/first_run.py                 # every log found, each on its own empty cache
    python benchmarks/first_run.py --shared        # one cache: the first log warms it, the rest
                                                   # show what a new format still compiles
    python benchmarks/first_run.py --logs a.bin b.ulg

For each log: `insproc solve` (a subprocess, like a user) on an empty INSPROC_CACHE_DIR (cold),
then again (warm). Prints wall and CPU seconds (the CPU time is the fairer number on a loaded
machine), peak memory, and the compiled specialisations (``.nbc`` files) the run added to the
cache: after the first run's warm-up, a run of any other format should add none.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "logs"
if not SHARED.is_dir():
    SHARED = Path("/work/shared/logs")

#: (name, path, extra solve options): one log per reader path
LOGS = [
    ("DataFlash .bin", SHARED / "ardupilot" / "copter-3.3-log171.bin",
     ["--gnss-latency", "auto", "--vehicle", "multirotor"]),
    ("tlog", SHARED / "tlog" / "sitl-stationary.tlog", ["--rate", "2"]),
    ("ULog", SHARED / "ulog" / "sitl-events.ulg", []),
    ("MCAP ROS 2", SHARED / "mcap" / "husky-ros2-imu-navsatfix.mcap",
     ["--imu-rotation", "90,0,0", "--vehicle", "rover"]),
    ("CSV (PX4 ECL)", SHARED / "csv" / "px4-ecl-iris-gps.csv", []),
    ("CSV (insproc)", ROOT / "sample_logs" / "sim-racetrack", []),
]


def variants(cache: Path) -> int:
    return sum(1 for _ in cache.rglob("*.nbc"))


def run_solve(log: Path, opts: list[str], cache: Path, out: Path) -> dict:
    env = dict(os.environ, INSPROC_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    before_n = variants(cache) if cache.exists() else 0
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "insproc", "solve", str(log), "-o", str(out),
                           "--force", *opts], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    first_line = (proc.stderr.strip().splitlines() or [""])[0]
    return {"rc": proc.returncode, "wall": wall,
            "cpu": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "peak_mb": after.ru_maxrss / 1024, "new_variants": variants(cache) - before_n,
            "first_line": first_line, "error": proc.stderr.strip().splitlines()[-1:]
            if proc.returncode else []}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", action="store_true",
                    help="one cache for all logs, in order (the first one cold)")
    ap.add_argument("--logs", nargs="*", help="log paths (default: one per reader)")
    ap.add_argument("--only", nargs="*", help="of the default logs, those whose name has one "
                    "of these words (e.g. ULog MCAP)")
    args = ap.parse_args(argv)
    logs = [(Path(p).suffix or Path(p).name, Path(p), []) for p in args.logs] if args.logs \
        else [entry for entry in LOGS if entry[1].exists()]
    if args.only:
        logs = [e for e in logs if any(w.lower() in e[0].lower() for w in args.only)]
    work = Path(tempfile.mkdtemp(prefix="insproc-first-run-"))
    shared_cache = work / "cache"
    print(f"{'log':16} {'run':6} {'rc':>2} {'wall s':>7} {'CPU s':>7} {'new .nbc':>8}  first line")
    try:
        for k, (name, path, opts) in enumerate(logs):
            cache = shared_cache if args.shared else work / f"cache{k}"
            phases = (["first", "warm"] if args.shared and k else ["cold", "warm"])
            for phase in phases:
                r = run_solve(path, opts, cache, work / f"out{k}")
                print(f"{name:16} {phase:6} {r['rc']:>2} {r['wall']:7.1f} {r['cpu']:7.1f} "
                      f"{r['new_variants']:8d}  {r['first_line'][:70]}"
                      + (f"  [{r['error'][0][:80]}]" if r["error"] else ""), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
