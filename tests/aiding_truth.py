"""Simulated runs with truth for the aiding tests and benchmark, on top of :mod:`insproc.sim`.

:func:`drive` is a level ground drive with left and right turns (no sideslip: the nose follows
the course), :func:`still` a vehicle at rest. :func:`simulate` runs the simulator (exact IMU
increments from the analytic trajectory, the IMU error model of a preset, GNSS, baro) and adds
an odometer from the true body velocity with a scale error and noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from insproc import sim as simulator
from insproc.config import IMU_PRESETS, Config, aiding_profile
from insproc.estimation import ekf
from insproc.estimation import error_model as em
from insproc.estimation.aiding import aiding_measurements
from insproc.log import Log, OdometryData
from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd
from insproc.pipeline import gnss_measurements

LLA0 = np.array([np.radians(47.4), np.radians(8.5), 500.0])


def drive(duration_s=200.0, speed=10.0):
    """Level drive at ``speed`` m/s after 3 s at rest, turning left and right in turn."""
    b = simulator.CourseBuilder(LLA0, course0=np.radians(30.0))
    b.wait(3.0).accelerate(speed, 3.0)
    turns = [(np.radians(90), 0.2), (np.radians(-120), 0.2), (np.radians(150), 0.3),
             (np.radians(-90), 0.25)]
    k = 0
    while b.t < duration_s:
        b.straight(12.0)
        b.turn(*turns[k % len(turns)], blend_s=2.0)
        k += 1
    return b.build(duration_s, name="aiding-drive")


def climb(duration_s=260.0, speed=15.0):
    """Straight and level at ``speed``, then climbing 200 m at 2 m/s, level again, and from
    190 s descending 100 m at 2 m/s."""
    b = simulator.CourseBuilder(LLA0, course0=np.radians(30.0))
    b.wait(3.0).accelerate(speed, 5.0).straight(20.0)
    b.climb(2.0, 4.0).straight(96.0).climb(0.0, 4.0).straight(190.0 - b.t - 4.0)
    b.climb(-2.0, 4.0).straight(46.0).climb(0.0, 4.0)
    return b.build(duration_s, name="aiding-climb")


def still(duration_s=150.0):
    return simulator.stationary(duration_s, *LLA0, yaw=np.radians(30.0))


@dataclasses.dataclass
class Sim:
    log: Log
    truth_t: np.ndarray  #: times of the truth rows (the IMU times)
    truth: np.ndarray  #: (N, 10) nav states [lla, vel NED, quaternion]
    odo_scale: float
    baro_offset_m: float


def simulate(trajectory, rng, imu_preset="industrial", fs=100.0, gnss_hz=5.0,
             gnss_sigma=(1.0, 1.0, 2.0), gnss_vel_sigma=0.1, baro_sigma=0.3,
             baro_offset_m=37.0, odo_scale=0.03, odo_sigma=0.05, baro_scale=0.0):
    """Simulated log of ``trajectory`` with IMU errors of the preset (drifting biases), GNSS,
    20 Hz baro (height + offset + ``baro_scale`` * height change + noise) and a 50 Hz odometer
    ((1 + scale) * true forward speed + noise)."""
    gnss = simulator.GnssModel(pos_sigma_m=gnss_sigma, vel_sigma_m_s=(gnss_vel_sigma,) * 3)
    log = simulator.simulate(trajectory, IMU_PRESETS[imu_preset], imu_rate_hz=fs,
                             gnss_rate_hz=gnss_hz, seed=rng, gnss=gnss, baro_rate_hz=20.0,
                             baro_sigma_m=baro_sigma, baro_bias_m=baro_offset_m,
                             baro_scale=baro_scale)
    tr = log.truth
    truth = np.column_stack([tr.lla, tr.vel_ned, attitude.quat_from_euler(tr.euler)])
    step = int(round(fs / 50.0))
    io = np.arange(step - 1, len(tr), step)
    v_body = body_velocity(truth[io])
    odo_rng = np.random.default_rng(rng.integers(1 << 31))
    log.odometry = OdometryData(tr.time_s[io], v_body * (1.0 + odo_scale)
                                + odo_rng.normal(0, odo_sigma, v_body.shape))
    return Sim(log, tr.time_s, truth, odo_scale, baro_offset_m)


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
    pos_s, vel_s, att_s = np.array([1.0, 1.0, 2.0]), 0.1, np.radians([0.3, 0.3, 1.0])
    P0 = em.initial_covariance(layout, pos_s, vel_s, att_s, cfg.imu)
    i0 = int(np.searchsorted(sim.truth_t, t0 - 1e-9))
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
