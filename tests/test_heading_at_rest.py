"""A vehicle standing still cannot learn its heading from a MEMS gyro (Earth rate is far below
the bias) nor from the accelerometers: the filter must not claim it does. Before the dynamics
matrix used a low-passed, noise-shrunk specific force, accelerometer noise and uncorrected
bias looked like horizontal accelerations, and a consumer IMU at rest "found" its heading
to 3-4 deg while it was 10-25 deg off."""

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.pipeline import SolveOptions, solve


@pytest.mark.parametrize("preset,seed", [("consumer", 0), ("consumer", 2), ("industrial", 1)])
def test_heading_sigma_does_not_shrink_while_standing_still(preset, seed):
    log = sim.simulate(sim.stationary(300.0), IMU_PRESETS[preset], imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=seed)
    log.mag = None  # no magnetometer: nothing can show the heading
    true_yaw = log.truth.euler[0, 2]
    result = solve(log, load_config(None, preset),
                   SolveOptions(initial_yaw=true_yaw + np.radians(10.0),
                                initial_yaw_sigma=np.radians(10.0)))
    f = result.forward
    sigma = np.degrees(f.euler_sigma[-1, 2])
    error = np.degrees(np.angle(np.exp(1j * (f.euler[-1, 2] - true_yaw))))
    assert sigma > 7.0, (sigma, error)  # it started at 10; it was 3.8-5.7 before the fix
    assert abs(error) < 3.0 * sigma, (sigma, error)
    # and the estimate was not pulled around by noise it mistook for information
    assert abs(error - 10.0) < 5.0, error
