"""Outage drift on a real log with and without each aiding source.

A real log has no truth, so the reference is the GNSS itself: each run withholds GNSS over
periodic windows (``--gnss-outage START,DURATION,EVERY`` semantics) and `solve`'s outage report
compares the forward and smoothed solutions inside each window with the withheld fixes (their
own noise, a metre or two, is part of the figure). Printed per variant: the mean over the
windows of the maximum horizontal and vertical error, forward and smoothed, e.g.:

    /work/venv/bin/python benchmarks/aiding_real_logs.py \\
        /work/shared/logs/mcap/husky-ros2-imu-navsatfix.mcap --vehicle rover \\
        --imu-rotation 90,0,0 --start 60 --duration 60 --every 120

(the Husky IMU is mounted on its side, gravity on +Y). ``--start`` is seconds after the first
GNSS fix. Variants whose aid the log lacks, or the profile leaves off, are skipped. The
installation report of the profile run (mounting, GNSS lever arm and latency) follows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insproc.config import load_config  # noqa: E402
from insproc.pipeline import SolveOptions, solve  # noqa: E402
from insproc.readers import ReadOptions, read_log  # noqa: E402

AIDS = ("baro", "mag_heading", "zupt", "nhc", "odometry")
#: the measurement names that show an aid took part in a run
AID_UPDATES = {"baro": "baro", "mag_heading": "mag_heading", "zupt": "zupt", "nhc": "nhc",
               "odometry": "odometry"}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--vehicle", default="generic")
    ap.add_argument("--preset", default=None,
                    help="IMU grade (default: none named, as solve: consumer, the noise "
                         "identification free to start from the grade the log shows)")
    ap.add_argument("--imu-rotation", default=None)
    ap.add_argument("--gnss-latency", type=float, default=None, help="s (default: the config's)")
    ap.add_argument("--start", type=float, default=60.0, help="s after the first GNSS fix")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=180.0)
    ap.add_argument("--tune", choices=("on", "off"), default="on",
                    help="noise identification, as solve --tune (default on)")
    args = ap.parse_args()
    rot = tuple(float(x) for x in args.imu_rotation.split(",")) if args.imu_rotation else None
    log = read_log(args.log, ReadOptions(imu_rotation_deg=rot))
    t0 = float(log.gnss.time_s[log.gnss.usable()][0])
    outage = [(t0 + args.start, args.duration, args.every)]

    def run(off):
        cfg = load_config(preset=args.preset, vehicle=args.vehicle)
        if args.gnss_latency is not None:
            cfg.gnss.latency_s = args.gnss_latency
        for key in off:
            setattr(cfg.aiding, key, False)
        return solve(log, cfg, SolveOptions(gnss_outages=outage, tune=args.tune == "on"))

    full = run(())
    present = [a for a in AIDS if full.stats["updates"].get(AID_UPDATES[a], {}).get("used")]
    variants = {"GNSS + IMU only": tuple(AIDS), f"{args.vehicle} profile": ()}
    variants.update({f"profile without {a}": (a,) for a in present})
    print(f"{args.log}: vehicle {args.vehicle}, aids in use: {', '.join(present) or 'none'}")
    print(f"outages: {args.duration:g} s every {args.every:g} s from {args.start:g} s after the "
          "first fix; mean over the outages of the maximum error vs the withheld fixes, m")
    print(f"{'variant':>28}  {'n':>2}  {'fwd horiz':>9}  {'fwd vert':>8}  {'smo horiz':>9}  "
          f"{'smo vert':>8}")
    for label, off in variants.items():
        res = full if not off else run(off)
        rows = [r for r in res.stats["outage_drift"] if r.get("samples")]

        def mean(label_, key):
            return np.mean([r[label_][key] for r in rows if label_ in r])
        print(f"{label:>28}  {len(rows):>2}  {mean('forward', 'horizontal_max_m'):9.2f}  "
              f"{mean('forward', 'vertical_max_m'):8.2f}  "
              f"{mean('smoothed', 'horizontal_max_m'):9.2f}  "
              f"{mean('smoothed', 'vertical_max_m'):8.2f}")
    # the installation of the profile run: mounting, lever arm, latency and what was applied
    from insproc.estimation.observability import format_installation

    print(f"{args.vehicle} profile, " + "\n".join(format_installation(
        full.stats.get("installation") or {})))


if __name__ == "__main__":
    main()
