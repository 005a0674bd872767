"""The aiding measurement types (barometer, ZUPT, ZARU, NHC, odometer, magnetic heading): the
class and the compiled residual kernel of each, registered with its code
(:mod:`.measurement_registry`). The builder that makes them from a log is :mod:`.aiding`.

Same contract as the GNSS ones in :mod:`.measurements`: each kernel returns ``(y, H, R)`` with
``y = predicted - measured`` at the nominal state and ``H`` the Jacobian of ``y`` with respect to
the error state (estimate minus truth), so that ``y ≈ H dx - noise``. With the attitude error
``C_est = (I + [psi x]) C_true`` a body-frame projection of an NED vector ``v`` linearises as

    C_est^T v_est ≈ C^T v_true + C^T dv + C^T [v x] psi

which is where the attitude blocks below come from. Auxiliary states (baro bias and scale,
odometer scale) are read from ``aux``; their error-state indices are the measurement's integer
``states`` (named by the ``S_*`` constants below; -1: not estimated), its constants the float
``params`` (``P_*``), and ``lay`` is the run's :class:`.state_index.KernelLayout`.

Every residual function has the same signature, ``(val, sig, dt_meas, params, states, nav,
motion, corr, aux, lay, earth_rate) -> (y, H, R)``, so that the measurement registry
(:mod:`.measurements`) dispatches on the type's code alone.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..nav.attitude import quat_to_dcm, skew
from .measurement_registry import N_PARAMS, Measurement, register
from .rest_updates import ZUPT_REACQUIRE_S
from .state_index import (
    CORR_BG,
    CORR_SG,
    ERR_ATT,
    ERR_BG,
    ERR_POS,
    ERR_SG,
    ERR_VEL,
    MOTION_RATE,
    NAV_H,
    NAV_LAT,
    NAV_QUAT,
    NAV_VEL,
)

#: measurement codes of :func:`insproc.estimation.measurements.residual_kernel`
BARO, ZUPT, ZARU, NHC, ODOMETRY, MAG_HEADING = 2, 3, 4, 5, 6, 7

#: baro: float parameter (the height where the bias was initialised, m) and states
P_BARO_H_REF = 0
S_BARO_BIAS, S_BARO_SCALE = 0, 1
#: vehicle frame (NHC, odometer): mounting pitch and yaw (rad), lever arm of the constraint
#: point (body FRD m, 3 numbers); the odometer's scale-error state
P_MOUNT_PITCH, P_MOUNT_YAW, P_VEHICLE_LEVER = 0, 1, 2
S_ODOMETER_SCALE = 0
#: magnetic heading: the declination, rad
P_DECLINATION = 0


@njit(cache=True)
def mount_matrix(pitch, yaw):
    """Rotation taking IMU-body vectors into the vehicle frame, for an IMU mounted at ``yaw``
    then ``pitch`` (rad, ZYX order, no roll) relative to the vehicle's forward/right/down axes:
    ``v_vehicle = M v_body`` with ``M = (Rz(yaw) Ry(pitch))``."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    return np.array([[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]])


@njit(cache=True)
def aux_value(aux, state_index, lay):
    """Value of the aux state at error-state index ``state_index``."""
    return aux[state_index - lay.aux_offset]


@njit(cache=True)
def baro_altitude(val, sig, dt_meas, params, states, nav, motion, corr, aux, lay, earth_rate):
    """Baro altitude ``val[0]`` (m, up) = true height + bias + scale * (height - h_ref) + noise;
    the bias is the aux state ``states[S_BARO_BIAS]``, the scale error ``states[S_BARO_SCALE]``
    (none when negative) and ``h_ref = params[P_BARO_H_REF]`` (m) the height where the bias was
    initialised. The state is extrapolated to the sample time by its vertical velocity."""
    k = states[S_BARO_BIAS]
    k_s = states[S_BARO_SCALE]
    h = nav[NAV_H] - nav[NAV_VEL + 2] * dt_meas
    y = np.empty(1)
    y[0] = h + aux_value(aux, k, lay) - val[0]
    H = np.zeros((1, lay.n_states))
    H[0, ERR_POS + 2] = -1.0  # h_est - h_true = -dr_D
    H[0, k] = 1.0
    if k_s >= 0:
        s = aux_value(aux, k_s, lay)
        y[0] += s * (h - params[P_BARO_H_REF])
        H[0, ERR_POS + 2] = -(1.0 + s)
        H[0, k_s] = h - params[P_BARO_H_REF]
    R = np.empty((1, 1))
    R[0, 0] = sig[0] * sig[0]
    return y, H, R


