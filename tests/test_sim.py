"""The simulator obeys physics, independently of any strapdown algorithm, and its files read back."""

import math
import os

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from insproc import sim
from insproc.cli import cli
from insproc.config import IMU_PRESETS, ImuModel
from insproc.nav import attitude
from insproc.nav.attitude import quat_to_dcm
from insproc.nav.earth import OMEGA_IE, gravity, lla_difference_ned, radii
from insproc.readers.csv import read_csv_folder
from insproc.writers.csv_log import write_csv_log

DEG = math.pi / 180.0
LAT, LON, H = sim.DEFAULT_LLA


def _chi2_ok(sum_sq, dof, p=1e-4):
    """Sum of squared standardized errors is plausible for ``dof`` degrees of freedom."""
    return chi2.ppf(p, dof) < sum_sq < chi2.ppf(1.0 - p, dof)


def _rot(axis, angle):
    """scipy Rotation(s) about body axis 0/1/2 by angle(s)."""
    angle = np.atleast_1d(np.asarray(angle, dtype=float))
    v = np.zeros((len(angle), 3))
    v[:, axis] = angle
    return Rotation.from_rotvec(v)


def _manoeuvring_course(duration=60.0):
    """Speed changes, climb, pitch change and banked turns both ways, all in one minute."""
    b = sim.CourseBuilder(coordinated_roll=True, course0=0.3)
    b.wait(1.0).accelerate(12.0, 4.0).climb(1.5, 3.0).turn(np.pi / 2, 0.3, 2.0)
    b.set_attitude("pitch", 0.05, 2.0).turn(-np.pi, 0.25, 2.0).climb(0.0, 3.0)
    b.accelerate(5.0, 4.0).set_attitude("yaw_offset", 0.2, 3.0).turn(1.0, 0.4, 1.0)
    return b.build(duration, name="manoeuvres")


# ---------------------------------------------------------------------------------------------
# Profiles and trajectories
# ---------------------------------------------------------------------------------------------

def test_blended_profile_rate_and_integral_are_exact():
    p = sim.BlendedProfile(2.0, [(1.0, 2.0, 5.0), (4.0, 0.5, -1.0), (4.5, 3.0, 0.0)])
    t = np.linspace(-0.5, 9.0, 4001)
    v, r, i = p.evaluate(t)
    assert v[0] == 2.0 and v[-1] == 0.0
    assert abs(p.value(np.array([2.0]))[0] - 3.5) < 1e-15  # mid-blend: halfway
    # derivative: central differences with a tiny step (the profile is C1 everywhere)
    h = 1e-6
    fd = (p.value(t + h) - p.value(t - h)) / (2 * h)
    assert np.max(np.abs(fd - r)) < 1e-6
    # integral: Gauss-Legendre between consecutive breakpoints is exact for smooth pieces
    edges = np.union1d([-0.5, 9.0], p.breakpoints())
    x, w = np.polynomial.legendre.leggauss(20)
    total = sum(0.5 * (b - a) * np.sum(w * p.value(a + 0.5 * (b - a) * (x + 1)))
                for a, b in zip(edges[:-1], edges[1:]))
    assert abs(p.integral(np.array([9.0]))[0] - p.integral(np.array([-0.5]))[0] - total) < 1e-12
    with pytest.raises(ValueError):
        sim.BlendedProfile(0.0, [(0.0, 2.0, 1.0), (1.0, 1.0, 2.0)])


