"""What a stationary alignment leaves correlated: the initial covariance of attitude and
sensor biases after levelling and gyro-bias estimation at rest.

At rest the accelerometer shows gravity plus its bias, and levelling makes the estimated
attitude carry the horizontal bias: the estimated specific force is vertical, so the tilt
error and the horizontal accelerometer bias error are one quantity seen twice,

    psi_N = (C db_a)_E / g,   psi_E = -(C db_a)_N / g   (+ the noise of the mean force).

Likewise the gyro bias is the mean rate minus the Earth rate in the body frame of the
*estimated* attitude, so its error carries the attitude error through the Earth rate,

    db_g = n_w - C^T [w_ie x] psi,

(``C`` body to NED, ``psi`` the attitude error with ``C_est = (I + [psi x]) C``, ``db`` estimate
minus truth). A diagonal initial covariance drops these correlations and claims the sum and the
difference of each pair are both known to the single sigmas. The first zero-velocity and
zero-rate updates then "split" them: a consumer IMU standing still learned its heading from
10 to 6 deg, and its tilt and horizontal accelerometer bias each by a factor of 1.4, in its
first second, from nothing but the alignment's own numbers. With the correlations the updates
measure only what the alignment did not already know; heading stays unobservable at rest.
"""

from __future__ import annotations

import math

import numpy as np

from ..nav.attitude import rotation_from_euler, skew
from ..nav.earth import OMEGA_IE, earth_rate_ned, gravity
from .state_index import ATT, BA, BG

#: beyond this heading sigma (rad) the heading error's Earth-rate term is not linear: it stays
#: an independent part of the gyro-bias sigma (the alignment's own cap)
LINEAR_YAW_SIGMA = 1.0


def window_drift_variance(psd, sigma, window_s: float) -> np.ndarray:
    """Variance (per axis) of a bias at the start of a window of ``window_s`` s about its mean
    over the window: a random walk of driving PSD ``psd`` gives ``psd T / 3``, a first-order
    Gauss-Markov bias of steady sigma ``sigma`` (per axis; None for a random walk) no more
    than its own variance."""
    v = np.asarray(psd, float) * max(window_s, 0.0) / 3.0
    return v if sigma is None else np.minimum(v, np.asarray(sigma, float) ** 2)


def correlate_rest_alignment(P0: np.ndarray, euler, lat: float, h: float, imu=None,
                             window_s: float = 0.0, earth_rate: float = OMEGA_IE) -> np.ndarray:
    """``P0`` (a diagonal initial covariance from a stationary alignment) with the attitude,
    accelerometer-bias and gyro-bias blocks replaced by their joint covariance under the
    relations in the module docstring. The diagonal's sigmas are kept: tilt and gyro-bias
    variances beyond what the correlated parts explain are independent noise (of the mean
    force, of the mean rate). ``euler``: the aligned roll, pitch, yaw (rad); ``lat`` (rad) and
    ``h`` (m): where; ``earth_rate`` (rad/s) of the run.

    The alignment measures the biases' means over its window of ``window_s`` s, the filter
    starts at the window's beginning: the biases' drift from there to the mean (``imu``: the
    :class:`insproc.config.ImuModel` whose bias processes the filter runs) is added, per axis
    and independent of the rest. A consumer gyro's bias wanders by a hundred deg/h over a
    minute; held at the mean's sigma (a few deg/h), the first zero-rate updates would push
    the difference into the heading."""
    P = np.array(P0, dtype=float)
    c = rotation_from_euler(np.asarray(euler, float)).as_matrix()
    p_att = np.diag(P[ATT, ATT]).copy()
    p_ba = np.diag(P[BA, BA]).copy()
    p_bg = np.diag(P[BG, BG]).copy()
    drift_a = drift_g = np.zeros(3)
    if imu is not None and window_s > 0:
        def steady(sigma, tau, factors):
            return sigma * np.asarray(factors, float) if math.isfinite(tau) else None

        drift_a = window_drift_variance(
            imu.accel_bias_driving_psd(), steady(imu.accel_bias_sigma, imu.accel_bias_tau_s,
                                                 imu.accel_bias_axis_factors), window_s)
        drift_g = window_drift_variance(
            imu.gyro_bias_driving_psd(), steady(imu.gyro_bias_sigma, imu.gyro_bias_tau_s,
                                                imu.gyro_bias_axis_factors), window_s)
    # tilt (N, E) from the accelerometer bias error (of its mean over the window), body axes
    tilt = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]) @ c / gravity(lat, h)
    tilt_noise = np.maximum(p_att[:2] - np.einsum("ij,j,ij->i", tilt, p_ba, tilt), 0.0)
    # independent sources x = [mean accel bias error (3), its drift to the start (3), tilt
    # noise (2), heading error (1), gyro-rate noise (3), gyro-bias drift to the start (3)]
    n = 15
    m_att = np.zeros((3, n))
    m_att[:2, :3] = tilt
    m_att[0, 6] = m_att[1, 7] = 1.0
    m_att[2, 8] = 1.0
    d = np.concatenate([p_ba, drift_a, tilt_noise, [p_att[2]], np.zeros(3), drift_g])
    g_att = np.array(c.T @ skew(earth_rate_ned(lat, earth_rate)))
    if math.sqrt(p_att[2]) > LINEAR_YAW_SIGMA:
        g_att[:, 2] = 0.0  # heading unknown: its share stays in the gyro-bias noise
    p_att_joint = m_att @ np.diag(d) @ m_att.T
    d[9:12] = np.maximum(p_bg - np.einsum("ij,jk,ik->i", g_att, p_att_joint, g_att), 1e-30)
    m = np.zeros((9, n))
    m[0:3] = m_att
    m[3:6, 0:3] = m[3:6, 3:6] = np.eye(3)
    m[6:9] = -g_att @ m_att
    m[6:9, 9:12] += np.eye(3)
    m[6:9, 12:15] += np.eye(3)
    joint = m @ np.diag(d) @ m.T
    idx = np.concatenate([np.arange(ATT.start, ATT.stop), np.arange(BA.start, BA.stop),
                          np.arange(BG.start, BG.stop)])
    P[np.ix_(idx, idx)] = 0.5 * (joint + joint.T)
    return P