@njit(cache=True)
def zero_velocity(val, sig, dt_meas, params, states, nav, motion, corr, aux, lay, earth_rate):
    """ZUPT: the NED velocity is zero (measured value 0)."""
    y = nav[NAV_VEL:NAV_VEL + 3].copy()
    H = np.zeros((3, lay.n_states))
    for i in range(3):
        H[i, ERR_VEL + i] = 1.0
    return y, H, np.diag(sig[0:3] ** 2)


@njit(cache=True)
def zero_angular_rate(val, sig, dt_meas, params, states, nav, motion, corr, aux, lay,
                      earth_rate):
    """ZARU: at rest the gyro senses only Earth rate (``earth_rate``, rad/s, of the run).
    ``val`` is the mean *raw* gyro rate
    (rad/s, body) over a short window; corrected with the current estimates it must equal
    ``C^T w_ie``. Corrected rate = (raw - b) / (1 + s), so d(rate)/d(db) = -1 / (1 + s) and
    d(rate)/d(ds) = -rate / (1 + s) per axis (the latter when scale factors are estimated)."""
    c = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4])
    sl, cl = np.sin(nav[NAV_LAT]), np.cos(nav[NAV_LAT])
    w_ie = np.array([earth_rate * cl, 0.0, -earth_rate * sl])
    y = np.empty(3)
    H = np.zeros((3, lay.n_states))
    for j in range(3):
        y[j] = (val[j] - corr[CORR_BG + j]) / (1.0 + corr[CORR_SG + j])
        H[j, ERR_BG + j] = -1.0 / (1.0 + corr[CORR_SG + j])
        if lay.scale_factors:
            H[j, ERR_SG + j] = -y[j] / (1.0 + corr[CORR_SG + j])
    y -= c.T @ w_ie
    H[:, ERR_ATT:ERR_ATT + 3] = -c.T @ skew(w_ie)
    return y, H, np.diag(sig[0:3] ** 2)


@njit(cache=True)
def _vehicle_velocity(nav, params, omega_b, corr, lay, earth_rate):
    """Velocity (m/s, vehicle frame) of the constraint point at
    ``params[P_VEHICLE_LEVER:+3]`` (body FRD, m, from the IMU) and its Jacobian
    ``(3, lay.aux_offset)`` over the INS and IMU error states.

    The point moves relative to the Earth at ``C^T v + w_eb x l`` (body axes) with
    ``w_eb = w_ib - C^T w_ie``; ``omega_b`` is the corrected gyro rate ``w_ib`` of the epoch
    and ``earth_rate`` (rad/s) the Earth's rotation rate of the run.
    The transport rate (``v / R`` times the lever arm, below 1e-5 m/s) is left out. The
    corrected rate is ``(raw - b) / (1 + s)``, so its error is ``-db / (1 + s) - w ds / (1 + s)``
    per axis and ``d(w x l) = -[l x] d(w)`` gives the gyro bias and scale-factor columns.
    """
    c = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4])
    m = mount_matrix(params[P_MOUNT_PITCH], params[P_MOUNT_YAW])
    lever = params[P_VEHICLE_LEVER:P_VEHICLE_LEVER + 3]
    sl, cl = np.sin(nav[NAV_LAT]), np.cos(nav[NAV_LAT])
    w_ie = np.array([earth_rate * cl, 0.0, -earth_rate * sl])
    w_eb = omega_b - c.T @ w_ie
    vel = nav[NAV_VEL:NAV_VEL + 3]
    v_vehicle = m @ (c.T @ vel + np.cross(w_eb, lever))
    J = np.zeros((3, lay.aux_offset))
    mct = m @ c.T
    J[:, ERR_VEL:ERR_VEL + 3] = mct
    # C_est^T u = C^T u + C^T [u x] psi, for u = v and (through -w_eb x l) u = w_ie
    J[:, ERR_ATT:ERR_ATT + 3] = mct @ skew(vel) + m @ skew(lever) @ c.T @ skew(w_ie)
    ml = m @ skew(lever)
    for j in range(3):
        J[:, ERR_BG + j] = ml[:, j] / (1.0 + corr[CORR_SG + j])
        if lay.scale_factors:
            J[:, ERR_SG + j] = ml[:, j] * omega_b[j] / (1.0 + corr[CORR_SG + j])
    return v_vehicle, J