def test_course_velocity_derivative_and_euler_rates_are_consistent():
    tr = _manoeuvring_course()
    t = np.linspace(0.5, 59.5, 3001)
    h = 1e-5
    euler, euler_rate, vel, acc = tr.motion(t)
    e_p, _, v_p, _ = tr.motion(t + h)
    e_m, _, v_m, _ = tr.motion(t - h)
    assert np.max(np.abs((v_p - v_m) / (2 * h) - acc)) < 1e-6
    assert np.max(np.abs((e_p - e_m) / (2 * h) - euler_rate)) < 1e-6
    # the body rate from Euler rates matches the rate of change of the attitude matrix
    c, w_nb = tr.attitude(t)
    c_p, c_m = tr.attitude(t + h)[0], tr.attitude(t - h)[0]
    c_dot = (c_p - c_m) / (2 * h)
    omega = np.einsum("nji,njk->nik", c, c_dot)  # C^T dC/dt = [w_nb x]
    w_fd = np.stack([omega[:, 2, 1], omega[:, 0, 2], omega[:, 1, 0]], axis=1)
    assert np.max(np.abs(w_fd - w_nb)) < 1e-6
    assert np.allclose(sim.euler_from_dcm(c)[:, :2], euler[:, :2], atol=1e-12)


def test_coning_attitude_matches_rotation_composition():
    tr = sim.coning(10.0, half_angle=5 * DEG, frequency=2.0, yaw0=0.4)
    t = np.linspace(0.0, 10.0, 101)
    a = 2 * np.pi * 2.0 * t
    rot = _rot(2, 0.4) * _rot(2, a) * _rot(0, 5 * DEG) * _rot(2, -a)
    assert np.max(np.abs(tr.attitude(t)[0] - rot.as_matrix())) < 1e-14


# ---------------------------------------------------------------------------------------------
# Sensor physics
# ---------------------------------------------------------------------------------------------

def test_stationary_sensors_are_gravity_and_earth_rate():
    roll, pitch, yaw = 3 * DEG, -7 * DEG, 120 * DEG
    for att in [(0.0, 0.0, 0.0), (roll, pitch, yaw)]:
        kin = sim.Kinematics(sim.stationary(10.0, LAT, LON, H, *att))
        t = np.linspace(0.0, 10.0, 11)
        w, f = kin.imu_rates(t)
        c = Rotation.from_euler("ZYX", att[::-1]).as_matrix()
        g = gravity(LAT, H)
        w_ie = np.array([OMEGA_IE * math.cos(LAT), 0.0, -OMEGA_IE * math.sin(LAT)])
        assert np.max(np.abs(f - c.T @ np.array([0.0, 0.0, -g]))) < 1e-12 * g
        assert np.max(np.abs(w - c.T @ w_ie)) < 1e-12 * OMEGA_IE
        assert np.max(np.abs(kin.lla(t) - [LAT, LON, H])) == 0.0


def test_stationary_delta_velocity_sums_to_minus_g():
    kin = sim.Kinematics(sim.stationary(5.0))
    t = np.arange(0, 401) / 400.0
    dth, dv = kin.imu_increments(t)
    g = gravity(LAT, H)
    assert abs(dv[:, 2].sum() + g * 1.0) < 1e-12 * g
    assert np.max(np.abs(dv[:, :2])) < 1e-18
    assert np.allclose(dth.sum(axis=0), [OMEGA_IE * math.cos(LAT), 0, -OMEGA_IE * math.sin(LAT)],
                       rtol=1e-12, atol=0)


@pytest.mark.parametrize("trajectory", [_manoeuvring_course(), sim.coning(20.0, 3 * DEG, 4.0)],
                         ids=["course", "coning"])
def test_quadrature_converges(trajectory):
    kin = sim.Kinematics(trajectory)
    t = np.arange(0, 20 * 100 + 1) / 100.0  # 100 Hz: long intervals make the test hard
    d3 = kin.imu_increments(t, n_nodes=3)
    d5 = kin.imu_increments(t, n_nodes=5)
    d8 = kin.imu_increments(t, n_nodes=8)
    for a, b, c in zip(d3, d5, d8):
        scale = np.max(np.abs(c))
        assert np.max(np.abs(b - c)) < 1e-13 * scale
        assert np.max(np.abs(a - c)) < 1e-9 * scale  # three points already close
    # increments are the integral of the rates: compare with a fine trapezoid on one interval
    tt = np.linspace(t[500], t[501], 20001)
    w, f = kin.imu_rates(tt)
    def trap(y):
        return np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(tt)[:, None], axis=0)

    assert np.allclose(trap(w), d8[0][500], rtol=1e-7, atol=1e-15)
    assert np.allclose(trap(f), d8[1][500], rtol=1e-7, atol=1e-15)


