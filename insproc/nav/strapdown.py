"""Strapdown INS mechanization in the local NED frame on the WGS84 ellipsoid.

The navigation state is a float64 array of length :data:`NAV_SIZE`::

    [lat (rad), lon (rad), h (m), vn, ve, vd (m/s), q0, q1, q2, q3]

with ``q`` the scalar-first quaternion rotating body FRD vectors into NED.

The IMU enters as increments over each sample interval (delta-angle in rad, delta-velocity in m/s,
body frame). One update uses the current and the previous increment (the two-sample algorithm):

* attitude: rotation vector with the coning term ``(dθ_prev × dθ)/12``, followed by the
  navigation-frame rotation over the interval (Earth rate plus transport rate);
* velocity: rotation compensation ``(dθ × dv)/2`` and sculling ``(dθ_prev × dv + dv_prev × dθ)/12``,
  the nav-frame rotation at mid-interval, gravity (Somigliana with height) and Coriolis;
* position: trapezoidal integration of the velocity on the ellipsoid.

Kernels are compiled with numba and cached on disk, so only the very first run pays the compile.
"""

import numpy as np
from numba import njit

from .attitude import cross3 as _cross
from .attitude import quat_product as _qmul
from .attitude import quat_rotate as _qrot
from .attitude import rotvec_quat as _rotvec_quat
from .attitude import unit_quat
from .earth import OMEGA_IE, gravity, radii, transport_rate

#: indices of the navigation state: latitude, longitude (rad), height (m), first of the NED
#: velocity (m/s) and first of the scalar-first quaternion (body FRD to NED)
NAV_LAT, NAV_LON, NAV_H, NAV_VEL, NAV_QUAT = 0, 1, 2, 3, 6
NAV_SIZE = 10


def make_nav_state(lla, vel_ned, quat) -> np.ndarray:
    """Pack position (lat rad, lon rad, h m), NED velocity (m/s) and quaternion into a nav state."""
    nav = np.empty(NAV_SIZE)
    nav[NAV_LAT:NAV_H + 1] = lla
    nav[NAV_VEL:NAV_VEL + 3] = vel_ned
    nav[NAV_QUAT:NAV_QUAT + 4] = quat
    return nav


def increments_from_rates(time_s, gyro_rad_s, accel_m_s2):
    """Convert sampled rates to increments over the intervals between consecutive samples.

    Trapezoidal integration: the increment ending at sample k is ``(x[k-1] + x[k]) / 2 * dt``.
    Returns ``(time_s[1:], dt, dtheta, dvel)``; the first sample only opens the first interval.
    """
    dt = np.diff(time_s)
    dtheta = 0.5 * (gyro_rad_s[1:] + gyro_rad_s[:-1]) * dt[:, None]
    dvel = 0.5 * (accel_m_s2[1:] + accel_m_s2[:-1]) * dt[:, None]
    return time_s[1:], dt, dtheta, dvel


def imu_increments(imu):
    """``(time_s, dt, dtheta, dvel)`` for an :class:`insproc.log.ImuData`, whichever form it holds."""
    if imu.increments:
        return imu.time_s, imu.sample_intervals(), imu.gyro, imu.accel
    return increments_from_rates(imu.time_s, imu.gyro, imu.accel)


