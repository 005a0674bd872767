"""When the forward filter's covariance was too optimistic through an outage (here: a consumer
IMU run with the industrial preset), the first fixes after it are rejected and re-acquired,
which widens the covariance at one epoch; the smoother reads that as a jump and leaves the
drifted outage where it is. The re-run with the process noise raised over the outage lets the
smoother bring the outage back to the fixes on both sides."""

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.pipeline import SolveOptions, solve


@pytest.fixture(scope="module")
def log():
    return sim.simulate(sim.racetrack(240.0, wait_s=20.0), IMU_PRESETS["consumer"],
                        imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=3)


def _drift(log, rerun):
    cfg = load_config(None, "industrial")  # too optimistic for this IMU
    cfg.filter.reacquire_rerun = rerun
    cfg.aiding.baro = False
    result = solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(3.0),
                                          gnss_outages=[(100.0, 40.0)]))
    (row,) = result.stats["outage_drift"]
    return row, result.stats


def test_rerun_lets_the_smoother_close_an_outage_the_filter_was_overconfident_about(log):
    plain, _ = _drift(log, False)
    boosted, stats = _drift(log, True)
    # measured: forward 471 m either way; smoothed 343 m without the re-run, 30 m with it
    assert plain["forward"]["horizontal_max_m"] > 100.0
    assert plain["smoothed"]["horizontal_max_m"] > 0.5 * plain["forward"]["horizontal_max_m"]
    assert boosted["smoothed"]["horizontal_max_m"] < 0.15 * plain["smoothed"]["horizontal_max_m"]
    assert boosted["smoothed"]["horizontal_end_m"] < 2.0
    # the outage's boost; this over-confident run may also re-acquire once more after a few
    # seconds of rejected fixes elsewhere (started at the log's first sample: 231-236 s)
    (boost,) = [b for b in stats["reacquisition_boosts"] if b["start_s"] < 140.0]
    assert boost["start_s"] < 100.0 < 140.0 <= boost["end_s"] + 0.5 and boost["noise_factor"] > 10
