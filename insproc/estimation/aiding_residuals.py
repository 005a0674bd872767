"""Compiled residual functions of the aiding measurements (barometer, ZUPT, ZARU, NHC, odometry).

Same contract as the GNSS ones in :mod:`.measurements`: each returns ``(y, H, R)`` with
``y = predicted - measured`` at the nominal state and ``H`` the Jacobian of ``y`` with respect to
the error state (estimate minus truth), so that ``y ≈ H dx - noise``. With the attitude error
``C_est = (I + [psi x]) C_true`` a body-frame projection of an NED vector ``v`` linearises as

    C_est^T v_est ≈ C^T v_true + C^T dv + C^T [v x] psi

which is where the attitude blocks below come from. Auxiliary states (baro bias and scale,
odometer scale)
are read from ``aux``; their position in the error state is a parameter of the measurement, and
their index in ``aux`` is that minus the number of IMU states (``n_states - len(aux)``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..nav.attitude import quat_to_dcm, skew

#: measurement codes of :func:`insproc.estimation.measurements.residual_kernel`
BARO, ZUPT, ZARU, NHC, ODOMETRY, MAG_HEADING = 2, 3, 4, 5, 6, 7


@njit(cache=True)
def mount_matrix(pitch, yaw):
    """Rotation taking IMU-body vectors into the vehicle frame, for an IMU mounted at ``yaw``
    then ``pitch`` (rad, ZYX order, no roll) relative to the vehicle's forward/right/down axes:
    ``v_vehicle = M v_body`` with ``M = (Rz(yaw) Ry(pitch))``."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    return np.array([[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]])


@njit(cache=True)
def aux_value(aux, state_index, n_states):
    return aux[state_index - (n_states - aux.shape[0])]


@njit(cache=True)
def baro_altitude(val, sig, dt_meas, params, nav, aux, n_states):
    """Baro altitude ``val[0]`` (m, up) = true height + bias + scale * (height - h_ref) + noise;
    the bias is the aux state at ``params[0]``, the scale error the one at ``params[1]`` (none
    when negative) and ``h_ref = params[2]`` (m) the height where the bias was initialised.
    The state is extrapolated to the sample time by its vertical velocity."""
    k = int(params[0])
    k_s = int(params[1])
    h = nav[2] - nav[5] * dt_meas
    y = np.empty(1)
    y[0] = h + aux_value(aux, k, n_states) - val[0]
    H = np.zeros((1, n_states))
    H[0, 2] = -1.0  # h_est - h_true = -dr_D
    H[0, k] = 1.0
    if k_s >= 0:
        s = aux_value(aux, k_s, n_states)
        y[0] += s * (h - params[2])
        H[0, 2] = -(1.0 + s)
        H[0, k_s] = h - params[2]
    R = np.empty((1, 1))
    R[0, 0] = sig[0] * sig[0]
    return y, H, R


@njit(cache=True)
def zero_velocity(sig, nav, n_states):
    """ZUPT: the NED velocity is zero (measured value 0)."""
    y = nav[3:6].copy()
    H = np.zeros((3, n_states))
    for i in range(3):
        H[i, 3 + i] = 1.0
    return y, H, np.diag(sig[0:3] ** 2)


@njit(cache=True)
def zero_angular_rate(val, sig, nav, corr, aux, n_states, earth_rate):
    """ZARU: at rest the gyro senses only Earth rate (``earth_rate``, rad/s, of the run). ``val`` is the mean *raw* gyro rate
    (rad/s, body) over a short window; corrected with the current estimates it must equal
    ``C^T w_ie``. Corrected rate = (raw - b) / (1 + s), so d(rate)/d(db) = -1 / (1 + s) and
    d(rate)/d(ds) = -rate / (1 + s) per axis (the latter when scale factors are estimated)."""
    c = quat_to_dcm(nav[6:10])
    sl, cl = np.sin(nav[0]), np.cos(nav[0])
    w_ie = np.array([earth_rate * cl, 0.0, -earth_rate * sl])
    y = np.empty(3)
    H = np.zeros((3, n_states))
    with_scale = n_states - aux.shape[0] > 15
    for j in range(3):
        y[j] = (val[j] - corr[3 + j]) / (1.0 + corr[9 + j])
        H[j, 12 + j] = -1.0 / (1.0 + corr[9 + j])
        if with_scale:
            H[j, 18 + j] = -y[j] / (1.0 + corr[9 + j])
    y -= c.T @ w_ie
    H[:, 6:9] = -c.T @ skew(w_ie)
    return y, H, np.diag(sig[0:3] ** 2)


