"""Attitude algebra.

Quaternions are scalar-first ``[w, x, y, z]`` and rotate body (FRD) vectors into the navigation
frame (NED): ``v_n = C(q) v_b``. Euler angles are ZYX: yaw about D, then pitch about the new
right axis, then roll about forward; arrays of Euler angles are ordered ``(roll, pitch, yaw)``.

The conversions at the edges use :mod:`scipy.spatial.transform`; the small compiled helpers are
for the numba kernels, which cannot call scipy.
"""

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation


def rotation_from_euler(euler):
    """scipy Rotation (body to NED) from (..., 3) roll, pitch, yaw in radians."""
    euler = np.asarray(euler, dtype=float)
    return Rotation.from_euler("ZYX", euler[..., ::-1])


def euler_from_rotation(rot):
    """(..., 3) roll, pitch, yaw in radians from a scipy Rotation (body to NED); yaw in (-pi, pi]."""
    return rot.as_euler("ZYX")[..., ::-1]


def quat_from_euler(euler):
    """Scalar-first quaternion(s) (body to NED) from roll, pitch, yaw in radians."""
    return quat_from_rotation(rotation_from_euler(euler))


def euler_from_quat(q):
    """Roll, pitch, yaw (rad) from scalar-first quaternion(s)."""
    return euler_from_rotation(rotation_from_quat(q))


def quat_from_rotation(rot):
    """Scalar-first quaternion(s) from a scipy Rotation."""
    return np.roll(rot.as_quat(), 1, axis=-1)


def rotation_from_quat(q):
    """scipy Rotation from scalar-first quaternion(s)."""
    return Rotation.from_quat(np.roll(np.asarray(q, dtype=float), -1, axis=-1))


def wrap_angle(a):
    """Wrap angles (rad) to (-pi, pi]."""
    return -((-np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi)


@njit(cache=True)
def skew(v):
    """Cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# Scalar forms for the per-sample kernels: tuples in, tuples out, nothing allocated.

@njit(cache=True, inline="always")
def cross3(a0, a1, a2, b0, b1, b2):
    """Cross product of two vectors given as scalars, as a tuple (no allocation)."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, inline="always")
def rotvec_quat(x, y, z):
    """Quaternion of a rotation vector as a tuple (series form for tiny angles)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        s = 0.5 - a2 / 48.0
        c = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    else:
        a = np.sqrt(a2)
        s = np.sin(0.5 * a) / a
        c = np.cos(0.5 * a)
    return c, s * x, s * y, s * z


@njit(cache=True, inline="always")
def quat_product(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product of scalar-first quaternions given as scalars, as a tuple."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True, inline="always")
def quat_rotate(w, x, y, z, v0, v1, v2):
    """Rotate vector v by unit quaternion (w, x, y, z): C(q) v."""
    # v + 2w (u x v) + 2 u x (u x v), u = (x, y, z)
    t0, t1, t2 = cross3(x, y, z, v0, v1, v2)
    t0, t1, t2 = 2.0 * t0, 2.0 * t1, 2.0 * t2
    c0, c1, c2 = cross3(x, y, z, t0, t1, t2)
    return v0 + w * t0 + c0, v1 + w * t1 + c1, v2 + w * t2 + c2


@njit(cache=True)
def quat_multiply(p, q):
    """Hamilton product ``p * q`` of scalar-first quaternions."""
    return np.array(quat_product(p[0], p[1], p[2], p[3], q[0], q[1], q[2], q[3]))


@njit(cache=True)
def quat_from_rotvec(v):
    """Quaternion of the rotation vector ``v`` (rad), accurate for tiny angles too."""
    return np.array(rotvec_quat(v[0], v[1], v[2]))


@njit(cache=True)
def quat_to_dcm(q):
    """Direction cosine matrix of a unit scalar-first quaternion (body to navigation)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ])


@njit(cache=True, inline="always")
def unit_quat(w, x, y, z):
    """``(w, x, y, z)`` scaled to a unit quaternion with non-negative scalar part (``q`` and
    ``-q`` are one rotation: the sign keeps stored attitudes continuous). The one place the
    kernels normalise a quaternion: strapdown, error feedback and the yaw bank."""
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return w / n, x / n, y / n, z / n


@njit(cache=True)
def quat_normalize(q):
    """Unit quaternion with non-negative scalar part (:func:`unit_quat` of an array)."""
    return np.array(unit_quat(q[0], q[1], q[2], q[3]))
