"""WGS84 Earth model: radii of curvature, normal gravity, Earth and transport rates, ECEF/NED.

Latitude and longitude in radians, ellipsoidal height in metres, velocities NED in m/s.
Functions are compiled with numba so the strapdown kernels can call them; they accept numpy
scalars or arrays alike.
"""

import numpy as np
from numba import njit

A = 6378137.0  #: semi-major axis, m
F = 1.0 / 298.257223563  #: flattening
B = A * (1.0 - F)  #: semi-minor axis, m
E2 = F * (2.0 - F)  #: first eccentricity squared
OMEGA_IE = 7.292115e-5  #: Earth rotation rate, rad/s
GM = 3.986004418e14  #: gravitational constant times Earth mass, m^3/s^2

# Somigliana closed form of normal gravity on the ellipsoid and its free-air height terms
# (NIMA TR8350.2, eq. 4-1 and 4-3).
GAMMA_E = 9.7803253359  #: normal gravity at the equator, m/s^2
SOMIGLIANA_K = 0.00193185265241
M_RATIO = OMEGA_IE**2 * A**2 * B / GM


@njit(cache=True)
def radii(lat):
    """Meridian radius R_M and prime-vertical radius R_N (m) at geodetic latitude ``lat`` (rad)."""
    s2 = np.sin(lat) ** 2
    w = 1.0 - E2 * s2
    r_n = A / np.sqrt(w)
    r_m = A * (1.0 - E2) / (w * np.sqrt(w))
    return r_m, r_n


@njit(cache=True)
def gravity(lat, h):
    """Normal gravity magnitude (m/s^2, acting along +D) at latitude ``lat`` (rad), height ``h`` (m)."""
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h + 3.0 * h * h / (A * A))


@njit(cache=True)
def earth_rate_ned(lat, earth_rate=OMEGA_IE):
    """Earth rotation rate in the NED frame, rad/s, shape (3,).

    ``earth_rate`` (rad/s) is the rotation rate of the Earth about its axis: the filter takes
    it as a run parameter, so that a time-reversed pass can run in a world spinning the other
    way (``-OMEGA_IE``)."""
    return np.array([earth_rate * np.cos(lat), 0.0, -earth_rate * np.sin(lat)])


@njit(cache=True)
def transport_rate(lat, h, vn, ve):
    """Rotation rate of NED relative to the Earth caused by moving over it (rad/s), as the
    three NED components (scalars: the strapdown step allocates nothing per sample)."""
    r_m, r_n = radii(lat)
    return ve / (r_n + h), -vn / (r_m + h), -ve * np.tan(lat) / (r_n + h)


@njit(cache=True)
def transport_rate_ned(lat, h, vn, ve):
    """Rotation rate of NED relative to the Earth caused by moving over it, rad/s, shape (3,)."""
    w0, w1, w2 = transport_rate(lat, h, vn, ve)
    return np.array([w0, w1, w2])


def lla_to_ecef(lla):
    """Geodetic (lat rad, lon rad, h m), shape (..., 3), to ECEF metres."""
    lla = np.asarray(lla, dtype=float)
    lat, lon, h = lla[..., 0], lla[..., 1], lla[..., 2]
    _, r_n = radii(lat)
    x = (r_n + h) * np.cos(lat) * np.cos(lon)
    y = (r_n + h) * np.cos(lat) * np.sin(lon)
    z = (r_n * (1.0 - E2) + h) * np.sin(lat)
    return np.stack([x, y, z], axis=-1)


def ecef_to_lla(ecef):
    """ECEF metres, shape (..., 3), to geodetic (lat rad, lon rad, h m) by Bowring's iteration."""
    ecef = np.asarray(ecef, dtype=float)
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - E2))
    for _ in range(5):
        _, r_n = radii(lat)
        h = p / np.cos(lat) - r_n
        lat = np.arctan2(z, p * (1.0 - E2 * r_n / (r_n + h)))
    _, r_n = radii(lat)
    h = p / np.cos(lat) - r_n
    return np.stack([lat, lon, h], axis=-1)


def ecef_to_ned_matrix(lat, lon):
    """Rotation matrix taking ECEF vectors into the NED frame at (lat, lon) in radians."""
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def lla_to_ned(lla, lla_ref):
    """Positions ``lla`` (..., 3) as NED metres relative to the single point ``lla_ref`` (3,)."""
    d = lla_to_ecef(lla) - lla_to_ecef(lla_ref)
    return d @ ecef_to_ned_matrix(lla_ref[0], lla_ref[1]).T


def ned_to_lla(ned, lla_ref):
    """NED metres (..., 3) relative to ``lla_ref`` (3,) back to geodetic coordinates."""
    ecef = lla_to_ecef(lla_ref) + np.asarray(ned) @ ecef_to_ned_matrix(lla_ref[0], lla_ref[1])
    return ecef_to_lla(ecef)


def lla_difference_ned(lla_a, lla_b):
    """Small differences ``a - b`` of geodetic positions as NED metres (local radii at ``b``).

    Exact to well below a millimetre for separations of a few kilometres; used for residuals
    between nearby points (estimate vs measurement, estimate vs truth).
    """
    lla_a = np.asarray(lla_a, dtype=float)
    lla_b = np.asarray(lla_b, dtype=float)
    r_m, r_n = radii(lla_b[..., 0])
    h = lla_b[..., 2]
    dn = (lla_a[..., 0] - lla_b[..., 0]) * (r_m + h)
    dlon = np.angle(np.exp(1j * (lla_a[..., 1] - lla_b[..., 1])))
    de = dlon * (r_n + h) * np.cos(lla_b[..., 0])
    dd = -(lla_a[..., 2] - lla_b[..., 2])
    return np.stack([dn, de, dd], axis=-1)
