"""Outage drift with and without each aiding source, on simulated truth (tests/aiding_truth.py).

    /work/venv/bin/python benchmarks/aiding_outages.py [--seeds N]

Prints, per scenario, the error at the end of the GNSS outage (mean over seeds) and the
maximum inside it, for the forward filter, and the maximum inside it for the RTS smoother.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from aiding_truth import climb, config_for, drive, errors, run_filter, simulate, still  # noqa: E402

from insproc import sim as insproc_sim  # noqa: E402
from insproc.estimation.smoother import smooth  # noqa: E402
from insproc.nav import earth  # noqa: E402

OUTAGE = (120.0, 60.0)

SCENARIOS = {
    # name: (trajectory builder, imu preset, outage, stationary periods, {label: config kwargs}, metric)
    "baro (vertical, consumer IMU)": (
        drive, "consumer", OUTAGE, (),
        {"without": dict(baro=False, odometry=False), "with baro": dict(odometry=False)},
        "vertical"),
    "ZUPT+ZARU (stationary, consumer IMU, 120 s outage)": (
        still, "consumer", (30.0, 120.0), [(0.0, 150.0)],
        {"without": dict(zupt=False, zaru=False, baro=False, odometry=False),
         "with ZUPT+ZARU": dict(baro=False, odometry=False)},
        "horizontal"),
    "NHC (car, industrial IMU)": (
        drive, "industrial", OUTAGE, (),
        {"without": dict(nhc=False, baro=False, odometry=False),
         "with NHC": dict(nhc=True, baro=False, odometry=False),
         "with NHC+odometry": dict(nhc=True, baro=False)},
        "horizontal"),
    "NHC (car, consumer IMU)": (
        drive, "consumer", OUTAGE, (),
        {"without": dict(nhc=False, baro=False, odometry=False),
         "with NHC": dict(nhc=True, baro=False, odometry=False),
         "with NHC+odometry": dict(nhc=True, baro=False)},
        "horizontal"),
    "NHC lever arm (car, IMU 1.5 m ahead of the rear axle, industrial IMU)": (
        lambda: insproc_sim.offset_point(insproc_sim.racetrack(200.0, wait_s=10.0),
                                         (1.5, 0.0, 0.0)),
        "industrial", (100.0, 60.0), (),
        {"NHC at the IMU": dict(nhc=True, baro=False, odometry=False),
         "NHC at the axle": dict(nhc=True, baro=False, odometry=False,
                                 nhc_lever_arm_m=np.array([-1.5, 0.0, 0.0]))},
        "horizontal"),
    "baro scale (3 % scale error, 100 m descent in the outage, consumer IMU)": (
        climb, "consumer", (186.0, 60.0), (),
        {"bias only": dict(odometry=False), "bias + scale": dict(odometry=False, baro_scale=True)},
        "vertical", {"baro_scale": 0.03}),
}


def outage_drift(course, preset, outage, periods, kwargs, metric, seed, sim_kwargs):
    sim = simulate(course(), np.random.default_rng(seed), imu_preset=preset, **sim_kwargs)
    cfg = config_for(preset, **kwargs)
    run, sel, rows, _ = run_filter(sim, cfg, outages=[outage], stationary=periods,
                                   rng=np.random.default_rng(seed + 1000))
    pos_err, _, pos_sig, _ = errors(sim, run, sel, rows)
    t = run.epoch_time_s[sel]
    inside = (t >= outage[0]) & (t < outage[0] + outage[1])
    err = np.abs(pos_err[:, 2]) if metric == "vertical" else np.hypot(pos_err[:, 0],
                                                                       pos_err[:, 1])
    sig = pos_sig[:, 2] if metric == "vertical" else np.hypot(pos_sig[:, 0], pos_sig[:, 1])
    last = np.flatnonzero(inside)[-1]
    nav_s = smooth(run)[0]
    run.store.close()
    err_s = earth.lla_difference_ned(nav_s[:, :3], sim.truth[rows, :3])
    err_s = np.abs(err_s[:, 2]) if metric == "vertical" else np.hypot(err_s[:, 0], err_s[:, 1])
    return err[last], err[inside].max(), sig[last], err_s[inside].max()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    print(f"{args.seeds} seeds, means over them: forward error at the outage end, its max in "
          "the outage, forward 1-sigma at the end; smoothed max in the outage")
    for name, (course, preset, outage, periods, variants, metric, *more) in SCENARIOS.items():
        sim_kwargs = more[0] if more else {}
        print(f"\n{name}: {metric} error, outage {outage[0]:g} s + {outage[1]:g} s")
        for label, kwargs in variants.items():
            res = np.array([outage_drift(course, preset, outage, periods, kwargs, metric, s,
                                         sim_kwargs) for s in range(args.seeds)])
            end, peak, sig, peak_s = res.mean(axis=0)
            print(f"  {label:>18}: forward end {end:8.2f} m   max {peak:8.2f} m   1-sigma "
                  f"{sig:8.2f} m   smoothed max {peak_s:7.2f} m")


if __name__ == "__main__":
    main()
