"""GNSS measurement types (antenna position and velocity: class and residual kernel of each),
and the dispatch of the compiled filter loop to every registered type's kernel.

The base class, the registry and the kernel contract are in :mod:`.measurement_registry`; the
aiding sensors' types in :mod:`.aiding_residuals`. The filter logs the innovation as
measurement minus prediction.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..nav.attitude import quat_to_dcm
from ..nav.attitude import skew as _skew
from ..nav.earth import earth_rate_ned, radii, transport_rate_ned
from . import aiding_residuals as ar
from .measurement_registry import (  # noqa: F401  (re-exported: the measurements' API)
    N_PARAMS,
    N_STATE_REFS,
    REGISTRY,
    Measurement,
    check_registered,
    kernel_layout,
    register,
)
from .state_index import (
    CORR_SG,
    ERR_ATT,
    ERR_BG,
    ERR_POS,
    ERR_SG,
    ERR_VEL,
    MOTION_ACCEL,
    MOTION_RATE,
    NAV_H,
    NAV_LAT,
    NAV_LON,
    NAV_QUAT,
    NAV_VEL,
    noise_aux_inv_tau,
)

#: measurement codes of the GNSS types
GNSS_POSITION, GNSS_VELOCITY = 0, 1
#: GNSS: lever arm (body FRD m, 3 numbers); lever-arm offset (3 states), extra delay (s) and
#: receiver position error (3 states, NED m)
P_GNSS_LEVER = 0
S_GNSS_LEVER, S_GNSS_DELAY, S_GNSS_ERROR = 0, 1, 2


@njit(cache=True)
def _antenna_states(params, states, aux, lay):
    """Lever arm (body FRD, m) and extra GNSS delay (s) in use, and their error-state indices
    (-1 when not estimated); the estimated states are offsets added to the configured lever
    arm and latency."""
    lever = params[P_GNSS_LEVER:P_GNSS_LEVER + 3].copy()
    i_lever, i_delay = states[S_GNSS_LEVER], states[S_GNSS_DELAY]
    if i_lever >= 0:
        for j in range(3):
            lever[j] += ar.aux_value(aux, i_lever + j, lay)
    delay = ar.aux_value(aux, i_delay, lay) if i_delay >= 0 else 0.0
    return lever, delay, i_lever, i_delay


@njit(cache=True)
def gnss_position(lla_meas, sigma, dt_meas, params, states, nav, motion, corr, aux, lay,
                  earth_rate):
    """Antenna position at the fix time ``dt_meas - delay`` from the epoch (the state is
    extrapolated by its velocity), lever arm included. With ``tau`` the estimated extra delay,
    ``d y / d tau = -v``; with ``l`` the estimated lever arm, ``d y / d l = C``."""
    lever, delay, i_lever, i_delay = _antenna_states(params, states, aux, lay)
    c = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4])
    l_n = c @ lever
    lat, h = lla_meas[0], lla_meas[2]
    r_m, r_n = radii(lat)
    dlon = (nav[NAV_LON] - lla_meas[1] + np.pi) % (2.0 * np.pi) - np.pi
    dt_fix = dt_meas - delay
    y = np.empty(3)
    y[0] = (nav[NAV_LAT] - lat) * (r_m + h) + l_n[0] + nav[NAV_VEL] * dt_fix
    y[1] = dlon * (r_n + h) * np.cos(lat) + l_n[1] + nav[NAV_VEL + 1] * dt_fix
    y[2] = -(nav[NAV_H] - h) + l_n[2] + nav[NAV_VEL + 2] * dt_fix
    H = np.zeros((3, lay.n_states))
    for i in range(3):
        H[i, ERR_POS + i] = 1.0
    H[:, ERR_ATT:ERR_ATT + 3] = -_skew(l_n)
    i_err = states[S_GNSS_ERROR]
    if i_err >= 0:
        # the receiver's slowly varying position error (NED m) is part of the prediction
        for i in range(3):
            y[i] += ar.aux_value(aux, i_err + i, lay)
            H[i, i_err + i] = 1.0
    if i_lever >= 0:
        H[:, i_lever:i_lever + 3] = c
    if i_delay >= 0:
        for i in range(3):
            H[i, i_delay] = -nav[NAV_VEL + i]
    return y, H, np.diag(sigma**2)


@njit(cache=True)
def gnss_velocity(vel_meas, sigma, dt_meas, params, states, nav, motion, corr, aux, lay,
                  earth_rate):
    """Antenna velocity ``v + C (w_b x l) - w_in x (C l)``, extrapolated to the fix time with
    the epoch's NED acceleration ``motion[MOTION_ACCEL:+3]``: ``d y / d tau = -a``; ``d y / d l =
    C [w_b x] - [w_in x] C``; ``w_in`` with the run's Earth rate ``earth_rate`` (rad/s)."""
    lever, delay, i_lever, i_delay = _antenna_states(params, states, aux, lay)
    omega_b = motion[MOTION_RATE:MOTION_RATE + 3]
    c = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4])
    l_n = c @ lever
    lat, h, vn, ve = nav[NAV_LAT], nav[NAV_H], nav[NAV_VEL], nav[NAV_VEL + 1]
    w_in = earth_rate_ned(lat, earth_rate) + transport_rate_ned(lat, h, vn, ve)
    rot = c @ np.cross(omega_b, lever)
    dt_fix = dt_meas - delay
    y = (nav[NAV_VEL:NAV_VEL + 3] + rot - np.cross(w_in, l_n) + motion[MOTION_ACCEL:MOTION_ACCEL + 3] * dt_fix
         - vel_meas)
    H = np.zeros((3, lay.n_states))
    for i in range(3):
        H[i, ERR_VEL + i] = 1.0
    # C_est u = C u + psi x (C u) for u = w_b x l and u = l (under -w_in x)
    H[:, ERR_ATT:ERR_ATT + 3] = -_skew(rot) + _skew(w_in) @ _skew(l_n)
    # corrected rate (raw - b) / (1 + s): d(w x l) = -[l x] dw gives the gyro bias and
    # scale-factor columns
    cl = c @ _skew(lever)
    for j in range(3):
        H[:, ERR_BG + j] = cl[:, j] / (1.0 + corr[CORR_SG + j])
        if lay.scale_factors:
            H[:, ERR_SG + j] = cl[:, j] * omega_b[j] / (1.0 + corr[CORR_SG + j])
    if i_lever >= 0:
        H[:, i_lever:i_lever + 3] = c @ _skew(omega_b) - _skew(w_in) @ c
    if i_delay >= 0:
        for i in range(3):
            H[i, i_delay] = -motion[MOTION_ACCEL + i]
    return y, H, np.diag(sigma**2)


