"""`diagnose` verdicts per log: pass/warn/fail counts, the failing checks and "what remains".

Solves and diagnoses the logs the consistency work of issue 11 is judged on: the bundled
simulated drive, two simulated drives with white and with correlated (1.5 m / 60 s
Gauss-Markov) GNSS position errors, and the real logs (copter, sitl-events, Husky, px4-ecl),
with ``--tune off`` or ``on``:

    /work/venv/bin/python benchmarks/consistency_table.py [--tune on|off] [--only NAME ...]
        [--config FILE]

Real logs go through the CLI (``solve`` then ``diagnose --json``) as a user would run them;
the two simulations through the Python API with their truth. Prints one line per log and,
for each, the failing checks and what diagnose says remains.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent.parent / "shared" / "logs"
if not SHARED.exists():
    SHARED = Path("/work/shared/logs")

REAL = {
    "sim-racetrack": [str(ROOT / "sample_logs" / "sim-racetrack")],
    "copter": [str(ROOT / "sample_logs" / "copter-3.3-log171.bin")],
    "sitl-events": [str(ROOT / "tests" / "data" / "sitl-events.ulg")],
    "husky": [str(SHARED / "mcap" / "husky-ros2-imu-navsatfix.mcap"), "--vehicle", "rover",
              "--imu-rotation", "90,0,0"],
    "px4-ecl": [str(ROOT / "tests" / "data" / "px4-ecl-iris-gps.csv")],
}
SIMS = ("sim-white", "sim-correlated")


def _sim_diagnosis(name: str, tune: bool, config=None) -> dict:
    from insproc import sim
    from insproc.config import IMU_PRESETS, load_config
    from insproc.diagnostics import diagnose
    from insproc.pipeline import SolveOptions, solve

    gm = 1.5 if name == "sim-correlated" else 0.0
    model = sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0), pos_gm_sigma_m=(gm,) * 3, pos_gm_tau_s=60.0)
    log = sim.simulate(sim.racetrack(600.0, wait_s=20.0), IMU_PRESETS["consumer"],
                       imu_rate_hz=50.0, gnss_rate_hz=5.0, gnss=model, seed=3)
    result = solve(log, load_config(config, "consumer"),
                   SolveOptions(initial_yaw=0.0, initial_yaw_sigma=math.radians(2.0), tune=tune))
    return diagnose(result, truth=log.truth, log_name=name)


def _real_diagnosis(name: str, tune: bool, tmp: Path, config=None) -> dict:
    out = tmp / name
    cmd = [sys.executable, "-m", "insproc", "solve", *REAL[name], "-o", str(out), "--force",
           "--tune", "on" if tune else "off", *(["--config", str(config)] if config else [])]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    res = subprocess.run([sys.executable, "-m", "insproc", "diagnose", str(out), "--json"],
                         cwd=ROOT, capture_output=True, text=True)
    return json.loads(res.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tune", choices=["on", "off"], default="off")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--config", default=None, help="a TOML configuration for every run")
    args = ap.parse_args()
    names = args.only or [*REAL, *SIMS]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            t0 = time.process_time()
            d = (_sim_diagnosis(name, args.tune == "on", args.config) if name in SIMS
                 else _real_diagnosis(name, args.tune == "on", Path(tmp), args.config))
            c = d["counts"]
            fails = [f"{x['section']}: {x['name']}" for x in d["checks"] if x["verdict"] == "fail"]
            remains = [x for x in d["checks"] if x["name"] == "what remains"]
            rows.append((name, c, fails, remains))
            print(f"{name:15s} pass/warn/fail {c['pass']}/{c['warn']}/{c['fail']}"
                  f"  (cpu {time.process_time() - t0:.0f} s in this process)", flush=True)
            for f in fails:
                print(f"    fail  {f}")
            for r in remains:
                print(f"    what remains [{r['verdict']}]: {r.get('detail', '')}")
    return rows


if __name__ == "__main__":
    main()
