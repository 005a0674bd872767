"""A vehicle standing still cannot learn its heading from a MEMS gyro (Earth rate is far below
the bias) nor from the accelerometers: the filter must not claim it does. Before the dynamics
matrix used a low-passed, noise-shrunk specific force, accelerometer noise and uncorrected
bias looked like horizontal accelerations, and a consumer IMU at rest "found" its heading
to 3-4 deg while it was 10-25 deg off.

Session 6: two more sources of such false information, both sharper the more precise the ZUPT
(a ZUPT at the IMU's own noise level took the heading from 10 to 5.8 deg and moved the estimate
7 deg): the stationary alignment's initial covariance was diagonal (its tilt, bias and heading
errors are correlated, and the biases drift from the window's start to its mean; see
insproc.estimation.rest_prior), and the horizontal specific force in the dynamics matrix at
rest is the uncorrected bias error, not an acceleration (it is set to rest at each ZUPT)."""

import dataclasses

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.pipeline import SolveOptions, solve


def _heading_after_rest(preset, seed, **aiding):
    log = sim.simulate(sim.stationary(300.0), IMU_PRESETS[preset], imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=seed)
    log.mag = None  # no magnetometer: nothing can show the heading
    true_yaw = log.truth.euler[0, 2]
    config = load_config(None, preset)
    config = dataclasses.replace(config, aiding=dataclasses.replace(config.aiding, **aiding))
    result = solve(log, config, SolveOptions(initial_yaw=true_yaw + np.radians(10.0),
                                             initial_yaw_sigma=np.radians(10.0)))
    f = result.forward
    sigma = np.degrees(f.euler_sigma[-1, 2])
    error = np.degrees(np.angle(np.exp(1j * (f.euler[-1, 2] - true_yaw))))
    return sigma, error


@pytest.mark.parametrize("preset,seed", [("consumer", 0), ("consumer", 2), ("industrial", 1)])
def test_heading_sigma_does_not_shrink_while_standing_still(preset, seed):
    sigma, error = _heading_after_rest(preset, seed)
    # it started at 10; it was 3.8-5.7 before the first fix, 8.0-9.7 before session 6's
    # (measured now 9.4-10.0)
    assert sigma > 9.0, (sigma, error)
    assert abs(error) < 3.0 * sigma, (sigma, error)
    # and the estimate was not pulled around by noise it mistook for information
    assert abs(error - 10.0) < 2.5, error


@pytest.mark.parametrize("preset,seed", [("consumer", 0), ("industrial", 1)])
def test_a_precise_zupt_gives_no_heading_either(preset, seed):
    # 0.1 mm/s: a quarter of a consumer accelerometer's white velocity noise per update; a
    # ZUPT that precise took the heading sigma to 6.4 deg (consumer 0) before session 6
    sigma, error = _heading_after_rest(preset, seed, identify_rest_noise=False,
                                       zupt_sigma_m_s=1e-4)
    assert sigma > 9.0, (sigma, error)  # measured 9.4 and 10.0
    assert abs(error - 10.0) < 2.5, error  # measured 8.7 and 9.2
