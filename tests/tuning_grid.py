"""Simulated IMU grades for checking noise identification (tests/test_tuning.py and
benchmarks/tuning_grid.py): a drive round a racetrack with a rest at the start and GNSS outages,
solved with the preset, with the true model, and by default (identified from the log)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from insproc import sim
from insproc.config import DEG, G0, IMU_PRESETS, ImuModel, load_config
from insproc.nav import earth
from insproc.pipeline import SolveOptions, solve


def _geometric_mean(a: ImuModel, b: ImuModel) -> ImuModel:
    return ImuModel(**{f: math.sqrt(getattr(a, f) * getattr(b, f))
                       for f in ("gyro_arw", "accel_vrw", "gyro_bias_sigma", "accel_bias_sigma",
                                 "gyro_bias_tau_s", "accel_bias_tau_s")})


#: the grades: each preset's, and one between consumer and industrial (geometric means)
GRADES: dict[str, ImuModel] = {name: dataclasses.replace(m) for name, m in IMU_PRESETS.items()}
GRADES["consumer/industrial"] = _geometric_mean(IMU_PRESETS["consumer"],
                                                IMU_PRESETS["industrial"])
#: a mid-grade MEMS IMU (10 deg/h, 2 mg) with noisier white noise than the industrial preset
MID_GRADE = ImuModel(gyro_arw=0.3 * DEG / 60.0, accel_vrw=0.05 / 60.0,
                     gyro_bias_sigma=10.0 * DEG / 3600.0, accel_bias_sigma=2e-3 * G0,
                     gyro_bias_tau_s=600.0, accel_bias_tau_s=1200.0)
#: 60 s GNSS outages every 180 s from 120 s
OUTAGES = [(120.0, 60.0, 180.0)]
#: (report name, unit factor from SI, ImuModel attribute) of the identified IMU parameters
IMU_PARAMETERS = (("gyro_arw_deg_sqrt_h", 60.0 / DEG, "gyro_arw"),
                  ("accel_vrw_m_s_sqrt_h", 60.0, "accel_vrw"),
                  ("gyro_bias_sigma_deg_h", 3600.0 / DEG, "gyro_bias_sigma"),
                  ("accel_bias_sigma_mg", 1.0 / (1e-3 * G0), "accel_bias_sigma"))


def simulate(model: ImuModel, duration_s: float = 600.0, seed: int = 3):
    return sim.simulate(sim.racetrack(duration_s, wait_s=30.0), model, imu_rate_hz=100.0,
                        gnss_rate_hz=5.0, seed=seed)


def runs(log, model: ImuModel, preset: str = "consumer", outages=OUTAGES) -> dict:
    """Solve ``log`` with ``preset`` as it is, with the true ``model``, and by default (the
    preset as the start of noise identification)."""
    true_cfg = load_config(None, None)
    true_cfg.imu = dataclasses.replace(model)
    out = {"preset": solve(log, load_config(None, preset), SolveOptions(gnss_outages=outages)),
           "true": solve(log, true_cfg, SolveOptions(gnss_outages=outages)),
           "default": solve(log, load_config(None, None),
                            SolveOptions(gnss_outages=outages, tune=True))}
    return out


def errors(log, sol, skip_s: float = 30.0) -> dict:
    """Position (NED m), velocity (NED m/s) and attitude (roll, pitch, yaw rad) errors against
    the truth with their sigmas, after the first ``skip_s`` seconds."""
    idx = np.clip(np.searchsorted(log.truth.time_s, sol.time_s), 0, len(log.truth.time_s) - 1)
    late = sol.time_s > sol.time_s[0] + skip_s
    pos = earth.lla_difference_ned(sol.lla, log.truth.lla[idx])
    vel = sol.vel_ned - log.truth.vel_ned[idx]
    att = (sol.euler - log.truth.euler[idx] + np.pi) % (2 * np.pi) - np.pi
    return {k: (e[late], s[late]) for k, e, s in (("pos", pos, sol.pos_sigma_ned),
                                                   ("vel", vel, sol.vel_sigma_ned),
                                                   ("att", att, sol.euler_sigma))}


def metrics(log, result) -> dict:
    """Forward outage drift (RMS over the outages of the horizontal maximum, m), smoothed
    position (m) and attitude (deg, per axis) RMS, and the 2-sigma fractions per component of
    the forward and smoothed solutions."""
    drift = math.sqrt(np.mean([r["forward"]["horizontal_max_m"] ** 2
                               for r in result.stats["outage_drift"]]))
    e = errors(log, result.smoothed)
    frac = {}
    for label in ("forward", "smoothed"):
        for kind, (err, sig) in errors(log, getattr(result, label)).items():
            frac[f"{label} {kind}"] = np.mean(np.abs(err) < 2.0 * sig, axis=0)
    return {"drift_m": drift,
            "pos_rms_m": math.sqrt(np.mean(np.sum(e["pos"][0] ** 2, axis=1))),
            "att_rms_deg": np.degrees(np.sqrt(np.mean(e["att"][0] ** 2, axis=0))),
            "within_2_sigma": frac}
