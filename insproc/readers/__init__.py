"""Readers: one module per file format, each returning a :class:`insproc.log.Log`.

:func:`read_log` is the one entry point: it detects the format by content, dispatches, then
applies the options every format shares (IMU mounting rotation) and the sanity checks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import LogFormatError
from ..log import Log


@dataclass
class ReadOptions:
    """Choices a user can make about how a log is read."""

    imu: int | None = None  #: which IMU instance (0-based); None picks the best
    imu_topic: str | None = None  #: MCAP/ULog topic of the IMU stream
    gnss_topic: str | None = None
    mag_topic: str | None = None
    baro_topic: str | None = None
    odometry_topic: str | None = None
    #: roll, pitch, yaw (deg) of the IMU sensor frame relative to the body FRD frame;
    #: samples are rotated into the body frame after reading
    imu_rotation_deg: tuple[float, float, float] | None = None
    #: unit the log's accelerometer really stores ("g", "mg", "m/s^2"); None trusts the reader
    accel_unit: str | None = None
    #: unit the log's gyro really stores ("deg/s", "rad/s"); None trusts the reader
    gyro_unit: str | None = None


def read_log(path: str | Path, options: ReadOptions | None = None) -> Log:
    """Read any supported log, detected by content, into insproc's frames and units."""
    from . import detect
    from .files import require_regular_file, special_kind

    options = options or ReadOptions()
    path = Path(path)
    if not path.exists():
        raise LogFormatError(f"{path}: no such file or folder")
    require_regular_file(path, "log", folder_ok=True)
    if path.is_dir():
        for member in path.glob("*.csv"):
            if special_kind(member):
                require_regular_file(member, "log file")
    try:
        fmt = detect.detect_format(path)
        reader = detect.reader_for(fmt)
        log = reader(path, options)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot be read ({exc.strerror or exc}); check the file "
                             "and its permissions") from None
    from .gps_time import derive_utc_offset

    derive_utc_offset(log)
    if options.imu_rotation_deg is not None:
        apply_imu_rotation(log, options.imu_rotation_deg)
    elif log.imu is not None:
        from .mounting import rotation_hint

        # the reader reports (and leaves the samples alone); solve may take a strong hint
        # (insproc.log_hints)
        hint = rotation_hint(log.imu)
        if hint is not None:
            log.metadata["imu_rotation_hint"] = hint
    from ..sanity import apply_imu_units, check_log, drop_bad_records

    if options.accel_unit is not None or options.gyro_unit is not None:
        apply_imu_units(log, options.accel_unit, options.gyro_unit)
    drop_bad_records(log)
    check_log(log)
    return log


def apply_imu_rotation(log: Log, rpy_deg) -> None:
    """Rotate every IMU stream from the sensor frame into the body frame.

    ``rpy_deg`` is the attitude of the sensor frame relative to body FRD as ZYX Euler angles
    (roll, pitch, yaw in degrees): ``v_body = C(rpy) v_sensor``.
    """
    import numpy as np

    from ..nav.attitude import rotation_from_euler

    c = rotation_from_euler(np.radians(np.asarray(rpy_deg, dtype=float))).as_matrix()
    for imu in [log.imu, *log.other_imus]:
        if imu is not None:
            imu.gyro = imu.gyro @ c.T
            imu.accel = imu.accel @ c.T
    if log.mag is not None:
        log.mag.field_t = log.mag.field_t @ c.T
    log.assumptions.append(
        "IMU samples rotated into the body frame by roll/pitch/yaw = "
        f"{tuple(float(x) for x in rpy_deg)} deg (--imu-rotation)")
