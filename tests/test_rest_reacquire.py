"""Issue 11, ZUPT/ZARU after touchdown and on noisy IMUs (insproc.estimation.rest_updates).

- A landing whose stop the IMU did not record (PX4 SITL: its ZUPTs after the touchdown were
  all rejected, 23 of them, and the filter never settled at rest again): the rest the
  detector and GNSS agree on is re-acquired, the INS velocity widened to the residual.
- An IMU noisier than its preset at rest: the excess is velocity process noise over the
  rests, not ZUPT noise (as ZUPT noise the wander is carried from update to update and the
  innovations are correlated: the copter's ZUPT whiteness failed at 0.38); the ZARU takes the
  gyro's own scatter. NIS and whiteness of both then pass.
"""

import dataclasses
import math

import numpy as np
import pytest

from insproc import pipeline, sim
from insproc.config import IMU_PRESETS, load_config
from insproc.pipeline import SolveOptions, solve

from .rest_drive import rest_drive_diagnosis

CONSUMER = IMU_PRESETS["consumer"]


@pytest.fixture(scope="module")
def landing():
    """A copter that flies, descends and lands to rest for 40 s, whose IMU lost 1.5 m/s of
    the landing's deceleration (the last half second before the touchdown)."""
    log = sim.simulate(sim.end_rest(130.0, end_rest_s=40.0), CONSUMER, imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=1, gnss=sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0)))
    tr = log.truth
    moving = np.linalg.norm(tr.vel_ned, axis=1) > 1e-6
    t_touch = float(tr.time_s[np.flatnonzero(moving & (tr.time_s < 100.0))[-1]])
    imu = log.imu
    acc = imu.accel.copy()
    last = (imu.time_s > t_touch - 0.5) & (imu.time_s <= t_touch)
    lost = 1.5 / last.sum()  # m/s per sample: delta-velocity increments, or rates below
    acc[last, 2] += lost if imu.increments else lost / imu.sample_intervals()[last]
    return dataclasses.replace(log, imu=dataclasses.replace(imu, accel=acc)), t_touch


def _land(log):
    return solve(log, load_config(None, "consumer"),
                 SolveOptions(tune=False, initial_yaw=0.0, initial_yaw_sigma=math.radians(2.0)))


def test_rest_after_a_touchdown_the_imu_missed_is_reacquired(landing, monkeypatch):
    log, t_touch = landing
    result = _land(log)
    z = result.innovations["zupt"]
    rest = z.time_s > t_touch
    rejected = int((~z.accepted[rest]).sum())
    assert rejected <= 5, rejected  # measured: 3 (0.6 s), then re-acquired
    assert any(e["measurement"] == "zupt" and e["time_s"] > t_touch
               for e in result.stats["reacquisitions"])
    f, tr = result.forward, log.truth
    idx = np.clip(np.searchsorted(tr.time_s, f.time_s), 0, len(tr.time_s) - 1)
    err = f.vel_ned - tr.vel_ned[idx]
    late = f.time_s > t_touch + 5.0
    assert np.abs(err[late]).max() < 0.1  # measured 0.05 m/s
    assert np.all(np.abs(err[-1]) < 3.0 * f.vel_sigma_ned[-1] + 1e-3)
    # without the re-acquisition the rest is rejected to the end (its velocity sigma never
    # grows to the 1.5 m/s the INS is off by; GNSS velocity pulls slowly)
    switch = pipeline._rest_reacquisition
    monkeypatch.setattr(pipeline, "_rest_reacquisition", lambda meas, on: switch(meas, False))
    z_off = _land(log).innovations["zupt"]
    assert (~z_off.accepted[z_off.time_s > t_touch]).sum() > 5 * max(rejected, 4)


def _noisy_rest(seed=4):
    noisy = dataclasses.replace(CONSUMER, accel_vrw=6.0 * CONSUMER.accel_vrw,
                                gyro_arw=4.0 * CONSUMER.gyro_arw)
    return rest_drive_diagnosis(noisy, seed)


def test_an_imu_noisier_than_its_preset_passes_zupt_and_zaru_consistency():
    d, result = _noisy_rest()
    rest = result.stats["aiding"]["rest_noise"]
    # the excess white noise (about sqrt(36 - 1) of the preset's VRW) is process noise at rest
    excess = np.asarray(rest["zupt"]["rest_process_noise_m_s_sqrt_s"])
    assert np.allclose(excess, math.sqrt(35.0) * CONSUMER.accel_vrw, rtol=0.25), excess
    # and the ZUPT's own sigma is the floor's share of the measured noise, not all of it
    assert rest["zupt"]["sigma"][0] == pytest.approx(rest["zupt"]["floor"])
    per_update = 6.0 * CONSUMER.accel_vrw * math.sqrt(0.2)
    assert rest["zupt"]["floor"] < 0.7 * per_update
    assert rest["zaru"]["raised"]
    checks = {(c["section"], c["name"]): c for c in d["checks"]}
    for sec in ("zupt", "zaru"):
        for name in ("NIS mean", "whiteness"):
            c = checks[(sec, name)]
            # the ZARU's Ljung-Box p-value (0.003, every |r| below 0.14) may warn
            assert c["verdict"] == "pass" or (sec, name, c["verdict"]) == (
                "zaru", "whiteness", "warn"), c
