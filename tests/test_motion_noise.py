"""White noise in operation (insproc.estimation.motion_noise) and the ceiling it puts on the
identified white noise (issue 11, the copter's regression against its onboard EKF).

Two mechanisms a rest period cannot tell apart: a multirotor's vibration in flight (real white
noise, above the figure before arming) and GNSS errors correlated in time that the receiver's
sigmas leave out (not IMU noise at all, but the likelihood of white-noise innovations takes the
white noise up to explain them). The operating measurement must see the first, and the
identified value must stay with the truth under the second."""

import dataclasses
import math

import numpy as np
import pytest

from insproc import sim
from insproc.config import DEG, load_config
from insproc.estimation import motion_noise
from insproc.estimation.tuning import rest_noise_per_axis
from insproc.pipeline import SolveOptions, solve
from tests.tuning_grid import MID_GRADE, OUTAGES

#: the multirotor hovers still (copter_hover waits 15 s) with its motors off (as if) before
#: this, s; from then on its white noise is FLIGHT_X
#: times the sensors' own
ARMED_S = 14.0
FLIGHT_X = 4.0


def _multirotor_vibrating_in_flight(seed=5):
    """A copter-hover course whose IMU (the MID_GRADE's noise at rest) gets, from ARMED_S on,
    extra white noise that makes its densities FLIGHT_X times the rest figures: the motors'
    vibration aliased into the samples, as on the sample ArduPilot copter."""
    log = sim.simulate(sim.copter_hover(120.0), MID_GRADE, imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=seed)
    imu = log.imu
    rng = np.random.default_rng(seed + 100)
    dt = float(np.median(np.diff(imu.time_s)))
    on = imu.time_s >= ARMED_S
    extra = math.sqrt(FLIGHT_X ** 2 - 1.0)
    g, a = imu.gyro.copy(), imu.accel.copy()
    # white noise of density q: per-sample increment sigma q sqrt(dt) (rate sigma q / sqrt(dt))
    scale = math.sqrt(dt) if imu.increments else 1.0 / math.sqrt(dt)
    g[on] += rng.normal(0.0, extra * MID_GRADE.gyro_arw * scale, (on.sum(), 3))
    a[on] += rng.normal(0.0, extra * MID_GRADE.accel_vrw * scale, (on.sum(), 3))
    return dataclasses.replace(log, imu=dataclasses.replace(imu, gyro=g, accel=a))


def test_operating_noise_sees_the_vibration_that_the_rest_period_lacks():
    log = _multirotor_vibrating_in_flight()
    rest = rest_noise_per_axis(log.imu, (0.5, ARMED_S - 0.5))
    flight = motion_noise.in_motion_noise_per_axis(log.imu, ARMED_S, 120.0)
    assert flight["windows"] >= 40
    truth = {"gyro_arw_deg_sqrt_h": MID_GRADE.gyro_arw * 60.0 / DEG,
             "accel_vrw_m_s_sqrt_h": MID_GRADE.accel_vrw * 60.0}
    for key, value in truth.items():
        # at rest: the sensors' own noise; in flight FLIGHT_X times it, through the hover,
        # the translations and the yaw turns (the upper quartile of the 2 s windows stands a
        # few per cent above the median of a white sample)
        assert np.all(np.abs(np.array(rest[key]) / value - 1.0) < 0.15), (key, rest[key])
        got = np.array(flight[key]) / (FLIGHT_X * value)
        assert np.all((0.9 < got) & (got < 1.25)), (key, flight[key])
    # a window over the rest period is left out when asked
    mixed = motion_noise.in_motion_noise_per_axis(log.imu, 0.0, 120.0, rest=(0.0, ARMED_S))
    assert mixed["windows"] == flight["windows"]


def test_too_short_a_stretch_gives_no_figure():
    log = _multirotor_vibrating_in_flight()
    assert motion_noise.in_motion_noise_per_axis(log.imu, ARMED_S, ARMED_S + 6.0) is None


@pytest.fixture(scope="module")
def correlated_gnss_run():
    # a receiver that reports only its fix-to-fix scatter (0.5 m) over a 2 m error correlated
    # over a minute: the white-noise likelihood, without the ceiling, took the accelerometers'
    # white noise to 1.63 m/s/sqrt(h), 32x the truth (0.05), with the GNSS scale left at 1
    gnss = sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0), pos_gm_sigma_m=(2.0, 2.0, 3.0),
                         pos_gm_tau_s=60.0, reported_pos_sigma_m=(0.5, 0.5, 1.0))
    log = sim.simulate(sim.racetrack(600.0, wait_s=30.0), MID_GRADE, imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=3, gnss=gnss)
    return solve(log, load_config(None, None), SolveOptions(gnss_outages=OUTAGES, tune=True))


def test_white_noise_does_not_absorb_correlated_gnss_error(correlated_gnss_run):
    nm = correlated_gnss_run.stats["noise_model"]
    p = nm["parameters"]
    truth = {"gyro_arw_deg_sqrt_h": MID_GRADE.gyro_arw * 60.0 / DEG,
             "accel_vrw_m_s_sqrt_h": MID_GRADE.accel_vrw * 60.0}
    for name, value in truth.items():
        assert value / 2.0 < p[name]["value"] < 2.0 * value, (name, p[name])
        # the ceiling is the operating figure's (about the truth on this log) times the factor
        assert p[name]["ceiling"] < 1.5 * motion_noise.CEILING_FACTOR * value, p[name]
    assert len(nm["in_motion_per_axis"]["accel_vrw_m_s_sqrt_h"]) == 3


def test_realignment_leaves_out_the_rest_noise_comparisons_only():
    # the realignment with the identified model (pipeline.realigned) drops these: that white
    # noise came from the motion, above the rest figure on purpose
    from insproc.estimation.imu_noise import compare_noise, is_noise_comparison

    said: list[str] = []
    for measured in (4.0, 0.25, 1e-6):
        for name in ("gyro ARW", "accel VRW"):
            compare_noise(name, measured, 1.0, 1.0, "u", said)
    assert len(said) == 6 and all(is_noise_comparison(w) for w in said), said
    assert not is_noise_comparison("measured GNSS latency 0.2 s")
