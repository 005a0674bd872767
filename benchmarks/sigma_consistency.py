"""Are the reported sigmas those of the errors? A Monte Carlo over seeds of the tuning grid's
simulated drives (tests/tuning_grid.py: 600 s racetrack, 60 s GNSS outages every 180 s), per
IMU grade, solved with the true IMU model and/or by default (noise identified from the log).

    /work/venv/bin/python benchmarks/sigma_consistency.py [--grades consumer,industrial]
        [--seeds 1-12] [--which true,default] [--gnss white|correlated] [--save FILE.json]

``--gnss correlated`` adds a 1.5 m / 60 s Gauss-Markov position error to the receiver's white
noise (the log's sigmas then report the total, as consistency_table's correlated drive);
``--save`` writes the per-seed NEES and fractions of every component as JSON.

Printed per grade, run kind and component (position N/E/D, velocity N/E/D, roll/pitch/yaw;
forward and smoothed): the 2-sigma fraction pooled over the seeds, the mean of
(error / sigma)^2 (NEES of the component: 1 when the sigma is right) with its standard error
over the seeds, and the share of single runs whose own fraction lies outside 85-99.5 %. That
last column is why one run is no check: errors correlated over minutes (yaw, smoothed
position) leave a single run's fraction anywhere between about 50 and 100 % for a consistent
filter. Verdict: pooled fractions in 85-99.5 % for every component (issue 11). Exit code 1
when a grade fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from tuning_grid import GRADES, OUTAGES, errors  # noqa: E402

from insproc import sim  # noqa: E402
from insproc.config import load_config  # noqa: E402
from insproc.pipeline import SolveOptions, solve  # noqa: E402

BAND = (0.85, 0.995)
#: the receivers: white position noise as the grid's, or with a 1.5 m / 60 s Gauss-Markov part
GNSS = {"white": sim.GnssModel(),
        "correlated": sim.GnssModel(pos_gm_sigma_m=(1.5, 1.5, 1.5), pos_gm_tau_s=60.0)}


def scores(log, result) -> dict:
    """Per component label: (mean (e/sigma)^2, 2-sigma fraction), each (3,)."""
    out = {}
    for label in ("forward", "smoothed"):
        for kind, (err, sig) in errors(log, getattr(result, label)).items():
            z = err / sig
            out[f"{label} {kind}"] = (np.mean(z**2, axis=0), np.mean(np.abs(z) < 2.0, axis=0))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grades", default=",".join(GRADES))
    ap.add_argument("--seeds", default="1-12", help="first-last")
    ap.add_argument("--which", default="true,default")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--gnss", choices=sorted(GNSS), default="white")
    ap.add_argument("--save", default=None, help="per-seed scores as JSON")
    args = ap.parse_args()
    saved: dict = {}
    first, last = (int(s) for s in args.seeds.split("-"))
    seeds = range(first, last + 1)
    failed = []
    for name in args.grades.split(","):
        model = GRADES[name]
        per = {which: [] for which in args.which.split(",")}
        cpu0 = time.process_time()
        for seed in seeds:
            log = sim.simulate(sim.racetrack(args.duration, wait_s=30.0), model,
                               imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=seed,
                               gnss=GNSS[args.gnss])
            for which in per:
                cfg = load_config(None, None)
                if which == "true":
                    cfg.imu = dataclasses.replace(model)
                res = solve(log, cfg, SolveOptions(gnss_outages=OUTAGES, tune=which == "default"))
                per[which].append(scores(log, res))
        print(f"== grade {name}, {args.gnss} GNSS, seeds {first}-{last} "
              f"({time.process_time() - cpu0:.0f} CPU-s)")
        saved[name] = {which: [{c: [v.tolist() for v in r[c]] for c in r} for r in runs]
                       for which, runs in per.items()}
        for which, runs in per.items():
            bad = []
            print(f"  {which}: component   2-sigma pooled %      NEES (+- s.e.)"
                  f"                     single runs outside band %")
            for comp in runs[0]:
                z2 = np.array([r[comp][0] for r in runs])
                fr = np.array([r[comp][1] for r in runs])
                pooled = fr.mean(axis=0)
                se = z2.std(axis=0, ddof=1) / np.sqrt(len(runs)) if len(runs) > 1 else 0 * pooled
                outside = np.mean((fr < BAND[0]) | (fr > BAND[1]), axis=0)
                flag = np.any((pooled < BAND[0]) | (pooled > BAND[1]))
                if flag:
                    bad.append(comp)
                print(f"    {comp:14s} " + " ".join(f"{100 * p:5.1f}" for p in pooled)
                      + "   " + " ".join(f"{m:4.2f}+-{s:4.2f}" for m, s in zip(z2.mean(0), se))
                      + "   " + " ".join(f"{100 * o:3.0f}" for o in outside)
                      + ("   << outside 85-99.5 %" if flag else ""))
            verdict = "every pooled fraction in 85-99.5 %" if not bad else "outside: " + ", ".join(bad)
            print(f"  {which}: {verdict}")
            if bad:
                failed.append(f"{name} {which}")
    print("failed:", ", ".join(failed) if failed else "none")
    if args.save:
        Path(args.save).write_text(json.dumps({"gnss": args.gnss, "seeds": [first, last],
                                               "duration_s": args.duration, "scores": saved}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