@njit(cache=True)
def decay_receiver_error(aux, codes, states, noise, lay, interval):
    """Propagate the nominal of the receiver's correlated position error states over
    ``interval`` s (either sign): a zero-mean first-order Gauss-Markov state's mean decays as
    ``exp(-|interval| / tau)``. The error-state model (``F = -1/tau``, see
    :func:`insproc.estimation.error_model.fill_dynamics`) holds only if the nominal follows it;
    held constant, the estimate of a slowly varying receiver error would never return to zero,
    and the filter would take that offset for the vehicle's position. ``codes``/``states``: the
    run's measurement sources (type codes and state references); ``noise``: the process-noise
    vector (1/tau of aux state i at :func:`.state_index.noise_aux_inv_tau`)."""
    for c in range(codes.shape[0]):
        i_err = states[c, S_GNSS_ERROR]
        if codes[c] != GNSS_POSITION or i_err < 0:
            continue
        for i in range(3):
            j = i_err + i - lay.aux_offset
            aux[j] *= np.exp(-abs(interval) * noise[noise_aux_inv_tau(j)])


class _AntennaMeasurement(Measurement):
    """A GNSS measurement of the antenna, at ``lever_arm`` (body FRD, m) from the IMU.

    ``lever_index`` / ``delay_index``: error-state indices of an estimated lever-arm offset
    (3 states) and of an estimated extra delay of the fixes (s), or -1 when not estimated;
    ``error_index``: first of three states of the receiver's time-correlated position error
    (NED m, used by the position measurement), or -1.
    """

    def __init__(self, time_s, values, sigma, lever_arm, lever_index: int = -1,
                 delay_index: int = -1, error_index: int = -1):
        super().__init__(time_s, values, sigma)
        self.lever_arm = np.asarray(lever_arm, dtype=float)
        self.lever_index = int(lever_index)
        self.delay_index = int(delay_index)
        self.error_index = int(error_index)

    @property
    def params(self):
        p = np.zeros(N_PARAMS)
        p[P_GNSS_LEVER:P_GNSS_LEVER + 3] = self.lever_arm
        return p

    @property
    def states(self):
        s = super().states
        s[S_GNSS_LEVER] = self.lever_index
        s[S_GNSS_DELAY] = self.delay_index
        s[S_GNSS_ERROR] = self.error_index
        return s


