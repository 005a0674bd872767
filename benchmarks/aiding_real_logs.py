"""Outage drift on a real log with and without each aiding source.

There is no truth in a real log, so the reference is the smoothed solution with all GNSS and
the vehicle profile's aiding; each variant drops GNSS over one window and its forward solution
is compared with the reference inside the window. Needs the readers and alignment of the
merged project (ROS 2 MCAP reader, align.detect_stationary), e.g.:

    /work/venv/bin/python benchmarks/aiding_real_logs.py \\
        /work/shared/logs/mcap/husky-ros2-imu-navsatfix.mcap --vehicle rover \\
        --imu-rotation 90,0,0 --initial-yaw -40 --outage 100 --outage 200 --outage 300

(the Husky IMU is mounted on its side, gravity on +Y; its log has no heading source, and the
first GNSS track heads about -40 deg). Outage starts are seconds after the first GNSS fix.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insproc.config import load_config  # noqa: E402
from insproc.nav import earth  # noqa: E402
from insproc.pipeline import SolveOptions, solve  # noqa: E402
from insproc.readers import ReadOptions, read_log  # noqa: E402

VARIANTS = {  # label: (vehicle profile, aiding switches turned off)
    "GNSS only": ("generic", ("baro", "odometry", "zupt", "zaru", "nhc")),
    "profile without NHC": (None, ("nhc",)),
    "profile without odometry": (None, ("odometry",)),
    "profile without baro": (None, ("baro",)),
    "profile without ZUPT/ZARU": (None, ("zupt", "zaru")),
    "profile": (None, ()),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--vehicle", default="generic")
    ap.add_argument("--preset", default="consumer")
    ap.add_argument("--imu-rotation", default=None)
    ap.add_argument("--initial-yaw", type=float, default=None, help="deg")
    ap.add_argument("--initial-yaw-sigma", type=float, default=20.0, help="deg")
    ap.add_argument("--outage", type=float, action="append", default=[],
                    help="outage start, s after the first GNSS fix (repeatable)")
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    rot = tuple(float(x) for x in args.imu_rotation.split(",")) if args.imu_rotation else None
    log = read_log(args.log, ReadOptions(imu_rotation_deg=rot))
    yaw = None if args.initial_yaw is None else np.radians(args.initial_yaw)
    yaw_sigma = None if yaw is None else np.radians(args.initial_yaw_sigma)

    def run(vehicle, off, outages):
        cfg = load_config(preset=args.preset, vehicle=vehicle or args.vehicle)
        for key in off:
            setattr(cfg.aiding, key, False)
        return solve(log, cfg, SolveOptions(initial_yaw=yaw, initial_yaw_sigma=yaw_sigma,
                                            gnss_outages=outages))

    ref = run(None, (), [])
    print(f"{args.log}: vehicle {args.vehicle}, reference updates "
          + ", ".join(f"{k} {v['used']}/{v['rejected']}" for k, v in ref.stats["updates"].items())
          + " (used/rejected)")
    t0 = float(log.gnss.time_s[log.gnss.usable()][0])
    for start in args.outage:
        window = (t0 + start, args.duration)
        print(f"\noutage {start:g} s + {args.duration:g} s: max error inside vs reference")
        for label, (vehicle, off) in VARIANTS.items():
            res = run(vehicle, off, [window])
            f = res.forward
            inside = (f.time_s >= window[0]) & (f.time_s < window[0] + window[1])
            j = np.searchsorted(ref.smoothed.time_s, f.time_s[inside] - 1e-9)
            e = earth.lla_difference_ned(f.lla[inside], ref.smoothed.lla[j])
            rejected = res.stats["updates"]["gnss_pos"]["rejected"]
            print(f"  {label:>26}: horizontal {np.hypot(*e[:, :2].T).max():8.2f} m   "
                  f"vertical {np.abs(e[:, 2]).max():7.2f} m   GNSS rejected {rejected}")


if __name__ == "__main__":
    main()
