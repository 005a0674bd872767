"""A barometer the filter has rejected for long has not failed: the INS height ran off while
the covariance claimed it could not (here: an IMU preset far too optimistic for the sensor,
GNSS withheld and the baro silent for 40 s). It is re-acquired like GNSS, instead of being
rejected for the rest of the outage while the height diverges."""

import dataclasses

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import aiding
from insproc.nav import earth
from insproc.pipeline import SolveOptions, solve


def _vertical_error_after_baro_returns(log, reacquire, monkeypatch, rerun=False):
    monkeypatch.setattr(aiding.BaroAltitude, "reacquire", reacquire)
    cfg = load_config(None, "tactical")  # the simulated IMU is consumer grade
    cfg.filter.reacquire_rerun = rerun  # the boosted re-run would hide the mechanism
    result = solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(3.0),
                                          gnss_outages=[(100.0, 80.0)]))
    f, tr = result.forward, log.truth
    idx = np.clip(np.searchsorted(tr.time_s, f.time_s), 0, len(tr.time_s) - 1)
    err = earth.lla_difference_ned(f.lla, tr.lla[idx])
    late = (f.time_s > 150.0) & (f.time_s < 180.0)
    return float(np.abs(err[late, 2]).max()), result.stats["updates"]["baro"]


@pytest.fixture(scope="module")
def log():
    log = sim.simulate(sim.racetrack(220.0, wait_s=20.0), IMU_PRESETS["consumer"],
                       imu_rate_hz=100.0, gnss_rate_hz=5.0, baro_rate_hz=20.0, seed=3)
    b = log.baro
    keep = ~((b.time_s > 100.0) & (b.time_s < 140.0))
    return dataclasses.replace(log, baro=dataclasses.replace(
        b, time_s=b.time_s[keep], alt_m=b.alt_m[keep],
        pressure_pa=None if b.pressure_pa is None else b.pressure_pa[keep]))


def test_rejected_baro_is_reacquired_and_bounds_the_height(log, monkeypatch):
    with_it, updates = _vertical_error_after_baro_returns(log, True, monkeypatch)
    without, _ = _vertical_error_after_baro_returns(log, False, monkeypatch)
    assert updates["reacquired"] >= 1
    # measured: 2.0 m and 40 m. Session 6 measured 0.6 (1.2 on its final main) with the
    # ZUPTs of the first rest all rejected (74 of 76: the tactical preset's velocity cannot
    # follow a consumer accelerometer); now that rest re-acquires (rest_updates), and over
    # seeds 4-7 the height at the end is 14/0.9/1.5/36 m instead of 25/24/14/21 m
    assert with_it < 2.5 and without > 20.0, (with_it, without)
    # with the re-run over the baro's silence the height stays bounded too (1.1 m measured)
    rerun, _ = _vertical_error_after_baro_returns(log, True, monkeypatch, rerun=True)
    assert rerun < 2.0, rerun