@njit(cache=True)
def strapdown_step(nav, dtheta, dvel, dtheta_prev, dvel_prev, dt, two_sample, earth_rate):
    """Advance ``nav`` in place over one IMU interval of ``dt`` seconds.

    ``dtheta``/``dvel``: corrected increments of this interval (rad, m/s, body);
    ``*_prev``: those of the previous interval (zeros at the start). ``two_sample=False`` drops
    the coning and sculling terms (single-sample algorithm, for comparison only).
    ``earth_rate``: Earth's rotation rate, rad/s (:data:`.earth.OMEGA_IE`; its negative for a
    time-reversed pass: see :func:`integrate`).
    Written with scalars only: no array is allocated per sample.
    """
    lat, h = nav[NAV_LAT], nav[NAV_H]
    vn, ve, vd = nav[NAV_VEL], nav[NAV_VEL + 1], nav[NAV_VEL + 2]
    q0, q1, q2, q3 = nav[NAV_QUAT], nav[NAV_QUAT + 1], nav[NAV_QUAT + 2], nav[NAV_QUAT + 3]
    a0, a1, a2 = dtheta[0], dtheta[1], dtheta[2]
    u0, u1, u2 = dvel[0], dvel[1], dvel[2]

    sl, cl = np.sin(lat), np.cos(lat)
    r_m, r_n = radii(lat)
    # Earth rate and transport rate in NED
    wie0, wie2 = earth_rate * cl, -earth_rate * sl
    wen0, wen1, wen2 = transport_rate(lat, h, vn, ve)
    z0, z1, z2 = (wie0 + wen0) * dt, wen1 * dt, (wie2 + wen2) * dt

    # Velocity: body increment with rotation and sculling compensation, projected with the
    # attitude at the start of the interval and the nav-frame rotation to mid-interval.
    r0, r1, r2 = _cross(a0, a1, a2, u0, u1, u2)
    b0, b1, b2 = u0 + 0.5 * r0, u1 + 0.5 * r1, u2 + 0.5 * r2
    if two_sample:
        s0, s1, s2 = _cross(dtheta_prev[0], dtheta_prev[1], dtheta_prev[2], u0, u1, u2)
        t0, t1, t2 = _cross(dvel_prev[0], dvel_prev[1], dvel_prev[2], a0, a1, a2)
        b0 += (s0 + t0) / 12.0
        b1 += (s1 + t1) / 12.0
        b2 += (s2 + t2) / 12.0
    n0, n1, n2 = _qrot(q0, q1, q2, q3, b0, b1, b2)
    c0, c1, c2 = _cross(z0, z1, z2, n0, n1, n2)
    n0, n1, n2 = n0 - 0.5 * c0, n1 - 0.5 * c1, n2 - 0.5 * c2
    g = gravity(lat, h)
    k0, k1, k2 = _cross(2.0 * wie0 + wen0, wen1, 2.0 * wie2 + wen2, vn, ve, vd)
    vn_new = vn + n0 - k0 * dt
    ve_new = ve + n1 - k1 * dt
    vd_new = vd + n2 + (g - k2) * dt

    # Position: trapezoidal in velocity, radii at mid-interval.
    h_new = h - 0.5 * (vd + vd_new) * dt
    h_mid = 0.5 * (h + h_new)
    lat_new = lat + 0.5 * (vn + vn_new) / (r_m + h_mid) * dt
    lat_mid = 0.5 * (lat + lat_new)
    r_n_mid = radii(lat_mid)[1]
    lon_new = nav[NAV_LON] + 0.5 * (ve + ve_new) / ((r_n_mid + h_mid) * np.cos(lat_mid)) * dt

    # Attitude: body rotation (with coning), then the nav frame's own rotation.
    p0, p1, p2 = a0, a1, a2
    if two_sample:
        e0, e1, e2 = _cross(dtheta_prev[0], dtheta_prev[1], dtheta_prev[2], a0, a1, a2)
        p0, p1, p2 = p0 + e0 / 12.0, p1 + e1 / 12.0, p2 + e2 / 12.0
    b_0, b_1, b_2, b_3 = _rotvec_quat(p0, p1, p2)
    m0, m1, m2, m3 = _qmul(q0, q1, q2, q3, b_0, b_1, b_2, b_3)
    n_0, n_1, n_2, n_3 = _rotvec_quat(-z0, -z1, -z2)
    m0, m1, m2, m3 = _qmul(n_0, n_1, n_2, n_3, m0, m1, m2, m3)

    nav[NAV_LAT] = lat_new
    nav[NAV_LON] = lon_new
    nav[NAV_H] = h_new
    nav[NAV_VEL] = vn_new
    nav[NAV_VEL + 1] = ve_new
    nav[NAV_VEL + 2] = vd_new
    nav[NAV_QUAT], nav[NAV_QUAT + 1], nav[NAV_QUAT + 2], nav[NAV_QUAT + 3] = unit_quat(
        m0, m1, m2, m3)


@njit(cache=True)
def integrate(nav0, dtheta, dvel, dt, two_sample=True, earth_rate=OMEGA_IE):
    """Pure inertial navigation from ``nav0`` through all increments; returns (N+1, NAV_SIZE).

    Row 0 is ``nav0``; row k is the state at the end of increment k-1. No sensor errors are
    removed; this is for tests and for dead reckoning.

    Time reversal: the mechanization equations keep their form when time runs backwards if
    the velocity, the gyro increments and the Earth rate change sign while the accelerometer
    increments and the attitude stay as they are. So integrating the reversed increments
    ``(-dtheta[::-1], dvel[::-1], dt[::-1])`` from the final state with its velocity negated and
    ``earth_rate=-OMEGA_IE`` runs the trajectory back to its start.
    """
    n = dtheta.shape[0]
    out = np.empty((n + 1, nav0.shape[0]))
    nav = nav0.copy()
    out[0] = nav
    zero = np.zeros(3)
    for k in range(n):
        if k == 0:
            strapdown_step(nav, dtheta[k], dvel[k], zero, zero, dt[k], two_sample, earth_rate)
        else:
            strapdown_step(nav, dtheta[k], dvel[k], dtheta[k - 1], dvel[k - 1], dt[k],
                           two_sample, earth_rate)
        out[k + 1] = nav
    return out
