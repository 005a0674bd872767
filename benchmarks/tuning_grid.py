"""Noise identification on simulated IMU grades (each preset's and one between): the default
run against the run given the true model and against the consumer preset as it is.

    /work/venv/bin/python benchmarks/tuning_grid.py [--duration S] [--seed N]

Prints per grade: forward outage drift (RMS over 60 s outages), smoothed position and attitude
RMS, the lowest and highest 2-sigma fraction over every component (forward and smoothed), the
identified IMU parameters against the truth (a bias sigma's 1-sigma range counts its
correlation time's uncertainty; also given with the time held, and the bias's driving noise
2 sigma^2 / tau as a random-walk density, which is what 600 s pin down), and a verdict
against issue 11's checks (within 10 % of the true model, 2-sigma fractions in 85-99.5 %).
Exit code 1 when a grade fails.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from tuning_grid import GRADES, IMU_PARAMETERS, metrics, runs, simulate  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--grades", default=",".join(GRADES))
    args = ap.parse_args()
    failed = []
    for name in args.grades.split(","):
        model = GRADES[name]
        t0 = time.perf_counter()
        log = simulate(model, args.duration, args.seed)
        res = runs(log, model)
        m = {k: metrics(log, r) for k, r in res.items()}
        print(f"== grade {name} ({time.perf_counter() - t0:.0f} s)")
        for k, v in m.items():
            fr = np.concatenate(list(v["within_2_sigma"].values()))
            print(f"  {k:8s} drift {v['drift_m']:7.2f} m  smoothed pos {v['pos_rms_m']:.3f} m  "
                  f"att {np.round(v['att_rms_deg'], 3).tolist()} deg  "
                  f"2-sigma {100 * fr.min():.0f}-{100 * fr.max():.0f} %")
        d, t = m["default"], m["true"]
        low = {k: f for k, f in d["within_2_sigma"].items() if f.min() < 0.85 or f.max() > 0.995}
        for k, f in low.items():
            print(f"    2-sigma outside 85-99.5 %: {k} {np.round(100 * f, 1).tolist()}")
        st = res["default"].stats["noise_model"].get("self_test")
        if st:
            print(f"    self-test: {st['verdict']}")
            for cand, sc in st["scores"].items():
                print(f"      {cand:10s} " + ", ".join(f"{k} {v:.3g}" for k, v in sc.items()
                                                  if not isinstance(v, list)))
        nm = res["default"].stats["noise_model"]["parameters"]
        for pname, factor, attr in IMU_PARAMETERS:
            if pname in nm:
                p = nm[pname]
                rng = p.get("range_1sigma") or p.get("prior_range_1sigma") or [p["value"]] * 2
                tau = (f", tau {p['tau_s']:.0f} s (truth {getattr(model, tau_attr):.0f})"
                       if "tau_s" in p and (tau_attr := attr.replace("_sigma", "_tau_s")) else "")
                print(f"    {pname:24s} truth {getattr(model, attr) * factor:9.4g}  identified "
                      f"{p['value']:9.4g} (1-sigma {rng[0]:.4g}-{rng[1]:.4g}, start "
                      f"{p['start']:.4g}"
                      f"{', identified' if p['identified'] else ', not identified'}"
                      f"{' (prior range)' if 'prior_range_1sigma' in p else ''}"
                      f"{', at the rest floor' if p.get('at_rest_floor') else ''}{tau})")
                if "range_1sigma_tau_held" in p:
                    # what the log pins: the bias's driving noise (see tuning.identify)
                    walk, held = p["driving_walk"], p["range_1sigma_tau_held"]
                    true_walk = (getattr(model, attr) * factor
                                 * np.sqrt(2.0 / getattr(model, tau_attr)) * 60.0)
                    print(f"    {'':24s} with tau held {held[0]:.4g}-{held[1]:.4g}; "
                          f"{walk['name']} truth {true_walk:.4g} identified {walk['value']:.4g} "
                          f"(1-sigma {walk['range_1sigma'][0]:.4g}-{walk['range_1sigma'][1]:.4g})")
        att_ok = np.all(d["att_rms_deg"] <= 1.1 * t["att_rms_deg"] + 1e-3)
        ok = (d["drift_m"] <= 1.1 * t["drift_m"] and d["pos_rms_m"] <= 1.1 * t["pos_rms_m"]
              and att_ok)
        print(f"  verdict: {'within' if ok else 'NOT within'} 10 % of the true model"
              f"{'' if not low else '; some 2-sigma fractions outside 85-99.5 %'}")
        if not ok:
            failed.append(name)
    print("failed:", ", ".join(failed) if failed else "none")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
