"""Levelling: roll and pitch from the specific force at rest, and the accelerometer bias that
one attitude shows (its component along gravity).

Body FRD, NED, radians, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from ..nav.attitude import rotation_from_euler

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
