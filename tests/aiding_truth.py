"""Simulated level ground-vehicle runs with truth, for the aiding tests and benchmark.

The vehicle drives level with forward speed ``s(t)`` and yaw rate ``r(t)`` and no sideslip.
Ideal IMU increments follow from the kinematics (specific force ``f = a + (2 w_ie + w_en) x v
- g``, rate ``w_ib = w_nb + C^T w_in``, evaluated at each interval's midpoint); the truth is
the strapdown integration of those ideal increments, so it is exactly what a perfect IMU would
give, and its body-frame lateral and vertical velocity stay at the millimetre-per-second level
(checked in the tests). Sensor errors (IMU biases and noise, GNSS noise, baro offset and noise,
odometer scale and noise) are then added with a seeded generator.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from insproc.config import IMU_PRESETS, Config, aiding_profile
from insproc.estimation import ekf
from insproc.estimation import error_model as em
from insproc.estimation.aiding import aiding_measurements
from insproc.log import BaroData, GnssData, ImuData, Log, OdometryData
from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd
from insproc.pipeline import gnss_measurements

LLA0 = np.array([np.radians(47.4), np.radians(8.5), 500.0])


def smooth_steps(t, steps, initial=0.0, ramp_s=2.0):
    """A signal that starts at ``initial`` and moves to ``value`` at each ``(t_i, value)`` by a
    raised-cosine ramp of ``ramp_s`` seconds; returns (value, derivative)."""
    v = np.full_like(t, initial, dtype=float)
    dv = np.zeros_like(t, dtype=float)
    prev = initial
    for t_i, value in steps:
        u = np.clip((t - t_i) / ramp_s, 0.0, 1.0)
        v += (value - prev) * 0.5 * (1.0 - np.cos(np.pi * u))
        dv += (value - prev) * 0.5 * np.pi / ramp_s * np.sin(np.pi * u) * ((u > 0) & (u < 1))
        prev = value
    return v, dv


@dataclasses.dataclass
class Sim:
    log: Log
    truth_t: np.ndarray  #: sample times of the truth rows (IMU times, with t=0 first)
    truth: np.ndarray  #: (N+1, 10) nav states
    imu_err: dict  #: true accel/gyro bias
    odo_scale: float
    baro_offset_m: float


def simulate(duration_s, speed_steps, yaw_rate_steps, rng, imu_preset="industrial", fs=100.0,
             gnss_hz=5.0, gnss_sigma=(1.0, 1.0, 2.0), gnss_vel_sigma=0.1, baro_sigma=0.3,
             baro_offset_m=37.0, odo_scale=0.03, odo_sigma=0.05, yaw0=np.radians(30.0)):
    """A level drive (``speed_steps``/``yaw_rate_steps`` for :func:`smooth_steps`, m/s and
    rad/s) with IMU errors drawn from the preset, GNSS, baro and odometer."""
    imu_model = IMU_PRESETS[imu_preset]
    n = int(round(duration_s * fs))
    t = np.arange(n + 1) / fs
    dt = np.diff(t)
    t_mid = 0.5 * (t[1:] + t[:-1])
    s, s_dot = smooth_steps(t_mid, speed_steps)
    r, _ = smooth_steps(t_mid, yaw_rate_steps)
    yaw_k = yaw0 + np.concatenate([[0.0], np.cumsum(r * dt)])
    yaw = yaw_k[:-1] + 0.5 * r * dt
    cy, sy = np.cos(yaw), np.sin(yaw)
    zero = np.zeros(n)
    v_n = np.column_stack([s * cy, s * sy, zero])
    a_n = np.column_stack([s_dot * cy - s * r * sy, s_dot * sy + s * r * cy, zero])
    lat, h = LLA0[0], LLA0[2]
    r_m, r_n = earth.radii(lat)
    w_ie = earth.earth_rate_ned(lat)
    w_en = np.column_stack([v_n[:, 1] / (r_n + h), -v_n[:, 0] / (r_m + h),
                            -v_n[:, 1] * np.tan(lat) / (r_n + h)])
    f_n = a_n + np.cross(2 * w_ie + w_en, v_n) - np.array([0.0, 0.0, earth.gravity(lat, h)])
    rot = Rotation.from_euler("z", yaw[:, None])  # body to NED, level
    f_b = rot.inv().apply(f_n)
    w_b = rot.inv().apply(w_ie + w_en) + np.column_stack([zero, zero, r])
    dth, dv = w_b * dt[:, None], f_b * dt[:, None]
    s0, _ = smooth_steps(np.zeros(1), speed_steps)
    nav0 = sd.make_nav_state(LLA0, [s0[0] * np.cos(yaw0), s0[0] * np.sin(yaw0), 0.0],
                             attitude.quat_from_euler([0.0, 0.0, yaw0]))
    truth = sd.integrate(nav0, dth, dv, dt)

    ba = rng.normal(0, imu_model.accel_bias_sigma, 3)
    bg = rng.normal(0, imu_model.gyro_bias_sigma, 3)
    dth_m = dth + bg * dt[:, None] + rng.normal(0, imu_model.gyro_arw, (n, 3)) * np.sqrt(dt)[:, None]
    dv_m = dv + ba * dt[:, None] + rng.normal(0, imu_model.accel_vrw, (n, 3)) * np.sqrt(dt)[:, None]
    imu = ImuData(t[1:], dth_m, dv_m, increments=True)

    step = int(round(fs / gnss_hz))
    ig = np.arange(step, n + 1, step)
    ps = np.tile(gnss_sigma, (len(ig), 1))
    ned = rng.normal(0, 1, ps.shape) * ps
    lla_g = earth.ned_to_lla(ned + earth.lla_to_ned(truth[ig, :3], LLA0), LLA0)
    vs = np.full((len(ig), 3), gnss_vel_sigma)
    gnss = GnssData(t[ig], lla_g, truth[ig, 3:6] + rng.normal(0, 1, vs.shape) * vs, ps, vs,
                    fix_type=np.full(len(ig), 3))

    ib = np.arange(5, n + 1, 5)  # 20 Hz baro
    baro = BaroData(t[ib], truth[ib, 2] + baro_offset_m + rng.normal(0, baro_sigma, len(ib)))
    io = np.arange(2, n + 1, 2)  # 50 Hz odometer
    v_body = body_velocity(truth[io])
    v_odo = v_body * (1.0 + odo_scale) + rng.normal(0, odo_sigma, v_body.shape)
    odo = OdometryData(t[io], v_odo)
    log = Log(source="sim", format="sim", imu=imu, gnss=gnss, baro=baro, odometry=odo)
    return Sim(log, t, truth, {"ba": ba, "bg": bg}, odo_scale, baro_offset_m)


def body_velocity(nav):
    """Body-frame velocity (N, 3) of nav states (N, 10)."""
    return attitude.rotation_from_quat(nav[:, 6:10]).inv().apply(nav[:, 3:6])


def config_for(imu_preset="industrial", vehicle="generic", **aiding):
    cfg = Config(preset=imu_preset, imu=dataclasses.replace(IMU_PRESETS[imu_preset]))
    cfg.aiding = aiding_profile(vehicle)
    for k, v in aiding.items():
        setattr(cfg.aiding, k, v)
    return cfg


def run_filter(sim: Sim, cfg: Config, outages=(), stationary=(), rng=None, t0=1.0,
               output_rate=5.0):
    """Forward filter from the truth at ``t0`` (errors drawn from P0 when ``rng`` is given) with
    GNSS and the aiding sources switched on in ``cfg``. Returns (run, output rows, truth rows,
    aiding setup)."""
    log = sim.log
    layout = em.StateLayout()
    setup = aiding_measurements(log, cfg, layout, stationary, outages)
    layout = setup.layout
    meas = gnss_measurements(log.gnss, cfg, list(outages)) + setup.measurements
    i0 = int(round(t0 * (len(sim.truth_t) - 1) / sim.truth_t[-1]))
    pos_s, vel_s, att_s = np.array([1.0, 1.0, 2.0]), 0.1, np.radians([0.3, 0.3, 1.0])
    P0 = em.initial_covariance(layout, pos_s, vel_s, att_s, cfg.imu)
    nav0 = sim.truth[i0].copy()
    if rng is not None:
        dx = np.zeros(layout.size)
        dx[0:3], dx[3:6], dx[6:9] = (rng.normal(0, 1, 3) * pos_s, rng.normal(0, vel_s, 3),
                                     rng.normal(0, 1, 3) * att_s)
        em.apply_correction(nav0, np.zeros(em.IMU_CORR_SIZE), np.zeros(len(layout.aux)),
                            -dx, layout.n_imu, False)
    init = ekf.InitialState(float(sim.truth_t[i0]), nav0[0:3], nav0[3:6], nav0[6:10], P0,
                            aux=setup.aux_initial)
    t_imu, dt, dth, dv = sd.imu_increments(log.imu)
    out_t = np.arange(sim.truth_t[i0], t_imu[-1], 1.0 / output_rate)
    run = ekf.run_forward(t_imu, dt, dth, dv, init, meas, layout,
                          em.noise_vector(cfg.imu, layout), out_t)
    sel = np.flatnonzero(run.is_output)
    rows = np.searchsorted(sim.truth_t, run.epoch_time_s[sel] - 1e-9)
    return run, sel, rows, setup


def errors(sim: Sim, run, sel, rows):
    """Position error NED (m), velocity error (m/s) and 1-sigma of both at the output epochs."""
    st = run.store
    nav = np.asarray(st.nav[sel])
    pos_err = earth.lla_difference_ned(nav[:, :3], sim.truth[rows, :3])
    vel_err = nav[:, 3:6] - sim.truth[rows, 3:6]
    sig = np.sqrt(np.einsum("nii->ni", np.asarray(st.p_post[sel])))
    return pos_err, vel_err, sig[:, 0:3], sig[:, 3:6]
