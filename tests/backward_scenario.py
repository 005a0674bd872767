"""A simulated drive for the whole-log coverage tests: it accelerates from the first sample
(no rest at the start), drives laps with turns and rests only at the end; the true initial state
as an alignment (the forward-aligned reference), and helpers that compare a solution with the
truth."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from insproc import sim
from insproc.config import IMU_PRESETS, Config
from insproc.nav import attitude, earth

IMU = dataclasses.replace(IMU_PRESETS["industrial"])
END_REST_S = 25.0


def drive(seed: int = 3, laps: int = 2):
    """The log: accelerating to 10 m/s from the first sample, ``laps`` laps of a rounded
    square, 25 s at rest."""
    b = sim.CourseBuilder(course0=np.radians(30.0))
    b.accelerate(10.0, 5.0)
    for _ in range(laps):
        for _ in range(4):
            b.straight(8.0).turn(np.pi / 2, 0.25, 2.0)
    b.straight(5.0).accelerate(0.0, 5.0).wait(END_REST_S)
    traj = b.build(name="drive-rest-at-ends")
    return sim.simulate(traj, IMU, imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=seed,
                        gnss=sim.GnssModel(pos_sigma_m=(1.0, 1.0, 2.0),
                                           vel_sigma_m_s=(0.1, 0.1, 0.1)))


def moving(seed: int = 3, laps: int = 3):
    """A log that never rests: accelerating from the first sample, then ``laps`` laps; the
    default alignment finds the heading from the motion some seconds in."""
    b = sim.CourseBuilder(course0=np.radians(30.0))
    b.accelerate(10.0, 5.0)
    for _ in range(laps):
        for _ in range(4):
            b.straight(8.0).turn(np.pi / 2, 0.25, 2.0)
    return sim.simulate(b.build(name="moving"), IMU, imu_rate_hz=100.0, gnss_rate_hz=5.0,
                        seed=seed, gnss=sim.GnssModel(pos_sigma_m=(1.0, 1.0, 2.0),
                                                      vel_sigma_m_s=(0.1, 0.1, 0.1)))


def true_alignment(log, t: float, level_sigma=np.radians(0.1), yaw_sigma=np.radians(1.0)):
    """An alignment object (what :func:`insproc.pipeline.initial_state` reads) holding the true
    attitude and velocity at ``t``, with the given 1-sigma; biases zero with the preset's
    sigma (the simulation draws them from it)."""
    _, vel, eul = truth_at(log, np.array([t]))
    return SimpleNamespace(
        time_s=float(t), euler=eul[0], euler_sigma=np.array([level_sigma, level_sigma,
                                                             yaw_sigma]),
        vel_ned=vel[0], stationary=False, window=None, heading_source="truth",
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3), warnings=[])


def config() -> Config:
    return Config(imu=IMU)


def truth_at(log, times):
    """Truth (lla, vel, euler) at the IMU samples nearest ``times``."""
    tr = log.truth
    idx = np.clip(np.searchsorted(tr.time_s, times), 0, len(tr.time_s) - 1)
    return tr.lla[idx], tr.vel_ned[idx], tr.euler[idx]


def errors(log, sol, sel=slice(None)):
    """Position (NED m), velocity (NED m/s) and attitude (roll, pitch, yaw rad) errors of
    ``sol`` against the truth at its epochs ``sel``."""
    t = sol.time_s[sel]
    lla, vel, eul = truth_at(log, t)
    e_pos = earth.lla_difference_ned(sol.lla[sel], lla)
    e_vel = sol.vel_ned[sel] - vel
    e_att = sol.euler[sel] - eul
    e_att = (e_att + np.pi) % (2 * np.pi) - np.pi
    return e_pos, e_vel, e_att


def rms(x):
    return float(np.sqrt(np.mean(np.sum(np.asarray(x) ** 2, axis=-1))))


def yaw_at(log, t):
    return float(truth_at(log, np.array([t]))[2][0, 2])


def quat_of(euler):
    return attitude.quat_from_euler(np.asarray(euler, float))
