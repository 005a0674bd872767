"""What ``solve`` takes from the log itself when the user said nothing: a rotated IMU mounting
(the reader's hint, :func:`insproc.readers.mounting.rotation_hint`) and the vehicle profile.

Each is taken only when the evidence is strong, and always said in a warning that names what
was assumed and the option that overrides it; weak evidence stays a warning only.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from .config import VEHICLE_PROFILES, Config
from .log import Log

#: a log with wheel odometry is a wheeled ground vehicle; below this typical (95th percentile)
#: GNSS ground speed, m/s, it is a (skid-steered) rover, above it a car
ROVER_MAX_SPEED_M_S = 4.0
#: fewest odometry samples that count as a wheel odometry stream
MIN_ODOMETRY_SAMPLES = 50


def take_log_hints(log: Log, config: Config) -> tuple[Log, Config, dict]:
    """The log and configuration with what the log shows taken (:func:`take_rotation_hint`,
    :func:`take_vehicle_hint`), and the report for ``stats.log_hints`` (empty when the log
    shows nothing). The warnings saying what was assumed are appended to the log's (a new
    Log when anything was taken: the caller's is not touched)."""
    report = {}
    log, rotation = take_rotation_hint(log)
    if rotation is not None:
        report["imu_rotation"] = rotation
    vehicle_warnings: list[str] = []
    config, vehicle = take_vehicle_hint(log, config, vehicle_warnings)
    if vehicle is not None:
        report["vehicle"] = vehicle
        if rotation is None or not rotation["applied"]:
            log = copy.copy(log)
        log.warnings = list(log.warnings) + vehicle_warnings
    return log, config, report


def take_rotation_hint(log: Log) -> tuple[Log, dict | None]:
    """The log with its IMU streams turned by the reader's rotation hint when that hint is strong
    (a new Log: the caller's is not touched), and the hint (None when the log has none). The
    reader's own "use --imu-rotation" warnings are replaced by one saying what was assumed."""
    hint = log.metadata.get("imu_rotation_hint")
    if not hint:
        return log, None
    hint = dict(hint)
    hint["applied"] = False
    if not hint.get("strong"):
        return log, hint
    from .readers import apply_imu_rotation

    rpy = hint["rpy_deg"]
    new = copy.copy(log)
    new.imu = copy.copy(log.imu)
    new.other_imus = [copy.copy(i) for i in log.other_imus]
    new.mag = copy.copy(log.mag)
    new.assumptions = list(log.assumptions)
    new.metadata = {k: v for k, v in log.metadata.items() if k != "imu_rotation_hint"}
    apply_imu_rotation(new, rpy)
    hint["applied"] = True
    # the readers' and the sanity check's advice to rotate is now done
    new.warnings = [w for w in log.warnings if not ("gravity" in w and "--imu-rotation" in w)]
    new.warnings.append(
        f"the IMU is mounted rotated ({hint['evidence']}): assumed --imu-rotation "
        f"{rpy[0]:g},{rpy[1]:g},{rpy[2]:g} (roll,pitch,yaw deg) and applied it; give "
        "--imu-rotation R,P,Y yourself to override (0,0,0 keeps the sensor axes)")
    return new, hint


def vehicle_hint(log: Log) -> dict | None:
    """The vehicle profile the log shows, with the evidence, or None: a log with wheel
    odometry is a wheeled ground vehicle (a rover below :data:`ROVER_MAX_SPEED_M_S` typical
    GNSS speed, a car above)."""
    odo = log.odometry
    if odo is None or len(odo) < MIN_ODOMETRY_SAMPLES or log.gnss is None:
        return None
    gnss = log.gnss
    speed = None
    if gnss.vel_ned is not None:
        v = np.hypot(gnss.vel_ned[:, 0], gnss.vel_ned[:, 1])
        v = v[np.isfinite(v)]
        if len(v):
            speed = float(np.percentile(v, 95))
    if speed is None:
        odo_speed = np.linalg.norm(odo.vel_body, axis=1)
        odo_speed = odo_speed[np.isfinite(odo_speed)]
        if not len(odo_speed):
            return None
        speed = float(np.percentile(odo_speed, 95))
    vehicle = "rover" if speed < ROVER_MAX_SPEED_M_S else "car"
    return {"vehicle": vehicle,
            "evidence": f"wheel odometry ({odo.name}, {len(odo)} samples), 95th percentile "
                        f"ground speed {speed:.1f} m/s"}


def take_vehicle_hint(log: Log, config: Config, warnings: list[str]) -> tuple[Config, dict | None]:
    """The configuration with the vehicle profile the log shows (:func:`vehicle_hint`) when
    the user named none (``config.vehicle_auto``), and the hint taken (None otherwise)."""
    if not config.vehicle_auto:
        return config, None
    hint = vehicle_hint(log)
    config = dataclasses.replace(config, vehicle_auto=False)
    if hint is None or hint["vehicle"] == config.aiding.vehicle:
        return config, None
    # the profile's keys only: options given on the command line (lever arms, mounting) stay
    config = dataclasses.replace(config, aiding=dataclasses.replace(
        config.aiding, vehicle=hint["vehicle"], **VEHICLE_PROFILES[hint["vehicle"]]))
    warnings.append(f"vehicle profile '{hint['vehicle']}' assumed from the log "
                    f"({hint['evidence']}); --vehicle NAME overrides it (generic: no vehicle "
                    "constraints)")
    return config, hint
