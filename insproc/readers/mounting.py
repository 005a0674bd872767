"""IMU mounting checks: where gravity appears in the sensor frame, and the rotation that fixes it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..log import ImuData
from ..nav.attitude import euler_from_rotation

#: tilt (deg) between median specific force and body up beyond which we call the mounting rotated
ROTATED_MOUNT_TILT_DEG = 45.0
_AXIS_NAMES = ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]


def gravity_axis(imu: ImuData, native_signs=(1.0, 1.0, 1.0)) -> tuple[str, np.ndarray, float]:
    """Sensor axis that points up on average, the median specific force (m/s^2, IMU frame) and
    the angle (deg) between it and -Z, where a level FRD IMU sees specific force at rest.
    The axis is named in the sensor's native frame, whose axes are ``native_signs`` times ours
    (``(1, -1, -1)`` for a ROS FLU sensor).

    The median over the whole log is used: vehicles spend most of their time near level, so the
    typical specific force is close to the gravity reaction even when moving.
    """
    _, accel = imu.rates()
    finite = np.all(np.isfinite(accel), axis=1)
    # median: corrupt samples (huge values) must not decide the axis
    f = np.median(accel[finite], axis=0) if finite.any() else np.zeros(3)
    unit = f / max(np.linalg.norm(f), 1e-9)
    # specific force at rest points *up*; in FRD up is -Z
    candidates = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    axis = _AXIS_NAMES[int(np.argmax(candidates @ (unit * np.asarray(native_signs))))]
    tilt = float(np.degrees(np.arccos(np.clip(-unit[2], -1.0, 1.0))))
    return axis, f, tilt


def rotation_to_level(mean_specific_force: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (deg) of the sensor frame relative to body FRD (the ``--imu-rotation``
    value) that turns ``mean_specific_force`` into body ``-Z``; angles within 3 deg of a multiple
    of 90 are snapped to it, since mountings are usually axis-aligned."""
    unit = mean_specific_force / np.linalg.norm(mean_specific_force)
    rot, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [unit])
    rpy = np.degrees(euler_from_rotation(rot))
    snapped = 90.0 * np.round(rpy / 90.0)
    rpy = np.where(np.abs(rpy - snapped) < 3.0, snapped, np.round(rpy, 1))
    return tuple(float(a) + 0.0 for a in rpy)


def check_gravity_axis(imu: ImuData, native_frame: str = "FRD",
                       native_signs=(1.0, 1.0, 1.0)) -> str | None:
    """A warning line when gravity is not near body -Z, naming the ``--imu-rotation`` that fixes
    it; ``None`` when the mounting looks level. The axis is named in the sensor's own frame
    (``native_frame``, see :func:`gravity_axis`)."""
    if len(imu) < 10:
        return None
    axis, f, tilt = gravity_axis(imu, native_signs)
    if tilt < ROTATED_MOUNT_TILT_DEG or not 2.0 < np.linalg.norm(f) < 50.0:
        return None  # level, or no gravity-like signal to judge by
    rpy = rotation_to_level(f)
    return (f"{imu.name}: gravity is on the {axis} axis of the sensor frame ({native_frame}; "
            f"median specific force in FRD {np.round(f, 2).tolist()} m/s^2, {tilt:.0f} deg from "
            "level); "
            f"the IMU is mounted rotated: use --imu-rotation {rpy[0]:g},{rpy[1]:g},{rpy[2]:g} "
            "(roll,pitch,yaw deg; heading of the mounting is not determined by gravity)")
