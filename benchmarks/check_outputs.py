"""Issue 13's "done means" on real logs: solve each log (Foxglove and ROS 2 flavours, with the
KML and GPX exports) and check the outputs with the tools users open them with.

    python benchmarks/check_outputs.py                # every log in ../shared/logs and sample_logs
    python benchmarks/check_outputs.py LOG [LOG...]   # these logs (default options)

Per log: the MCAP's first log time (the log's real date when it knows UTC), the ROS 2 ``/tf``
tree decoded by mcap-ros2-support, ``track.kml`` against the OGC KML 2.2 schema, ``track.gpx``
through gpxpy, and the CSVs through one plain ``pd.read_csv`` (see ``tests/output_checks.py``).
A log that ``solve`` refuses shows its one-line error instead.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.output_checks import check_run  # noqa: E402

SHARED = ROOT.parent / "shared" / "logs"
if not SHARED.is_dir():
    SHARED = Path("/work/shared/logs")

#: log -> the options its README / issue uses
OPTIONS = {
    "copter-3.3-log171.bin": ["--gnss-latency", "auto", "--vehicle", "multirotor"],
    "husky-ros2-imu-navsatfix.mcap": ["--imu-rotation", "90,0,0", "--vehicle", "rover"],
    "sitl-stationary.tlog": ["--rate", "2"],
}


def default_logs() -> list[Path]:
    logs = sorted(p for p in SHARED.rglob("*") if p.is_file() and p.suffix in
                  (".bin", ".tlog", ".ulg", ".mcap", ".csv"))
    return logs + [ROOT / "sample_logs" / "sim-racetrack"]


def solve(log: Path, out: Path, flavor: str) -> str | None:
    cmd = [sys.executable, "-m", "insproc", "solve", str(log), "-o", str(out), "--force", "-q",
           "--mcap-flavor", flavor, "--export", "kml,gpx", *OPTIONS.get(log.name, [])]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode:
        return (proc.stderr.strip().splitlines() or ["?"])[-1]
    return None


def main(argv: list[str]) -> int:
    logs = [Path(a) for a in argv] or default_logs()
    work = Path(tempfile.mkdtemp(prefix="insproc-check-outputs-"))
    failed = 0
    try:
        for log in logs:
            print(f"== {log.name}", flush=True)
            error = solve(log, work / "fox", "foxglove")
            if error:
                print(f"   solve refused: {error}")
                continue
            error = solve(log, work / "ros", "ros2")
            results = check_run(work / "fox", None if error else work / "ros")
            if error:
                results["ros2_tf"] = f"FAIL: ros2 solve: {error}"
            for name, text in results.items():
                failed += text.startswith("FAIL")
                print(f"   {name:10} {text}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{failed} failed checks")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
