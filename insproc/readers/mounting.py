"""IMU mounting checks: where gravity appears in the sensor frame, and the rotation that fixes it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..log import ImuData
from ..nav.attitude import euler_from_rotation

#: tilt (deg) between median specific force and body up beyond which we call the mounting rotated
ROTATED_MOUNT_TILT_DEG = 45.0
_AXIS_NAMES = ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]


def _finite_accel(imu: ImuData) -> np.ndarray:
    """Mask of the samples whose specific force is finite on every axis, an axis at a time
    (a long log's rates are never all in memory)."""
    finite = np.ones(len(imu), dtype=bool)
    for k in range(3):
        finite &= np.isfinite(imu.rate_column("accel", k))
    return finite


def gravity_axis(imu: ImuData, native_signs=(1.0, 1.0, 1.0)) -> tuple[str, np.ndarray, float]:
    """Sensor axis that points up on average, the median specific force (m/s^2, IMU frame) and
    the angle (deg) between it and -Z, where a level FRD IMU sees specific force at rest.
    The axis is named in the sensor's native frame, whose axes are ``native_signs`` times ours
    (``(1, -1, -1)`` for a ROS FLU sensor).

    The median over the whole log is used: vehicles spend most of their time near level, so the
    typical specific force is close to the gravity reaction even when moving.
    """
    finite = _finite_accel(imu)
    # median: corrupt samples (huge values) must not decide the axis
    f = imu.median_specific_force(finite) if finite.any() else np.zeros(3)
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


#: a rotation hint is strong enough for ``solve`` to take it (see :func:`rotation_hint`) when the
#: typical specific force is this far (deg) from body -Z ...
STRONG_HINT_TILT_DEG = 60.0
#: ... its magnitude within this fraction of standard gravity ...
STRONG_HINT_GRAVITY_TOLERANCE = 0.1
#: ... and at least this share of the 1 s means of the specific force lie within
#: :data:`STRONG_HINT_SPREAD_DEG` of its direction
STRONG_HINT_SHARE = 0.9
STRONG_HINT_SPREAD_DEG = 20.0
_G0 = 9.80665
#: the specific force at rest (unit, sensor axes in FRD) of each axis-aligned mounting, and the
#: ``--imu-rotation`` (roll, pitch, yaw deg) that brings it onto body -Z; the heading of the
#: mounting is not shown by gravity and taken as zero
_AXIS_MOUNTINGS = (((0.0, -1.0, 0.0), (90.0, 0.0, 0.0)), ((0.0, 1.0, 0.0), (-90.0, 0.0, 0.0)),
                   ((1.0, 0.0, 0.0), (0.0, 90.0, 0.0)), ((-1.0, 0.0, 0.0), (0.0, -90.0, 0.0)),
                   ((0.0, 0.0, 1.0), (180.0, 0.0, 0.0)))
#: the typical specific force counts as on a sensor axis within this angle, deg
AXIS_ALIGNED_DEG = 10.0


def rotation_hint(imu: ImuData) -> dict | None:
    """The ``--imu-rotation`` (roll, pitch, yaw deg) that brings gravity onto body -Z, with the
    evidence for it, or ``None`` when the IMU looks level (or there is nothing to judge by).

    ``strong`` is True when the evidence leaves no reasonable doubt that the sensor is mounted
    rotated by a multiple of 90 deg: the typical specific force is at least
    :data:`STRONG_HINT_TILT_DEG` off body -Z, has the magnitude of gravity (so the units are
    right and it is gravity, not motion), holds its direction through the log (1 s means), and
    the rotation is axis-aligned. Vehicles are near level most of the time; a vehicle that
    really flies or drives tilted that far that long is not a log insproc must guess about."""
    if len(imu) < 10:
        return None
    axis, f, tilt = gravity_axis(imu)
    norm = float(np.linalg.norm(f))
    if tilt < ROTATED_MOUNT_TILT_DEG or not 2.0 < norm < 50.0:
        return None
    unit_f = f / norm
    rpy, axis_aligned = rotation_to_level(f), False
    for up, mount in _AXIS_MOUNTINGS:
        if np.degrees(np.arccos(np.clip(unit_f @ np.array(up), -1.0, 1.0))) <= AXIS_ALIGNED_DEG:
            rpy, axis_aligned = mount, True
    t = imu.time_s
    finite = _finite_accel(imu) & np.isfinite(t)
    share = 0.0
    if finite.sum() >= 10:
        # 1 s means: vibration and short manoeuvres average out, long tilts do not
        block = np.floor((t[finite] - t[finite][0]) / 1.0).astype(np.int64)
        counts = np.bincount(block)
        sums = np.column_stack([np.bincount(block, imu.rate_column("accel", i)[finite])
                                for i in range(3)])
        means = sums[counts > 0] / counts[counts > 0, None]
        unit = means / np.maximum(np.linalg.norm(means, axis=1, keepdims=True), 1e-9)
        cosang = unit @ (f / norm)
        share = float(np.mean(cosang >= np.cos(np.radians(STRONG_HINT_SPREAD_DEG))))
    strong = bool(tilt >= STRONG_HINT_TILT_DEG
                  and abs(norm - _G0) <= STRONG_HINT_GRAVITY_TOLERANCE * _G0
                  and share >= STRONG_HINT_SHARE and axis_aligned)
    return {"rpy_deg": [float(a) for a in rpy], "gravity_axis_frd": axis,
            "tilt_deg": tilt, "specific_force_m_s2": float(norm),
            "share_within_spread": share, "axis_aligned": axis_aligned, "strong": strong,
            "evidence": (f"median specific force {np.round(f, 2).tolist()} m/s^2 (FRD), "
                         f"{tilt:.0f} deg from body -Z, |f| {norm:.2f} m/s^2; "
                         f"{100 * share:.0f} % of its 1 s means within "
                         f"{STRONG_HINT_SPREAD_DEG:g} deg of that direction")}