@njit(cache=True)
def non_holonomic(val, sig, dt_meas, params, states, nav, motion, corr, aux, lay, earth_rate):
    """NHC: a ground vehicle's lateral and vertical velocity (vehicle frame) at its constraint
    point (lever arm ``params[P_VEHICLE_LEVER:+3]``, body FRD m) are zero; ``motion[MOTION_RATE:+3]`` is
    the corrected body rate of the epoch."""
    v_vehicle, J = _vehicle_velocity(nav, params, motion[MOTION_RATE:MOTION_RATE + 3], corr, lay,
                                     earth_rate)
    y = v_vehicle[1:3].copy()
    H = np.zeros((2, lay.n_states))
    H[:, 0:lay.aux_offset] = J[1:3]
    return y, H, np.diag(sig[0:2] ** 2)


@njit(cache=True)
def odometer_speed(val, sig, dt_meas, params, states, nav, motion, corr, aux, lay, earth_rate):
    """Odometer forward speed ``val[0]`` = (1 + k) * true forward speed of the constraint point
    (lever arm ``params[P_VEHICLE_LEVER:+3]``) + noise, with the scale error ``k`` the aux
    state ``states[S_ODOMETER_SCALE]``."""
    k_idx = states[S_ODOMETER_SCALE]
    scale = 1.0 + aux_value(aux, k_idx, lay)
    v_vehicle, J = _vehicle_velocity(nav, params, motion[MOTION_RATE:MOTION_RATE + 3], corr, lay,
                                     earth_rate)
    y = np.empty(1)
    y[0] = scale * v_vehicle[0] - val[0]
    H = np.zeros((1, lay.n_states))
    H[0, 0:lay.aux_offset] = scale * J[0]
    H[0, k_idx] = v_vehicle[0]
    R = np.empty((1, 1))
    R[0, 0] = sig[0] * sig[0]
    return y, H, R


@njit(cache=True)
def mag_heading(val, sig, dt_meas, params, states, nav, motion, corr, aux, lay, earth_rate):
    """Magnetic heading: the measured body field ``val`` (any unit), rotated into NED with the
    estimated attitude, points to magnetic north, whose azimuth is the declination
    ``params[P_DECLINATION]`` (rad). ``y`` is the azimuth of the rotated field minus the
    declination.

    With ``m = C_est m_b = m_true + psi x m_true`` the azimuth changes by
    ``psi_D - (m_N m_D psi_N + m_E m_D psi_E) / (m_N^2 + m_E^2)``: mostly the yaw error, plus
    the tilt error seen through the field's inclination.
    """
    m = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4]) @ val
    h2 = m[0] * m[0] + m[1] * m[1]
    y = np.empty(1)
    y[0] = (np.arctan2(m[1], m[0]) - params[P_DECLINATION] + np.pi) % (2.0 * np.pi) - np.pi
    H = np.zeros((1, lay.n_states))
    H[0, ERR_ATT] = -m[0] * m[2] / h2
    H[0, ERR_ATT + 1] = -m[1] * m[2] / h2
    H[0, ERR_ATT + 2] = 1.0
    R = np.empty((1, 1))
    R[0, 0] = sig[0] * sig[0]
    return y, H, R


# ------------------------------------------------------------------ the measurement classes

@register(BARO, baro_altitude)
class BaroAltitude(Measurement):
    """Baro altitude (m, up) = height + bias (aux state ``bias_index``) + noise, optionally
    + scale (aux state ``scale_index``, -1: none) * (height - ``h_ref`` m)."""

    name = "baro"
    components = ["up"]
    unit = "m"
    #: a baro the filter rejects for long has not failed: the INS height has run off (a tilt
    #: error in aggressive flight); widen the height and re-acquire, as for GNSS
    reacquire = True
    reacquire_state = 2

    def __init__(self, time_s, alt_m, sigma_m, bias_index: int, scale_index: int = -1,
                 h_ref: float = 0.0):
        super().__init__(time_s, np.reshape(alt_m, (-1, 1)), np.reshape(sigma_m, (-1, 1)))
        self.bias_index = int(bias_index)
        self.scale_index = int(scale_index)
        self.h_ref = float(h_ref)

    @property
    def params(self):
        p = np.zeros(N_PARAMS)
        p[P_BARO_H_REF] = self.h_ref
        return p

    @property
    def states(self):
        s = super().states
        s[S_BARO_BIAS], s[S_BARO_SCALE] = self.bias_index, self.scale_index
        return s