def test_coning_delta_angles_have_the_analytic_form():
    beta, freq, rate = 2 * DEG, 5.0, 200.0
    tr = sim.coning(4.0, beta, freq)
    kin = sim.Kinematics(tr)
    t = np.arange(0, 4 * 200 + 1) / rate
    dth = kin.imu_increments(t)[0]
    w = 2 * np.pi * freq
    a0, a1 = w * t[:-1], w * t[1:]
    analytic = np.stack([math.sin(beta) * (np.cos(a1) - np.cos(a0)),
                         math.sin(beta) * (np.sin(a1) - np.sin(a0)),
                         np.full(len(a0), w * (math.cos(beta) - 1.0) / rate)], axis=1)
    # Earth rate seen in the coning body, integrated by composite Simpson with scipy rotations
    sub = 64
    tt = t[:-1, None] + np.arange(sub + 1) / sub / rate
    ang = w * tt.ravel()
    rot = _rot(2, ang) * _rot(0, beta) * _rot(2, -ang)
    w_ie = np.array([OMEGA_IE * math.cos(LAT), 0.0, -OMEGA_IE * math.sin(LAT)])
    earth = rot.inv().apply(w_ie).reshape(len(a0), sub + 1, 3)
    simpson = np.ones(sub + 1)
    simpson[1:-1:2], simpson[2:-1:2] = 4.0, 2.0
    earth_inc = np.einsum("s,nsk->nk", simpson, earth) / (3 * sub * rate)
    assert np.max(np.abs(dth - analytic - earth_inc)) < 1e-15
    # the coning drift: the z increment is constant, (cos(beta) - 1) * W * dt plus Earth rate
    assert abs(np.mean(dth[:, 2]) - w * (math.cos(beta) - 1) / rate) < 2 * OMEGA_IE / rate


def _rk4_navigation(kin, t0, t1, step):
    """Reference navigation by classic RK4 on the full NED equations (quaternion, velocity,
    geodetic position), driven by the simulator's true rates: validates the truth generator."""
    # steps end exactly on the trajectory's breakpoints: RK4 assumes a smooth right-hand side
    bps = kin.trajectory.breakpoints()
    edges = np.union1d([t0, t1], bps[(bps > t0) & (bps < t1)])
    tk, hk = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = int(math.ceil((b - a) / step))
        tk.append(a + (b - a) * np.arange(m) / m)
        hk.append(np.full(m, (b - a) / m))
    tk, hk = np.concatenate(tk), np.concatenate(hk)
    n = len(tk)
    w_all, f_all = kin.imu_rates(np.concatenate([tk, tk + hk / 2, tk + hk]))
    w_all, f_all = w_all.reshape(3, n, 3), f_all.reshape(3, n, 3)
    truth0 = kin.truth(np.array([t0]))
    q = Rotation.from_euler("ZYX", truth0.euler[0, ::-1]).as_quat(scalar_first=True)
    x = np.concatenate([q, truth0.vel_ned[0], truth0.lla[0]])

    def qmul(p, r):
        return np.array([p[0] * r[0] - p[1:] @ r[1:],
                         *(p[0] * r[1:] + r[0] * p[1:] + np.cross(p[1:], r[1:]))])

    def deriv(x, w_ib, f_b):
        q, v, (lat, _, h) = x[:4], x[4:7], x[7:]
        r_m, r_n = radii(lat)
        w_ie = OMEGA_IE * np.array([math.cos(lat), 0.0, -math.sin(lat)])
        w_en = np.array([v[1] / (r_n + h), -v[0] / (r_m + h), -v[1] * math.tan(lat) / (r_n + h)])
        c = quat_to_dcm(q)
        dq = 0.5 * qmul(q, np.r_[0.0, w_ib]) - 0.5 * qmul(np.r_[0.0, w_ie + w_en], q)
        dv = c @ f_b + np.array([0.0, 0.0, gravity(lat, h)]) - np.cross(2 * w_ie + w_en, v)
        dp = [v[0] / (r_m + h), v[1] / ((r_n + h) * math.cos(lat)), -v[2]]
        return np.concatenate([dq, dv, dp])

    for k in range(n):
        step = hk[k]
        k1 = deriv(x, w_all[0, k], f_all[0, k])
        k2 = deriv(x + 0.5 * step * k1, w_all[1, k], f_all[1, k])
        k3 = deriv(x + 0.5 * step * k2, w_all[1, k], f_all[1, k])
        k4 = deriv(x + step * k3, w_all[2, k], f_all[2, k])
        x = x + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[:4] /= np.linalg.norm(x[:4])
    return x


