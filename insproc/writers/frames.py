"""Frame conversions at the output edge: insproc's NED / FRD to the ENU / FLU that map and 3D
viewers (Foxglove, ROS REP 103) expect. Vectorized over epochs."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..nav.attitude import rotation_from_euler
from ..nav.earth import lla_to_ned

#: swaps north/east and flips down to up; its own inverse
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: forward-right-down to forward-left-up; its own inverse
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def cov_ned_to_enu(cov_ned: np.ndarray) -> np.ndarray:
    """(N, 3, 3) covariance in NED to ENU (m^2)."""
    return NED_TO_ENU @ cov_ned @ NED_TO_ENU.T


def local_enu(lla: np.ndarray, origin_lla: np.ndarray) -> np.ndarray:
    """(N, 3) east, north, up metres of ``lla`` relative to ``origin_lla``."""
    return lla_to_ned(lla, origin_lla) @ NED_TO_ENU.T


def body_flu_to_enu(euler: np.ndarray) -> Rotation:
    """Rotation taking body FLU vectors into ENU, from roll, pitch, yaw (rad; body FRD in NED)."""
    r_ned_frd = rotation_from_euler(euler).as_matrix()
    return Rotation.from_matrix(NED_TO_ENU @ r_ned_frd @ FRD_TO_FLU)


def quat_xyzw_flu_enu(euler: np.ndarray) -> np.ndarray:
    """(N, 4) quaternion x, y, z, w (the order of Foxglove and ROS) of body FLU in ENU."""
    return body_flu_to_enu(euler).as_quat()


def stamp(time_s: np.ndarray, offset_ns: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integer seconds, nanoseconds and total nanoseconds of times in seconds plus
    ``offset_ns`` (the log clock's offset to Unix time, :mod:`.timebase`), clamped at 0,
    because MCAP log times are unsigned."""
    ns = np.round(np.asarray(time_s, dtype=float) * 1e9).astype(np.int64) + int(offset_ns)
    ns = np.maximum(ns, 0)
    return ns // 1_000_000_000, ns % 1_000_000_000, ns
