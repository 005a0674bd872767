"""End-to-end benchmark of `insproc solve`: a simulated 1-hour log, 400 Hz IMU, 10 Hz GNSS.

    python benchmarks/bench_solve.py [--minutes 60] [--imu-rate 400] [--gnss-rate 10]

Simulates the log (not timed), writes it as an insproc CSV folder, then runs `insproc solve`
(reading, alignment, forward filter, smoother, writing CSV/MCAP) in a fresh process, as a user
would, and prints wall time, IMU samples per second and the peak resident memory of that
process. A first, untimed run on a short log warms numba's on-disk cache, so compile time is
excluded (it is paid once per installation). Also prints the accuracy of the smoothed and forward
solutions against the simulated truth.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insproc import sim  # noqa: E402
from insproc.config import preset_imu  # noqa: E402
from insproc.nav.earth import lla_difference_ned  # noqa: E402
from insproc.writers.csv_log import write_csv_log  # noqa: E402


def make_log(folder: Path, minutes: float, imu_rate: float, gnss_rate: float) -> int:
    traj = sim.racetrack(minutes * 60.0)
    log = sim.simulate(traj, preset_imu("consumer"), imu_rate_hz=imu_rate,
                       gnss_rate_hz=gnss_rate, seed=1)
    write_csv_log(log, folder, force=True, truth_stride=max(1, int(imu_rate // 10)))
    return len(log.imu)


def run_solve(log_dir: Path, out_dir: Path) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MB) of one `insproc solve` process."""
    cmd = [sys.executable, "-m", "insproc", "solve", str(log_dir), "-o", str(out_dir),
           "--force", "--quiet"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return wall, max(peak, before) / 1024.0


def accuracy(out_dir: Path, log_dir: Path) -> dict:
    truth = pd.read_csv(log_dir / "truth.csv")
    res = {}
    for name in ("solution.csv", "solution_forward.csv"):
        sol = pd.read_csv(out_dir / name)
        t = sol["time_s"].to_numpy()
        lla_t = np.column_stack([np.interp(t, truth["time_s"], np.radians(truth[c]))
                                 for c in ("lat_deg", "lon_deg")]
                                + [np.interp(t, truth["time_s"], truth["alt_m"])])
        lla_s = np.column_stack([np.radians(sol["lat_deg"]), np.radians(sol["lon_deg"]),
                                 sol["alt_m"]])
        err = lla_difference_ned(lla_s, lla_t)
        yaw_t = np.interp(t, truth["time_s"], np.unwrap(np.radians(truth["yaw_deg"])))
        yaw_e = np.degrees(np.angle(np.exp(1j * (np.radians(sol["yaw_deg"]) - yaw_t))))
        res[name] = (np.sqrt((err**2).mean(axis=0)), float(np.sqrt((yaw_e**2).mean())))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--imu-rate", type=float, default=400.0)
    ap.add_argument("--gnss-rate", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="insproc-bench-") as tmp:
        tmp = Path(tmp)
        make_log(tmp / "warm", 2.0, args.imu_rate, args.gnss_rate)
        run_solve(tmp / "warm", tmp / "warm-out")
        t0 = time.perf_counter()
        n = make_log(tmp / "log", args.minutes, args.imu_rate, args.gnss_rate)
        size_mb = sum(p.stat().st_size for p in (tmp / "log").iterdir()) / 1e6
        print(f"simulated {args.minutes:g} min, {n} IMU samples at {args.imu_rate:g} Hz, "
              f"GNSS {args.gnss_rate:g} Hz: {size_mb:.0f} MB of CSV "
              f"({time.perf_counter() - t0:.1f} s, not timed below)")
        wall, peak_mb = run_solve(tmp / "log", tmp / "out")
        print(f"insproc solve end to end: {wall:.1f} s wall, {n / wall / 1e3:.0f} k IMU samples/s, "
              f"peak memory {peak_mb:.0f} MB")
        import json

        nm = json.loads((tmp / "out" / "summary.json").read_text())["stats"].get("noise_model")
        if nm:
            print(f"  of which noise identification: {nm['wall_s']:.1f} s "
                  f"({nm['evaluations']} quick forward passes)")
        for name, (rms, yaw_rms) in accuracy(tmp / "out", tmp / "log").items():
            print(f"  {name:22s} position RMS N/E/D {rms[0]:.3f}/{rms[1]:.3f}/{rms[2]:.3f} m, "
                  f"yaw RMS {yaw_rms:.3f} deg")


if __name__ == "__main__":
    main()