def test_truth_matches_independent_rk4_navigation():
    tr = _manoeuvring_course(60.0)
    kin = sim.Kinematics(tr)
    x = _rk4_navigation(kin, 0.0, 60.0, 0.02)
    truth = kin.truth(np.array([60.0]))
    pos_err = lla_difference_ned(x[7:], truth.lla[0])
    assert np.max(np.abs(pos_err)) < 1e-4  # 0.1 mm after a minute (RK4 at 20 ms: ~4 um)
    assert np.max(np.abs(x[4:7] - truth.vel_ned[0])) < 1e-5
    att = Rotation.from_quat(x[:4], scalar_first=True)
    att_err = (att.inv() * Rotation.from_euler("ZYX", truth.euler[0, ::-1])).magnitude()
    assert att_err < 1e-8
    assert np.linalg.norm(lla_difference_ned(truth.lla[0], tr.lla0)) > 200  # it did move


def test_coning_truth_matches_independent_rk4_navigation():
    tr = sim.coning(5.0, half_angle=2 * DEG, frequency=2.0, yaw0=0.7)
    kin = sim.Kinematics(tr)
    x = _rk4_navigation(kin, 0.0, 5.0, 0.005)
    truth = kin.truth(np.array([5.0]))
    assert np.max(np.abs(lla_difference_ned(x[7:], truth.lla[0]))) < 1e-6
    assert np.max(np.abs(x[4:7])) < 1e-7
    att = Rotation.from_quat(x[:4], scalar_first=True)
    c_true = tr.attitude(np.array([5.0]))[0]
    assert (att.inv() * Rotation.from_matrix(c_true)).magnitude() < 1e-8  # RK4 error ~1e-9


def test_imu_time_grid_and_truth_alignment():
    log = sim.simulate(sim.racetrack(12.0, wait_s=2.0), IMU_PRESETS["consumer"], imu_rate_hz=250.0,
                       gnss_rate_hz=4.0, seed=9)
    assert len(log.imu) == 3000 and log.imu.time_s[0] == pytest.approx(0.004)
    assert np.allclose(np.diff(log.imu.time_s), 0.004, rtol=0, atol=1e-12)
    assert np.array_equal(log.truth.time_s, log.imu.time_s)
    assert log.metadata["true_gyro_bias"].shape == (3000, 3)
    assert log.metadata["true_accel_bias"].shape == (3000, 3)
    assert len(log.gnss) == 49 and log.gnss.time_s[-1] == pytest.approx(12.0)


def test_position_integration_agrees_with_ellipsoid_geometry():
    # due north at constant speed: the distance along the meridian is the arc length
    b = sim.CourseBuilder(course0=0.0)
    tr = b.accelerate(20.0, 5.0).straight(300.0).build(305.0)
    kin = sim.Kinematics(tr)
    lat1 = kin.lla(np.array([305.0]))[0, 0]
    x, w = np.polynomial.legendre.leggauss(30)
    lat = LAT + 0.5 * (lat1 - LAT) * (x + 1)
    arc = 0.5 * (lat1 - LAT) * np.sum(w * (radii(lat)[0] + H))
    assert abs(arc - (20.0 * 300.0 + 20.0 * 2.5)) < 1e-6


