"""A multipath-like GNSS position error (a 14 m offset that builds up, holds 20 s and goes
away, while GNSS velocity stays good) is rejected, and the solution does not follow it."""

import dataclasses

import numpy as np

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.nav import earth
from insproc.pipeline import SolveOptions, solve

START, END = 100.0, 126.0


def _horizontal_errors(sol, truth):
    idx = np.clip(np.searchsorted(truth.time_s, sol.time_s), 0, len(truth.time_s) - 1)
    e = earth.lla_difference_ned(sol.lla, truth.lla[idx])
    return np.hypot(e[:, 0], e[:, 1])


def test_multipath_episode_is_rejected_and_the_solution_holds():
    log = sim.simulate(sim.racetrack(200.0, wait_s=20.0), IMU_PRESETS["consumer"],
                       imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=9)
    g = log.gnss
    ramp = np.clip(np.minimum((g.time_s - START) / 3.0, (END - g.time_s) / 3.0), 0.0, 1.0)
    ned = earth.lla_to_ned(g.lla, g.lla[0]) + np.outer(ramp, [8.0, -9.0, 6.0])
    log = dataclasses.replace(log, gnss=dataclasses.replace(g, lla=earth.ned_to_lla(ned,
                                                                                     g.lla[0])))
    result = solve(log, load_config(None, "consumer"),
                   SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(3.0)))
    rec = result.innovations["gnss_pos"]
    inside = (rec.time_s > START + 3.0) & (rec.time_s < END - 3.0)
    assert (~rec.accepted[inside]).mean() > 0.9  # the offset fixes are gated out
    assert result.stats["updates"]["gnss_pos"]["reacquired"] == 0
    for sol in (result.forward, result.smoothed):
        h = _horizontal_errors(sol, log.truth)
        during = (sol.time_s > START) & (sol.time_s < END)
        after = sol.time_s > END + 10.0
        assert h[during].max() < 3.0, sol.label  # the offset is 14 m
        assert h[after].max() < 1.0, sol.label
