"""Levelling: roll and pitch from the specific force at rest, and the accelerometer bias that
one attitude shows (its component along gravity).

Body FRD, NED, radians, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from ..nav.attitude import rotation_from_euler
from .stationary import cumulative_sums_at

#: how well normal gravity (Somigliana, with height) matches the local gravity, m/s^2
GRAVITY_MODEL_SIGMA = 1e-3


def level_from_specific_force(f: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad) from a mean at-rest specific force in body FRD (m/s^2)."""
    return float(math.atan2(-f[1], -f[2])), float(math.atan2(f[0], math.hypot(f[1], f[2])))


def accel_bias_along_gravity(f_mean, g_normal, f_noise_mean, imu_model,
                              position_known: bool):
    """Accelerometer bias (body, m/s^2) and per-axis 1-sigma from one attitude at rest: the
    component along the measured specific force is ``|f| - g``; across it nothing is known.
    Without a position (gravity at an assumed latitude and height) nothing is estimated."""
    sigma_h = imu_model.accel_bias_sigma
    if not position_known:
        return np.zeros(3), np.full(3, sigma_h)
    u = np.asarray(f_mean, float) / max(float(np.linalg.norm(f_mean)), 1e-9)
    along = float(np.linalg.norm(f_mean)) - g_normal
    sigma_v = math.sqrt(f_noise_mean ** 2 + (imu_model.accel_scale_sigma * g_normal) ** 2
                        + GRAVITY_MODEL_SIGMA ** 2)
    if sigma_v >= sigma_h:
        return np.zeros(3), np.full(3, sigma_h)
    return along * u, np.sqrt(sigma_h ** 2 * (1.0 - u ** 2) + sigma_v ** 2 * u ** 2)


def level_matrix(roll: float, pitch: float) -> np.ndarray:
    """Body-to-levelled-frame matrix (the attitude with yaw set to zero)."""
    return rotation_from_euler([roll, pitch, 0.0]).as_matrix()


#: length of the stretches tried for levelling without a rest, s
QUASI_STATIC_SPAN_S = 2.0
#: ... searched this far either side of the wanted epoch, s
QUASI_STATIC_SEARCH_S = 20.0


def quasi_static_level(imu, gnss_vel, t: float, accel_bias_sigma: float, g: float):
    """Roll, pitch and tilt sigma (rad) without a rest period, near time ``t`` (s).

    Among the ``QUASI_STATIC_SPAN_S`` stretches within ``QUASI_STATIC_SEARCH_S`` of ``t``, the
    one that turns least and, when ``gnss_vel`` (times, NED velocity, sigma; or None) is
    given, accelerates least is levelled on its mean specific force with the GNSS vertical
    acceleration removed. The horizontal acceleration (unknown in body axes without a heading)
    and the turning within the stretch go into the sigma, with the horizontal accelerometer
    bias; without GNSS an acceleration of 1 m/s^2 is assumed possible. ``g``: local gravity.
    Returns ``(roll, pitch, tilt_sigma, (start_s, end_s))``.
    """
    ts = imu.time_s
    rate = imu.rate_hz
    n = max(5, int(round(QUASI_STATIC_SPAN_S * rate)))
    if len(ts) < n:
        n = len(ts)
    lo = int(np.searchsorted(ts, t - QUASI_STATIC_SEARCH_S))
    hi = int(np.searchsorted(ts, t + QUASI_STATIC_SEARCH_S))
    lo, hi = max(0, min(lo, len(ts) - n)), max(min(hi, len(ts)), lo + n)
    starts = np.arange(lo, hi - n + 1, max(1, n // 4))
    # cumulative sums of the turn and the specific force read at the stretch ends only, the
    # rates converted a block at a time (a long log's are never held whole)
    ends = np.concatenate([starts, starts + n])

    def rows(a, b):
        gyro, accel = imu.rates(slice(a, b))
        return np.hstack([gyro * imu.sample_intervals(slice(a, b))[:, None], accel])

    c = cumulative_sums_at(rows, len(ts), ends)
    m = len(starts)
    turned = np.linalg.norm(c[m:, :3] - c[:m, :3], axis=1)
    f_mean = (c[m:, 3:] - c[:m, 3:]) / n
    if gnss_vel is not None:
        tg, vg, _ = gnss_vel
        v0 = np.stack([np.interp(ts[starts], tg, vg[:, k]) for k in range(3)], axis=1)
        v1 = np.stack([np.interp(ts[starts + n - 1], tg, vg[:, k]) for k in range(3)], axis=1)
        acc = (v1 - v0) / max(n / rate, 1e-3)
        acc_h = np.hypot(acc[:, 0], acc[:, 1])
    else:
        acc_h = np.full(len(starts), 1.0)
    k = int(np.argmin(acc_h / g + turned))
    # a vertical acceleration changes |f| only, not its direction: no tilt error from it
    roll, pitch = level_from_specific_force(f_mean[k])
    sigma = math.sqrt((acc_h[k] / g) ** 2 + turned[k] ** 2 + (accel_bias_sigma / g) ** 2
                      + (0.2 * math.pi / 180.0) ** 2)
    return roll, pitch, sigma, (float(ts[starts[k]]), float(ts[starts[k] + n - 1]))