# ---------------------------------------------------------------------------------------------
# Error models
# ---------------------------------------------------------------------------------------------

def test_imu_white_noise_and_constant_bias_statistics():
    model = ImuModel(gyro_arw=1e-3, accel_vrw=2e-3, gyro_bias_sigma=1e-4, accel_bias_sigma=0.02)
    tr = sim.stationary(100.0)
    kw = dict(imu_rate_hz=200.0, gnss_rate_hz=None, bias_drift=False)
    perfect = sim.simulate(tr, None, **kw)
    noisy = sim.simulate(tr, model, seed=7, gyro_bias0=[1e-4, -2e-4, 3e-4], **kw)
    dt = 1.0 / 200.0
    assert np.allclose(noisy.metadata["true_gyro_bias"], [1e-4, -2e-4, 3e-4])
    for key, name, density in (("gyro", "true_gyro_bias", model.gyro_arw),
                               ("accel", "true_accel_bias", model.accel_vrw)):
        resid = (getattr(noisy.imu, key) - getattr(perfect.imu, key)
                 - noisy.metadata[name] * dt) / (density * math.sqrt(dt))
        assert _chi2_ok(np.sum(resid**2), resid.size)
        assert np.max(np.abs(resid.mean(axis=0))) < 4.0 / math.sqrt(len(resid))
    # with Gauss-Markov drift the residual after removing the true bias series is still white
    drifting = sim.simulate(tr, model, seed=8, **{**kw, "bias_drift": True})
    bias = drifting.metadata["true_accel_bias"]
    assert np.std(np.diff(bias, axis=0)) > 0.0
    resid = (drifting.imu.accel - perfect.imu.accel - bias * dt) / (model.accel_vrw * math.sqrt(dt))
    assert _chi2_ok(np.sum(resid**2), resid.size)
    # rates output: noise sigma is density / sqrt(dt)
    rates = sim.simulate(tr, model, seed=7, increments=False, **kw)
    perfect_rates = sim.simulate(tr, None, increments=False, **kw)
    resid = (rates.imu.gyro - perfect_rates.imu.gyro - rates.metadata["true_gyro_bias"]) / (
        model.gyro_arw / math.sqrt(dt))
    assert _chi2_ok(np.sum(resid**2), resid.size)


def test_gauss_markov_bias_has_its_sigma_and_correlation():
    rng = np.random.default_rng(3)
    dt, tau, sigma = 0.01, 1.0, 0.5
    b = sim.bias_series(300_000, dt, sigma, tau, 0.0, rng)
    assert abs(b.std() / sigma - 1.0) < 0.08
    phi = math.exp(-dt / tau)
    lag = int(tau / dt)
    corr = np.mean(b[lag:] * b[:-lag]) / np.mean(b * b)
    assert abs(corr - phi**lag) < 0.08
    rw = sim.bias_series(100_000, dt, 0.0, math.inf, 0.2, rng)
    steps = np.diff(rw, axis=0) / (0.2 * math.sqrt(dt))
    assert _chi2_ok(np.sum(steps**2), steps.size)


def test_scale_factors_and_quantization():
    model = IMU_PRESETS["tactical"]
    tr = _manoeuvring_course(20.0)
    perfect = sim.simulate(tr, None, imu_rate_hz=100.0, gnss_rate_hz=None)
    model0 = ImuModel(gyro_arw=0.0, accel_vrw=0.0, gyro_bias_sigma=0.0, accel_bias_sigma=0.0,
                      gyro_scale_sigma=1e-3, accel_scale_sigma=2e-3)
    scaled = sim.simulate(tr, model0, imu_rate_hz=100.0, gnss_rate_hz=None, scale_factors=True,
                          misalignment_sigma=1e-3, seed=5)
    m = scaled.metadata["true_gyro_matrix"]
    assert np.allclose(np.diag(m) - 1.0, scaled.metadata["true_gyro_scale"])
    assert np.allclose(scaled.imu.gyro, perfect.imu.gyro @ m.T, rtol=0, atol=1e-16)
    q = 1e-6
    quant = sim.simulate(tr, model, imu_rate_hz=100.0, gnss_rate_hz=None, seed=5,
                         gyro_quantum=q, accel_quantum=1e-4)
    unquant = sim.simulate(tr, model, imu_rate_hz=100.0, gnss_rate_hz=None, seed=5)
    counts = quant.imu.gyro / q
    assert np.max(np.abs(counts - np.round(counts))) < 1e-6
    # quantization error does not accumulate
    drift = np.cumsum(quant.imu.gyro - unquant.imu.gyro, axis=0)
    assert np.max(np.abs(drift)) <= 0.5 * q + 1e-15