@njit(cache=True)
def _vehicle_velocity(nav, params, omega_b, corr, n_imu, earth_rate):
    """Velocity (m/s, vehicle frame) of the constraint point at ``params[3:6]`` (body FRD, m,
    from the IMU) and its Jacobian ``(3, n_imu)`` over the IMU error states.

    The point moves relative to the Earth at ``C^T v + w_eb x l`` (body axes) with
    ``w_eb = w_ib - C^T w_ie``; ``omega_b`` is the corrected gyro rate ``w_ib`` of the epoch
    and ``earth_rate`` (rad/s) the Earth's rotation rate of the run.
    The transport rate (``v / R`` times the lever arm, below 1e-5 m/s) is left out. The
    corrected rate is ``(raw - b) / (1 + s)``, so its error is ``-db / (1 + s) - w ds / (1 + s)``
    per axis and ``d(w x l) = -[l x] d(w)`` gives the gyro bias and scale-factor columns.
    """
    c = quat_to_dcm(nav[6:10])
    m = mount_matrix(params[0], params[1])
    lever = params[3:6]
    sl, cl = np.sin(nav[0]), np.cos(nav[0])
    w_ie = np.array([earth_rate * cl, 0.0, -earth_rate * sl])
    w_eb = omega_b - c.T @ w_ie
    v_vehicle = m @ (c.T @ nav[3:6] + np.cross(w_eb, lever))
    J = np.zeros((3, n_imu))
    mct = m @ c.T
    J[:, 3:6] = mct
    # C_est^T u = C^T u + C^T [u x] psi, for u = v and (through -w_eb x l) u = w_ie
    J[:, 6:9] = mct @ skew(nav[3:6]) + m @ skew(lever) @ c.T @ skew(w_ie)
    ml = m @ skew(lever)
    for j in range(3):
        J[:, 12 + j] = ml[:, j] / (1.0 + corr[9 + j])
        if n_imu > 15:
            J[:, 18 + j] = ml[:, j] * omega_b[j] / (1.0 + corr[9 + j])
    return v_vehicle, J


@njit(cache=True)
def non_holonomic(sig, params, nav, omega_b, corr, aux, n_states, earth_rate):
    """NHC: a ground vehicle's lateral and vertical velocity (vehicle frame) at its constraint
    point (lever arm ``params[3:6]``, body FRD m) are zero."""
    n_imu = n_states - aux.shape[0]
    v_vehicle, J = _vehicle_velocity(nav, params, omega_b, corr, n_imu, earth_rate)
    y = v_vehicle[1:3].copy()
    H = np.zeros((2, n_states))
    H[:, 0:n_imu] = J[1:3]
    return y, H, np.diag(sig[0:2] ** 2)


@njit(cache=True)
def odometer_speed(val, sig, params, nav, omega_b, corr, aux, n_states, earth_rate):
    """Odometer forward speed ``val[0]`` = (1 + k) * true forward speed of the constraint point
    (lever arm ``params[3:6]``) + noise, with the scale error ``k`` the aux state at
    ``params[2]``."""
    k_idx = int(params[2])
    n_imu = n_states - aux.shape[0]
    scale = 1.0 + aux_value(aux, k_idx, n_states)
    v_vehicle, J = _vehicle_velocity(nav, params, omega_b, corr, n_imu, earth_rate)
    y = np.empty(1)
    y[0] = scale * v_vehicle[0] - val[0]
    H = np.zeros((1, n_states))
    H[0, 0:n_imu] = scale * J[0]
    H[0, k_idx] = v_vehicle[0]
    R = np.empty((1, 1))
    R[0, 0] = sig[0] * sig[0]
    return y, H, R


@njit(cache=True)
def mag_heading(val, sig, params, nav, n_states):
    """Magnetic heading: the measured body field ``val`` (any unit), rotated into NED with the
    estimated attitude, points to magnetic north, whose azimuth is the declination
    ``params[0]`` (rad). ``y`` is the azimuth of the rotated field minus the declination.

    With ``m = C_est m_b = m_true + psi x m_true`` the azimuth changes by
    ``psi_D - (m_N m_D psi_N + m_E m_D psi_E) / (m_N^2 + m_E^2)``: mostly the yaw error, plus
    the tilt error seen through the field's inclination.
    """
    m = quat_to_dcm(nav[6:10]) @ val
    h2 = m[0] * m[0] + m[1] * m[1]
    y = np.empty(1)
    y[0] = (np.arctan2(m[1], m[0]) - params[0] + np.pi) % (2.0 * np.pi) - np.pi
    H = np.zeros((1, n_states))
    H[0, 6] = -m[0] * m[2] / h2
    H[0, 7] = -m[1] * m[2] / h2
    H[0, 8] = 1.0
    R = np.empty((1, 1))
    R[0, 0] = sig[0] * sig[0]
    return y, H, R