@register(ZUPT, zero_velocity)
class ZeroVelocity(Measurement):
    """Zero NED velocity while stationary; ``sigma`` (M, 3) m/s."""

    name = "zupt"
    components = ["north", "east", "down"]
    unit = "m/s"
    #: velocity random-walk PSD (m^2/s^3, body axes) the filter adds over the rests beyond its
    #: IMU model's (see :mod:`.rest_updates`); None: none
    rest_accel_psd = None
    #: rejected this long in a row inside one rest, it re-acquires (s; see :mod:`.rest_updates`)
    rest_reacquire_s = ZUPT_REACQUIRE_S

    def __init__(self, time_s, sigma):
        super().__init__(time_s, np.zeros((len(time_s), 3)), sigma)


@register(ZARU, zero_angular_rate)
class ZeroAngularRate(Measurement):
    """Zero rate over the Earth while stationary; ``values`` are the mean raw gyro rates
    (rad/s, body) over the update interval, ``sigma`` (M, 3) rad/s."""

    name = "zaru"
    components = ["x", "y", "z"]
    unit = "rad/s"


class _VehicleFrame(Measurement):
    """Measurements in the vehicle frame (IMU turned by the mounting yaw and pitch, rad) at the
    vehicle's constraint point, ``lever_arm`` (body FRD, m) from the IMU."""

    def __init__(self, time_s, values, sigma, mount_pitch=0.0, mount_yaw=0.0, lever_arm=None):
        super().__init__(time_s, values, sigma)
        self.mount = (float(mount_pitch), float(mount_yaw))
        self.lever_arm = np.zeros(3) if lever_arm is None else np.asarray(lever_arm, float)

    @property
    def params(self):
        p = np.zeros(N_PARAMS)
        p[P_MOUNT_PITCH], p[P_MOUNT_YAW] = self.mount
        p[P_VEHICLE_LEVER:P_VEHICLE_LEVER + 3] = self.lever_arm
        return p


@register(NHC, non_holonomic)
class NonHolonomic(_VehicleFrame):
    """Zero lateral and vertical vehicle-frame velocity; ``sigma`` (M, 2) m/s."""

    name = "nhc"
    components = ["lateral", "vertical"]
    unit = "m/s"

    def __init__(self, time_s, sigma, mount_pitch=0.0, mount_yaw=0.0, lever_arm=None):
        super().__init__(time_s, np.zeros((len(time_s), 2)), sigma, mount_pitch, mount_yaw,
                         lever_arm)


@register(ODOMETRY, odometer_speed)
class OdometerSpeed(_VehicleFrame):
    """Odometer forward speed (m/s) = (1 + k) * vehicle forward speed; ``k`` is the aux state
    ``scale_index``."""

    name = "odometry"
    components = ["forward"]
    unit = "m/s"

    def __init__(self, time_s, speed, sigma, scale_index: int, mount_pitch=0.0, mount_yaw=0.0,
                 lever_arm=None):
        super().__init__(time_s, np.reshape(speed, (-1, 1)), np.reshape(sigma, (-1, 1)),
                         mount_pitch, mount_yaw, lever_arm)
        self.scale_index = int(scale_index)

    @property
    def states(self):
        s = super().states
        s[S_ODOMETER_SCALE] = self.scale_index
        return s


@register(MAG_HEADING, mag_heading)
class MagHeading(Measurement):
    """Magnetometer heading: the body field (``values``, tesla) must point, once rotated into
    NED by the estimated attitude, at the declination (``params[0]``, rad); sigma in rad."""

    name = "mag_heading"
    components = ["heading"]
    unit = "rad"

    def __init__(self, time_s, field_t, sigma, declination):
        super().__init__(time_s, field_t, np.asarray(sigma, dtype=float)[:, None])
        self.declination = float(declination)

    @property
    def dim(self) -> int:
        return 1

    @property
    def params(self):
        p = np.zeros(N_PARAMS)
        p[P_DECLINATION] = self.declination
        return p