# ---------------------------------------------------------------------------------------------
# GNSS
# ---------------------------------------------------------------------------------------------

def test_gnss_noise_matches_its_sigmas():
    model = sim.GnssModel(pos_sigma_m=(0.8, 1.2, 2.0), vel_sigma_m_s=(0.05, 0.1, 0.2),
                          time_offset_s=0.037)
    log = sim.simulate(sim.stationary(600.0), None, imu_rate_hz=50.0, gnss_rate_hz=10.0,
                       gnss=model, seed=11)
    g = log.gnss
    assert len(g) == 6000 and abs(g.time_s[0] - 0.037) < 1e-12
    err = lla_difference_ned(g.lla, log.metadata["gnss_true_lla"])
    z = err / np.array(model.pos_sigma_m)
    assert _chi2_ok(np.sum(z**2), z.size)
    assert np.all(np.abs(z.std(axis=0) - 1.0) < 0.06)
    zv = (g.vel_ned - log.metadata["gnss_true_vel_ned"]) / np.array(model.vel_sigma_m_s)
    assert _chi2_ok(np.sum(zv**2), zv.size)
    assert np.allclose(g.pos_sigma_ned, model.pos_sigma_m)
    assert np.allclose(g.vel_sigma_ned, model.vel_sigma_m_s)


def test_gnss_gauss_markov_error_is_correlated():
    model = sim.GnssModel(pos_sigma_m=(0.0, 0.0, 0.0), pos_gm_sigma_m=(1.0, 1.0, 2.0),
                          pos_gm_tau_s=10.0)
    log = sim.simulate(sim.stationary(2000.0), None, imu_rate_hz=10.0, gnss_rate_hz=5.0,
                       gnss=model, seed=2)
    err = lla_difference_ned(log.gnss.lla, log.metadata["gnss_true_lla"])
    assert np.all(np.abs(err.std(axis=0) / [1.0, 1.0, 2.0] - 1.0) < 0.2)
    lag = 50  # 10 s = one time constant
    corr = np.mean(err[lag:] * err[:-lag], axis=0) / np.mean(err * err, axis=0)
    assert np.all(np.abs(corr - math.exp(-1.0)) < 0.15)
    assert np.allclose(log.gnss.pos_sigma_ned, [1.0, 1.0, 2.0])


def test_lever_arm_geometry():
    lever = np.array([1.2, -0.4, -0.8])
    model = sim.GnssModel(lever_arm_m=tuple(lever), pos_sigma_m=(0, 0, 0), vel_sigma_m_s=(0, 0, 0))
    tr = _manoeuvring_course(40.0)
    log = sim.simulate(tr, None, imu_rate_hz=100.0, gnss_rate_hz=10.0, gnss=model)
    kin = sim.Kinematics(tr)
    t = log.gnss.time_s
    c, w_nb = tr.attitude(t)
    d = lla_difference_ned(log.gnss.lla, kin.lla(t))
    assert np.max(np.abs(d - c @ lever)) < 1e-6
    # antenna velocity: the derivative of the antenna position (central differences)
    # 4th-order central differences, away from the kinks at the trajectory's breakpoints
    h = 1e-2
    smooth = np.min(np.abs(t[:, None] - tr.breakpoints()[None, :]), axis=1) > 3 * h
    t = t[smooth]
    pos = {k: kin.antenna(t + k * h, lever)[0] for k in (-2, -1, 1, 2)}
    ref = kin.lla(t)
    d = {k: lla_difference_ned(p, ref) for k, p in pos.items()}
    v_fd = (8 * (d[1] - d[-1]) - (d[2] - d[-2])) / (12 * h)
    assert np.max(np.abs(v_fd - log.gnss.vel_ned[smooth])) < 1e-5
    t_all = log.gnss.time_s
    assert np.max(np.abs(log.gnss.vel_ned - tr.velocity(t_all)[0])) > 0.1  # lever arm matters


