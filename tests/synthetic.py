"""Synthetic RunResults for the writer and diagnostics tests (no estimator needed)."""

from __future__ import annotations

import numpy as np

from insproc.log import Trajectory
from insproc.nav.earth import lla_to_ned, ned_to_lla
from insproc.solution import InnovationRecord, NavSolution, RunResult

ORIGIN = np.array([np.radians(47.3977), np.radians(8.5456), 488.0])


def circle_ned(t: np.ndarray, radius=50.0, period=60.0) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities NED (m, m/s) of a horizontal circle flown at 20 m up."""
    w = 2 * np.pi / period
    pos = np.column_stack([radius * np.sin(w * t), radius * (1 - np.cos(w * t)),
                           np.full_like(t, -20.0)])
    vel = np.column_stack([radius * w * np.cos(w * t), radius * w * np.sin(w * t),
                           np.zeros_like(t)])
    return pos, vel


def make_solution(label: str, t: np.ndarray, rng: np.random.Generator,
                  sigma_scale: float = 1.0) -> NavSolution:
    """A solution along the circle with sigmas that converge from large initial values and a
    non-diagonal NED position covariance."""
    n = len(t)
    pos, vel = circle_ned(t)
    decay = np.exp(-t / 10.0)[:, None]
    pos_sigma = sigma_scale * (np.array([1.0, 1.5, 3.0]) + 20.0 * decay)
    vel_sigma = sigma_scale * (np.array([0.05, 0.06, 0.1]) + 2.0 * decay)
    euler_sigma = np.radians(np.array([0.5, 0.6, 2.0]) + np.array([5.0, 5.0, 60.0]) * decay)
    # correlation between north and east, and a little with down
    corr = np.array([[1.0, 0.6, 0.1], [0.6, 1.0, -0.2], [0.1, -0.2, 1.0]])
    pos_cov = pos_sigma[:, :, None] * corr * pos_sigma[:, None, :]
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    euler = np.column_stack([np.full(n, 0.05), np.full(n, -0.02), yaw])
    ab_sigma = 0.02 + 0.3 * decay * np.ones((1, 3))
    gb_sigma = 1e-4 + 5e-3 * decay * np.ones((1, 3))
    return NavSolution(
        label=label, time_s=t.copy(), lla=ned_to_lla(pos, ORIGIN), vel_ned=vel, euler=euler,
        pos_sigma_ned=pos_sigma, vel_sigma_ned=vel_sigma, euler_sigma=euler_sigma,
        accel_bias=0.05 + 0.001 * rng.standard_normal((n, 3)),
        gyro_bias=1e-3 + 1e-5 * rng.standard_normal((n, 3)),
        accel_bias_sigma=ab_sigma, gyro_bias_sigma=gb_sigma, pos_cov_ned=pos_cov)


def make_innovations(name: str, t: np.ndarray, sigma: np.ndarray, rng: np.random.Generator,
                     s_scale: float = 1.0, ar_phi: float = 0.0, bias=None,
                     outliers: np.ndarray | None = None, components=None,
                     unit="m") -> InnovationRecord:
    """Innovations whose true covariance is diag(sigma^2) while the filter claims
    ``s_scale`` times that; AR(1) correlation ``ar_phi`` (unit marginal variance); an added
    ``bias`` (in sigmas, per component); ``outliers``: indices made 20-sigma jumps and gated."""
    n, d = len(t), len(sigma)
    w = rng.standard_normal((n, d))
    if ar_phi:
        e = np.empty_like(w)
        e[0] = w[0]
        k = np.sqrt(1 - ar_phi**2)
        for i in range(1, n):
            e[i] = ar_phi * e[i - 1] + k * w[i]
        w = e
    if bias is not None:
        w = w + np.asarray(bias)
    accepted = np.ones(n, dtype=bool)
    if outliers is not None:
        w[outliers] += 20.0
        accepted[outliers] = False
    innov = w * sigma
    S = np.broadcast_to(np.diag(s_scale * sigma**2), (n, d, d)).copy()
    nis = np.einsum("ni,nij,nj->n", innov, np.linalg.inv(S), innov)
    return InnovationRecord(name=name, components=components or [f"c{i}" for i in range(d)],
                            unit=unit, time_s=t.copy(), innovation=innov, innovation_cov=S,
                            nis=nis, accepted=accepted)


def make_run(seed: int = 1, duration=120.0, rate=10.0, gnss_rate=5.0, **innov_kw) -> RunResult:
    """A full RunResult: forward and smoothed solutions, gnss_pos / gnss_vel / baro innovations.
    ``innov_kw`` go to the gnss_pos innovations (to inject faults)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate)
    fwd = make_solution("forward", t, rng)
    sm = make_solution("smoothed", t, rng, sigma_scale=0.7)
    # smoothed differs from forward by draws of N(0, P_f - P_s): a consistent smoother
    dsig = np.sqrt(fwd.pos_sigma_ned**2 - sm.pos_sigma_ned**2)
    shift = dsig * rng.standard_normal(dsig.shape)
    sm.lla = ned_to_lla(lla_to_ned(fwd.lla, ORIGIN) + shift, ORIGIN)
    dv = np.sqrt(fwd.vel_sigma_ned**2 - sm.vel_sigma_ned**2)
    sm.vel_ned = fwd.vel_ned + dv * rng.standard_normal(dv.shape)
    de = np.sqrt(fwd.euler_sigma**2 - sm.euler_sigma**2)
    sm.euler = fwd.euler + de * rng.standard_normal(de.shape)
    tg = np.arange(0.5, duration, 1.0 / gnss_rate)
    innovations = {
        "gnss_pos": make_innovations("gnss_pos", tg, np.array([1.5, 1.5, 3.0]), rng,
                                     components=["n", "e", "d"], **innov_kw),
        "gnss_vel": make_innovations("gnss_vel", tg, np.array([0.1, 0.1, 0.2]), rng,
                                     components=["vn", "ve", "vd"], unit="m/s"),
        "baro": make_innovations("baro", np.arange(0.3, duration, 0.1), np.array([0.5]), rng,
                                 components=["h"]),
    }
    return RunResult(forward=fwd, smoothed=sm, innovations=innovations,
                     stats={"wall_time_s": 1.25, "imu_samples": 12000},
                     alignment={"method": "static", "duration_s": 10.0, "yaw_deg": 12.0},
                     warnings=["synthetic run"])


def make_reference(result: RunResult, offset_ned=(0.5, -0.3, 1.0)) -> Trajectory:
    """An onboard trajectory: the smoothed one shifted by ``offset_ned`` metres, at 5 Hz."""
    sm = result.best
    t = np.arange(sm.time_s[0], sm.time_s[-1], 0.2)
    ned = np.column_stack([np.interp(t, sm.time_s, c) for c in lla_to_ned(sm.lla, ORIGIN).T])
    vel = np.column_stack([np.interp(t, sm.time_s, c) for c in sm.vel_ned.T])
    yaw = np.interp(t, sm.time_s, np.unwrap(sm.euler[:, 2]))
    euler = np.column_stack([np.interp(t, sm.time_s, sm.euler[:, 0]),
                             np.interp(t, sm.time_s, sm.euler[:, 1]),
                             np.angle(np.exp(1j * yaw))])
    return Trajectory(time_s=t, lla=ned_to_lla(ned + np.asarray(offset_ned), ORIGIN),
                      vel_ned=vel, euler=euler, name="EKF3")