@register(GNSS_POSITION, gnss_position)
class GnssPosition(_AntennaMeasurement):
    """GNSS antenna position; ``values`` are (lat rad, lon rad, h m), ``sigma`` NED metres.

    The antenna sits at ``lever_arm`` (body FRD, m) from the IMU. A measurement taken between
    IMU samples is compared with the state extrapolated by its velocity over the offset.
    """

    name = "gnss_pos"
    components = ["north", "east", "down"]
    unit = "m"
    reacquire = True
    vouched_by = "gnss_vel"


@register(GNSS_VELOCITY, gnss_velocity)
class GnssVelocity(_AntennaMeasurement):
    """GNSS antenna velocity, NED m/s, with the lever-arm rotation term."""

    name = "gnss_vel"
    components = ["north", "east", "down"]
    unit = "m/s"



@njit(cache=True)
def residual_kernel(code, val, sig, dt_meas, params, states, nav, motion, corr, aux, lay,
                    earth_rate):
    """Dispatch to the residual kernel of the registered measurement type ``code`` (numba
    cannot call through a table of functions, so the branches are written out; a test checks
    them against :data:`.measurement_registry.REGISTRY`).

    ``val``/``sig`` are padded to 3 entries; ``dt_meas`` is measurement time minus epoch time;
    ``params``/``states`` the measurement's constants and error-state indices; ``motion`` is
    the corrected body rate (rad/s, body FRD) and the NED acceleration (m/s^2) at the epoch;
    ``corr`` are the current IMU corrections and ``aux`` the auxiliary state values; ``lay``
    the run's KernelLayout; ``earth_rate`` is the Earth's rotation rate of the run (rad/s).
    Returns (y, H, R) with y = predicted - measured.
    """
    args = (val, sig, dt_meas, params, states, nav, motion, corr, aux, lay, earth_rate)
    if code == GNSS_POSITION:
        return gnss_position(*args)
    if code == GNSS_VELOCITY:
        return gnss_velocity(*args)
    if code == ar.BARO:
        return ar.baro_altitude(*args)
    if code == ar.ZUPT:
        return ar.zero_velocity(*args)
    if code == ar.ZARU:
        return ar.zero_angular_rate(*args)
    if code == ar.NHC:
        return ar.non_holonomic(*args)
    if code == ar.ODOMETRY:
        return ar.odometer_speed(*args)
    if code == ar.MAG_HEADING:
        return ar.mag_heading(*args)
    # run_forward checks every code against the registry first (check_registered)
    raise ValueError("unknown measurement code")