def test_outages_and_jumps():
    model = sim.GnssModel(outages=[(20.0, 10.0), (50.0, 5.0)],
                          jumps=[(40.0, (8.0, -6.0, 0.0)), (52.0, (0.0, 0.0, 9.0))])
    log = sim.simulate(sim.stationary(70.0), None, imu_rate_hz=20.0, gnss_rate_hz=10.0,
                       gnss=model, seed=1)
    t = log.gnss.time_s
    assert not np.any((t >= 20.0) & (t < 30.0)) and not np.any((t >= 50.0) & (t < 55.0))
    assert np.max(np.diff(t)) == pytest.approx(10.1) and len(t) == 701 - 150
    idx = log.metadata["gnss_jump_indices"]
    assert len(idx) == 1 and t[idx[0]] == pytest.approx(40.0)  # the second jump fell in an outage
    err = lla_difference_ned(log.gnss.lla, log.metadata["gnss_true_lla"])
    assert np.allclose(err[idx[0], :2], [8.0, -6.0], atol=6.0)
    assert np.max(np.linalg.norm(np.delete(err, idx, axis=0)[:, :2], axis=1)) < 9.0


def test_baro_and_mag():
    log = sim.simulate(sim.racetrack(60.0), None, imu_rate_hz=50.0, gnss_rate_hz=None,
                       baro_rate_hz=20.0, baro_bias_m=3.0, baro_sigma_m=0.2, mag_rate_hz=25.0)
    assert log.gnss is None
    kin = sim.Kinematics(sim.racetrack(60.0))
    resid = log.baro.alt_m - kin.lla(log.baro.time_s)[:, 2] - 3.0
    assert _chi2_ok(np.sum((resid / 0.2) ** 2), len(resid))
    norm = np.linalg.norm(log.mag.field_t, axis=1)
    assert abs(np.mean(norm) - np.linalg.norm(sim.DEFAULT_MAG_NED_T)) < 1e-7


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("increments", [True, False])
def test_csv_round_trip(tmp_path, increments):
    tr = sim.racetrack(60.0, wait_s=5.0)
    log = sim.simulate(tr, IMU_PRESETS["consumer"], imu_rate_hz=150.0, gnss_rate_hz=7.0,
                       seed=4, increments=increments, baro_rate_hz=10.0, mag_rate_hz=10.0,
                       gnss=sim.GnssModel(time_offset_s=0.05))
    out = tmp_path / "log"
    write_csv_log(log, out, readme="hello")
    back = read_csv_folder(out)
    assert back.imu.increments == increments
    assert np.array_equal(back.imu.time_s.round(9), log.imu.time_s.round(9))
    for key in ("gyro", "accel"):
        a, b = getattr(log.imu, key), getattr(back.imu, key)
        assert np.max(np.abs(a - b) / np.abs(a)) < 1e-12
    assert np.max(np.abs(back.gnss.lla[:, :2] - log.gnss.lla[:, :2])) < 1e-13
    assert np.max(np.abs(back.gnss.lla[:, 2] - log.gnss.lla[:, 2])) <= 5e-7
    assert np.max(np.abs(back.gnss.vel_ned - log.gnss.vel_ned)) <= 5e-7
    assert np.allclose(back.gnss.pos_sigma_ned, log.gnss.pos_sigma_ned)
    assert np.all(back.gnss.usable())
    assert np.max(np.abs(back.truth.lla[:, :2] - log.truth.lla[:, :2])) < 1e-13
    assert np.max(np.abs(back.truth.vel_ned - log.truth.vel_ned)) <= 5e-10
    assert np.max(np.abs(back.truth.euler - log.truth.euler)) < 1e-11
    assert np.max(np.abs(back.baro.alt_m - log.baro.alt_m)) <= 5e-7
    assert np.max(np.abs(back.mag.field_t - log.mag.field_t)) < 1e-15
    assert (out / "README.txt").read_text() == "hello"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log"]  # no temporary left behind


