"""The simulated drive with a 40 s rest that the ZUPT/ZARU consistency tests diagnose."""

from __future__ import annotations

import math

from insproc import sim
from insproc.config import ImuModel, load_config
from insproc.diagnostics import diagnose
from insproc.pipeline import SolveOptions, solve


def rest_drive_diagnosis(imu: ImuModel, seed: int = 4):
    """(diagnose report, RunResult) of a 150 s racetrack after a 40 s wait, IMU ``imu`` at
    50 Hz, GNSS 5 Hz with 0.5/0.5/1.0 m sigmas, solved with the consumer preset, tune off and
    the initial yaw given (0 +/- 2 deg)."""
    log = sim.simulate(sim.racetrack(150.0, wait_s=40.0), imu, imu_rate_hz=50.0,
                       gnss_rate_hz=5.0, gnss=sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0)),
                       seed=seed)
    result = solve(log, load_config(None, "consumer"),
                   SolveOptions(initial_yaw=0.0, initial_yaw_sigma=math.radians(2.0),
                                tune=False))
    return diagnose(result, truth=log.truth), result
