"""Earth's rotation rate as a run parameter: time-reversed processing is a forward run in a
world spinning the other way (reversed increments, gyro increments and velocity negated,
accelerometer increments as they are, earth_rate = -OMEGA_IE)."""

import numpy as np
import pytest

from insproc import sim
from insproc.config import preset_imu
from insproc.estimation import error_model
from insproc.estimation.aiding_residuals import NonHolonomic
from insproc.estimation.ekf import InitialState, run_forward
from insproc.estimation.measurements import GnssVelocity
from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd

FS = 100.0


@pytest.fixture(scope="module")
def drive():
    """A minute of the simulated racetrack (straights and turns), perfect IMU."""
    traj = sim.racetrack(60.0)
    log = sim.simulate(traj, None, imu_rate_hz=FS, gnss_rate_hz=None)
    t, dt, dth, dv = sd.imu_increments(log.imu)
    start = sim.Kinematics(traj).truth(np.array([traj.t_start]))
    nav0 = sd.make_nav_state(start.lla[0], start.vel_ned[0],
                             attitude.quat_from_euler(start.euler[0]))
    return nav0, dt, dth, dv


def _reversed(nav_end, dt, dth, dv):
    nav = nav_end.copy()
    nav[3:6] = -nav[3:6]
    return nav, dt[::-1].copy(), -dth[::-1].copy(), dv[::-1].copy()


def _difference(nav_a, nav_b):
    pos = earth.lla_difference_ned(nav_a[:3], nav_b[:3])
    att = (attitude.rotation_from_quat(nav_a[6:10])
           * attitude.rotation_from_quat(nav_b[6:10]).inv()).magnitude()
    return np.abs(pos).max(), np.abs(nav_a[3:6] - nav_b[3:6]).max(), att


def test_strapdown_runs_back_to_the_start_with_the_earth_reversed(drive):
    nav0, dt, dth, dv = drive
    end = sd.integrate(nav0, dth, dv, dt)[-1]
    assert np.linalg.norm(earth.lla_difference_ned(end[:3], nav0[:3])) > 200.0
    back_nav, r_dt, r_dth, r_dv = _reversed(end, dt, dth, dv)
    back = sd.integrate(back_nav, r_dth, r_dv, r_dt, True, -earth.OMEGA_IE)[-1]
    back[3:6] = -back[3:6]
    pos, vel, att = _difference(back, nav0)
    assert pos < 2e-3 and vel < 1e-4 and att < 1e-7, (pos, vel, att)
    # the sign matters: with the Earth spinning the usual way the Coriolis and Earth-rate
    # terms of the way back add to those of the way out
    wrong = sd.integrate(back_nav, r_dth, r_dv, r_dt, True, earth.OMEGA_IE)[-1]
    wrong[3:6] = -wrong[3:6]
    assert _difference(wrong, nav0)[0] > 100 * max(pos, 1e-3)


def _filter_end(nav0, dt, dth, dv, earth_rate):
    """The forward filter's nominal state at the end of the increments (no measurements)."""
    # a leading empty sample: the filter starts at the end of sample 0 and mechanizes the rest
    dt = np.concatenate([[dt[0]], dt])
    dth = np.vstack([np.zeros(3), dth])
    dv = np.vstack([np.zeros(3), dv])
    t = np.cumsum(dt)
    imu = preset_imu("consumer")
    layout = error_model.StateLayout()
    P0 = error_model.initial_covariance(layout, 1.0, 0.1, 0.01, imu)
    init = InitialState(time_s=float(t[0]), lla=nav0[:3], vel_ned=nav0[3:6], quat=nav0[6:10],
                        P0=P0)
    run = run_forward(t, dt, dth, dv, init, [], layout, error_model.noise_vector(imu, layout),
                      t[::100], earth_rate=earth_rate)
    try:
        return np.array(run.store.nav[-1])
    finally:
        run.store.close()


def test_filter_kernel_runs_back_to_the_start_with_the_earth_reversed(drive):
    nav0, dt, dth, dv = drive
    end = _filter_end(nav0, dt, dth, dv, earth.OMEGA_IE)
    # the filter's mechanization is the strapdown kernel's
    assert np.allclose(end, sd.integrate(nav0, dth, dv, dt)[-1], rtol=0, atol=1e-9)
    back = _filter_end(*_reversed(end, dt, dth, dv), -earth.OMEGA_IE)
    back[3:6] = -back[3:6]
    pos, vel, att = _difference(back, nav0)
    assert pos < 2e-3 and vel < 1e-4 and att < 1e-7, (pos, vel, att)


def test_error_dynamics_use_the_runs_earth_rate():
    nav = sd.make_nav_state([0.8, 0.1, 300.0], [10.0, -5.0, 0.5],
                            attitude.quat_from_euler(np.radians([5.0, 3.0, 40.0])))
    layout = error_model.StateLayout()
    noise = error_model.noise_vector(preset_imu("consumer"), layout)
    f_n, w_b = np.array([0.3, -0.2, -9.8]), np.array([0.01, -0.02, 0.1])
    F = {}
    for rate in (earth.OMEGA_IE, 0.0, -earth.OMEGA_IE):
        F[rate] = np.zeros((layout.size, layout.size))
        error_model.fill_dynamics(F[rate], nav, f_n, w_b, noise, layout.kernel(), rate)
    # F is affine in the Earth rate, and the Earth-rate part is not zero
    part = F[earth.OMEGA_IE] - F[0.0]
    assert np.abs(part).max() > 1e-5
    assert np.allclose(F[-earth.OMEGA_IE] - F[0.0], -part, rtol=0, atol=1e-15)


@pytest.mark.parametrize("meas", [
    GnssVelocity(np.zeros(1), np.zeros((1, 3)), np.ones((1, 3)), [0.5, -0.3, -0.8]),
    NonHolonomic(np.zeros(1), np.ones((1, 2)), 0.02, -0.05, [1.2, 0.3, 0.4]),
])
def test_lever_arm_velocity_terms_reverse_with_the_earth(meas):
    """The antenna's (or the constraint point's) velocity flips sign in the reversed world:
    velocity, body rate and Earth rate all negated."""
    nav = sd.make_nav_state([0.8, 0.1, 300.0], [10.0, -5.0, 0.5],
                            attitude.quat_from_euler(np.radians([5.0, 3.0, 40.0])))
    motion = np.array([0.05, -0.2, 0.4, 0.0, 0.0, 0.0])
    y, _, _ = meas.residual(0, nav, motion, 0.0, 15)
    rev = nav.copy()
    rev[3:6] = -rev[3:6]
    motion_rev = motion.copy()
    motion_rev[0:3] = -motion_rev[0:3]
    y_rev, _, _ = meas.residual(0, rev, motion_rev, 0.0, 15, earth_rate=-earth.OMEGA_IE)
    assert np.allclose(y_rev, -y, rtol=0, atol=1e-12)
    # with the usual Earth rate it would not be exactly reversed
    y_bad, _, _ = meas.residual(0, rev, motion_rev, 0.0, 15)
    assert np.abs(y_bad + y).max() > 1e-6
