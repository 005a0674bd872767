"""Physics of the strapdown mechanization against analytic truth."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd

LAT, LON, H = np.radians(47.4), np.radians(8.5), 500.0


def stationary_increments(euler, fs, duration, accel_bias=(0.0, 0.0, 0.0)):
    """Exact increments of an IMU at rest on the Earth (rotating with it)."""
    q = attitude.quat_from_euler(euler)
    c = attitude.quat_to_dcm(q)
    n = int(duration * fs)
    f_b = c.T @ np.array([0.0, 0.0, -earth.gravity(LAT, H)]) + np.asarray(accel_bias)
    w_b = c.T @ earth.earth_rate_ned(LAT)
    dt = np.full(n, 1.0 / fs)
    return q, dt, np.tile(w_b / fs, (n, 1)), np.tile(f_b / fs, (n, 1))


def test_stationary_perfect_imu_stays_put_for_an_hour():
    euler = np.radians([2.0, -3.0, 40.0])
    q, dt, dth, dv = stationary_increments(euler, 400.0, 3600.0)
    out = sd.integrate(sd.make_nav_state([LAT, LON, H], [0, 0, 0], q), dth, dv, dt)
    err = earth.lla_difference_ned(out[-1, :3], np.array([LAT, LON, H]))
    assert np.all(np.abs(err) < 1e-3), err  # millimetres after 1.44 million steps
    assert np.all(np.abs(out[-1, 3:6]) < 1e-6)
    att_err = attitude.wrap_angle(attitude.euler_from_quat(out[-1, 6:10]) - euler)
    assert np.all(np.abs(att_err) < 1e-9)
    assert np.allclose(np.linalg.norm(out[:, 6:10], axis=1), 1.0, atol=1e-12)


def test_accelerometer_bias_excites_schuler_oscillation():
    bias = 1e-3  # m/s^2 along the (north-pointing) x axis
    fs, duration = 20.0, 6000.0
    q, dt, dth, dv = stationary_increments(np.zeros(3), fs, duration, (bias, 0.0, 0.0))
    out = sd.integrate(sd.make_nav_state([LAT, LON, H], [0, 0, 0], q), dth, dv, dt)
    t = np.arange(len(out)) / fs
    r_m, r_n = earth.radii(LAT)
    omega_s = np.sqrt(earth.gravity(LAT, H) / (np.sqrt(r_m * r_n) + H))
    period = 2 * np.pi / omega_s
    assert period / 60 == pytest.approx(84.4, abs=0.2)
    vn = out[:, 3]
    crossings = t[np.flatnonzero(np.diff(np.sign(vn[10:])) != 0) + 10]
    assert crossings[0] == pytest.approx(period / 2, rel=5e-3)
    assert crossings[1] == pytest.approx(period, rel=5e-3)
    north = earth.lla_difference_ned(out[:, :3], np.array([LAT, LON, H]))[:, 0]
    assert north.max() == pytest.approx(2 * bias / omega_s**2, rel=0.02)
    assert np.abs(vn).max() == pytest.approx(bias / omega_s, rel=0.02)


def test_rates_to_increments_is_exact_for_linear_signals():
    t = np.linspace(0.0, 1.0, 101)
    rate = np.column_stack([t, 2 * t, np.ones_like(t)])
    t_out, dt, dth, dv = sd.increments_from_rates(t, rate, rate)
    # the integral of a linear signal over each interval, exactly
    expected = np.column_stack([(t[1:] ** 2 - t[:-1] ** 2) / 2, t[1:] ** 2 - t[:-1] ** 2, dt])
    assert np.allclose(dth, expected, rtol=0, atol=1e-15)
    assert np.allclose(dv, expected, rtol=0, atol=1e-15)
    assert np.array_equal(t_out, t[1:])


def test_constant_velocity_along_a_meridian():
    """A level vehicle moving north at constant speed: the mechanization must hold speed and
    arrive where the ellipsoid geometry says."""
    fs, duration, speed = 100.0, 600.0, 20.0
    n = int(fs * duration)
    q = attitude.quat_from_euler(np.zeros(3))
    nav = sd.make_nav_state([LAT, LON, H], [speed, 0, 0], q)
    # exact sensor outputs change slowly with latitude; build them sample by sample from truth
    # truth latitude: the meridian radius changes along the way, so integrate it accurately
    sol = solve_ivp(lambda t, y: [speed / (earth.radii(y[0])[0] + H)], (0.0, duration), [LAT],
                    t_eval=np.arange(n + 1) / fs, rtol=1e-12, atol=1e-14)
    lat = sol.y[0]
    mid = 0.5 * (lat[1:] + lat[:-1])
    w_ie = np.stack([earth.OMEGA_IE * np.cos(mid), 0 * mid, -earth.OMEGA_IE * np.sin(mid)], 1)
    rm_mid, rn_mid = earth.radii(mid)
    w_en = np.stack([0 * mid, -speed / (rm_mid + H), 0 * mid], 1)
    g = earth.gravity(mid, H)
    coriolis = np.cross(2 * w_ie + w_en, np.array([speed, 0.0, 0.0]))
    f_n = coriolis - np.stack([0 * mid, 0 * mid, g], 1)
    dt = np.full(n, 1.0 / fs)
    # body = NED (level, north-pointing) and the nav frame turns with w_in: body rate = w_in
    out = sd.integrate(nav, (w_ie + w_en) / fs, f_n / fs, dt)
    assert np.all(np.abs(out[-1, 3:6] - [speed, 0, 0]) < 1e-3)
    err = earth.lla_difference_ned(out[-1, :3], np.array([lat[-1], LON, H]))
    assert np.all(np.abs(err) < 0.01), err


def _truth_run(trajectory, fs, two_sample=True):
    """Integrate a perfect simulated IMU from the true initial state; return errors vs truth."""
    from insproc import sim

    log = sim.simulate(trajectory, None, imu_rate_hz=fs, gnss_rate_hz=None)
    t, dt, dth, dv = sd.imu_increments(log.imu)
    start = sim.Kinematics(trajectory).truth(np.array([trajectory.t_start]))
    nav0 = sd.make_nav_state(start.lla[0], start.vel_ned[0],
                             attitude.quat_from_euler(start.euler[0]))
    out = sd.integrate(nav0, dth, dv, dt, two_sample)[1:]
    pos_err = earth.lla_difference_ned(out[:, :3], log.truth.lla)
    att_err = (attitude.rotation_from_quat(out[:, 6:10])
               * attitude.rotation_from_euler(log.truth.euler).inv()).magnitude()
    return pos_err, att_err


def test_coning_motion_needs_the_two_sample_algorithm():
    from insproc import sim

    traj = sim.coning(30.0, half_angle=np.radians(2.0), frequency=2.0)
    _, att_two = _truth_run(traj, 100.0, two_sample=True)
    _, att_one = _truth_run(traj, 100.0, two_sample=False)
    # the coning correction removes the attitude drift a single-sample update accumulates
    assert np.degrees(att_two.max()) < 1e-3
    assert att_one.max() > 50 * att_two.max()


def test_driven_course_follows_independent_truth():
    from insproc import sim

    pos_err, att_err = _truth_run(sim.racetrack(300.0), 100.0)
    assert np.abs(pos_err).max() < 0.01  # metres after 5 minutes of driving laps
    assert np.degrees(att_err.max()) < 1e-4
