"""End-to-end benchmark of `insproc solve` on simulated logs: 1 hour and 10 minutes, 400 Hz IMU.

    python benchmarks/bench_solve.py [--cases 60,10] [--tune off,on] [--repeat 1]
                                     [--imu-rate 400] [--gnss-rate 10]

Simulates each log (not timed), writes it as an insproc CSV folder, then runs `insproc solve`
(reading, alignment, forward filter, smoother, writing CSV/MCAP) in a fresh process, as a user
would, once per ``--tune`` setting (and ``--repeat`` times), and prints for each run the wall
and CPU time, IMU samples per second, the peak resident memory of that process, the wall and CPU
time of each stage (``stage_wall_s`` and ``stage_cpu_s`` of summary.json; on a loaded machine the
CPU times are the ones to compare) and the accuracy of the smoothed and forward solutions
against the simulated truth; with ``--repeat`` > 1 the best and the median wall time. A first,
untimed run on a short log warms numba's on-disk cache, so compile time is excluded (it is paid
once per installation). The budgets (issues 11 and 12: the 1-hour log under 8 s without noise
identification and under 30 s with it, the 10-minute log under 10 s) are printed beside each run.
"""

from __future__ import annotations

import argparse
import json
import os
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


def run_solve(log_dir: Path, out_dir: Path, tune: str = "off") -> dict:
    """Wall time (s), CPU time (s) and peak RSS (MB) of one `insproc solve` process."""
    cmd = [sys.executable, "-m", "insproc", "solve", str(log_dir), "-o", str(out_dir),
           "--force", "--quiet", "--tune", tune]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1])
    _, status, usage = os.wait4(proc.pid, 0)  # this child's own peak memory and CPU time
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"insproc solve failed on {log_dir} (exit {proc.returncode})")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "peak_mb": usage.ru_maxrss / 1024.0}


#: wall-time budgets, s: (minutes of log, noise identification) -> budget
BUDGETS = {(60.0, "off"): 8.0, (60.0, "on"): 30.0, (10.0, "off"): 10.0, (10.0, "on"): 10.0}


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
    ap.add_argument("--cases", default="60,10", help="log lengths in minutes, comma-separated")
    ap.add_argument("--tune", default="off,on", help="solve --tune settings to run, e.g. off,on")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each case (best and median)")
    ap.add_argument("--imu-rate", type=float, default=400.0)
    ap.add_argument("--gnss-rate", type=float, default=10.0)
    args = ap.parse_args()
    cases = [float(m) for m in args.cases.split(",") if m.strip()]
    tunes = [t.strip() for t in args.tune.split(",") if t.strip()]
    with tempfile.TemporaryDirectory(prefix="insproc-bench-") as tmp:
        tmp = Path(tmp)
        make_log(tmp / "warm", 2.0, args.imu_rate, args.gnss_rate)
        for tune in tunes:
            run_solve(tmp / "warm", tmp / "warm-out", tune)
        for minutes in cases:
            t0 = time.perf_counter()
            log_dir = tmp / f"log-{minutes:g}min"
            n = make_log(log_dir, minutes, args.imu_rate, args.gnss_rate)
            size_mb = sum(p.stat().st_size for p in log_dir.iterdir()) / 1e6
            print(f"simulated {minutes:g} min, {n} IMU samples at {args.imu_rate:g} Hz, "
                  f"GNSS {args.gnss_rate:g} Hz: {size_mb:.0f} MB of CSV "
                  f"({time.perf_counter() - t0:.1f} s, not timed below)")
            for tune in tunes:
                out_dir = tmp / f"out-{minutes:g}-{tune}"
                runs = [run_solve(log_dir, out_dir, tune) for _ in range(max(1, args.repeat))]
                walls = sorted(r["wall_s"] for r in runs)
                last = runs[-1]
                budget = BUDGETS.get((minutes, tune))
                verdict = "" if budget is None else (
                    f" (budget {budget:g} s: {'met' if walls[0] < budget else 'NOT met'})")
                print(f"  --tune {tune}: insproc solve end to end {walls[0]:.1f} s wall"
                      + (f" (best of {len(runs)}, median {float(np.median(walls)):.1f} s)"
                         if len(runs) > 1 else "")
                      + f", {last['cpu_s']:.1f} s CPU, {n / walls[0] / 1e3:.0f} k IMU samples/s, "
                      f"peak memory {max(r['peak_mb'] for r in runs):.0f} MB{verdict}")
                stats = json.loads((out_dir / "summary.json").read_text())["stats"]
                stages = stats.get("stage_wall_s") or {}
                cpu = stats.get("stage_cpu_s") or {}
                if stages:
                    print("    stages (s wall / s CPU, last run): " + ", ".join(
                        f"{k} {v:.2f}" + (f"/{cpu[k]:.2f}" if k in cpu else "")
                        for k, v in stages.items() if v >= 0.005))
                nm = stats.get("noise_model")
                if nm:
                    print(f"    of which noise identification: {nm['wall_s']:.1f} s "
                          f"({nm['evaluations']} quick forward passes)")
                for name, (rms, yaw_rms) in accuracy(out_dir, log_dir).items():
                    print(f"    {name:22s} position RMS N/E/D {rms[0]:.3f}/{rms[1]:.3f}/"
                          f"{rms[2]:.3f} m, yaw RMS {yaw_rms:.3f} deg")


if __name__ == "__main__":
    main()