def test_cli_simulate_writes_atomically_and_refuses_overwrite(tmp_path):
    out = tmp_path / "sim"
    runner = CliRunner()
    args = ["simulate", str(out), "--scenario", "sideways", "--duration", "40", "--imu-rate",
            "100", "--gnss-rate", "5", "--gnss-outage", "10,5", "--seed", "3"]
    res = runner.invoke(cli, args)
    assert res.exit_code == 0, res.output
    assert sorted(os.listdir(out)) == ["README.txt", "gnss.csv", "imu.csv", "truth.csv"]
    log = read_csv_folder(out)
    assert len(log.imu) == 4000 and log.imu.increments
    assert not np.any((log.gnss.time_s >= 10) & (log.gnss.time_s < 15))
    assert "insproc simulate" in (out / "README.txt").read_text()
    res = runner.invoke(cli, args)
    assert res.exit_code == 2 and "already exists" in res.output
    assert len(res.output.strip().splitlines()) == 1
    res = runner.invoke(cli, args + ["--force", "--rates", "--preset", "perfect"])
    assert res.exit_code == 0, res.output
    assert not read_csv_folder(out).imu.increments
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]
    res = runner.invoke(cli, ["simulate", str(tmp_path / "x"), "--gnss-outage", "ab"])
    assert res.exit_code == 2 and "--gnss-outage" in res.output


def test_sideways_scenario_moves_sideways():
    tr = sim.sideways(120.0)
    t = np.linspace(40.0, 120.0, 200)
    euler, _, vel, _ = tr.motion(t)
    moving = np.linalg.norm(vel[:, :2], axis=1) > 1.0
    course = np.arctan2(vel[moving, 1], vel[moving, 0])
    crab = np.angle(np.exp(1j * (euler[moving, 2] - course)))
    assert moving.sum() > 100 and np.allclose(crab, np.pi / 2, atol=1e-12)


def test_offset_point_moves_rigidly_with_the_base_trajectory():
    """An IMU 1.5 m ahead of a car's rear axle: the start position is the base's (the offset
    trajectory starts at the same lla0, it is the same body shifted), a perfect IMU on it
    mechanizes to its own truth, and its velocity minus the rotation term is the base's."""
    from insproc.nav import strapdown as sd

    base = sim.racetrack(120.0, wait_s=5.0)
    d = np.array([1.5, 0.0, 0.0])
    tr = sim.offset_point(base, d)
    log = sim.simulate(tr, None, imu_rate_hz=100.0, gnss_rate_hz=None)
    t, dt, dth, dv = sd.imu_increments(log.imu)
    start = sim.Kinematics(tr).truth(np.array([0.0]))
    nav0 = sd.make_nav_state(start.lla[0], start.vel_ned[0],
                             attitude.quat_from_euler(start.euler[0]))
    out = sd.integrate(nav0, dth, dv, dt, True)[1:]
    assert np.abs(lla_difference_ned(out[:, :3], log.truth.lla)).max() < 0.002  # as for the base
    c, w = tr.attitude(t)
    v_b = np.einsum("nji,nj->ni", c, log.truth.vel_ned)
    assert np.abs(v_b[:, 1]).max() > 0.3  # the IMU slides sideways in the turns
    v_point = v_b - np.cross(w, d)
    assert np.abs(v_point[:, 1:]).max() < 1e-9
    v_base = np.einsum("nji,nj->ni", c, base.velocity(t)[0])
    assert np.abs(v_point - v_base).max() < 1e-9
