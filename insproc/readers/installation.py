"""What an autopilot's parameters say about the sensor installation: where the GNSS antenna
sits relative to the IMU, and what GNSS delay the onboard estimator assumes.

Both ArduPilot (``GPS_POS1_X/Y/Z``, ``INS_POS1_X/Y/Z``) and PX4 (``EKF2_GPS_POS_X/Y/Z``,
``EKF2_IMU_POS_X/Y/Z``) give these positions in the body frame, forward-right-down, metres,
from the vehicle's reference point; the antenna's lever arm from the IMU is the difference.
Delays are in milliseconds in the parameters and returned in seconds.
"""

from __future__ import annotations

import numpy as np

from ..log import Log

#: (antenna position, IMU position) parameter name stems per autopilot
_LEVER_PARAMS = {"ArduPilot": ("GPS_POS1_", "INS_POS1_"), "PX4": ("EKF2_GPS_POS_", "EKF2_IMU_POS_")}
#: parameters that hold a GNSS delay assumed by the onboard estimator, ms
_DELAY_PARAMS = {"ArduPilot": ("GPS_DELAY_MS", "EK3_GPS_DELAY", "EK2_GPS_DELAY", "EKF_POS_DELAY"),
                 "PX4": ("EKF2_GPS_DELAY",)}


def apply_installation_parameters(log: Log, params: dict, autopilot: str) -> None:
    """Set ``log.antenna_lever_arm_m`` and ``log.metadata["onboard_gnss_delay_s"]`` from the
    autopilot's parameters when they are there, and record what was read."""
    antenna, imu = _LEVER_PARAMS[autopilot]
    names = [antenna + a for a in "XYZ"]
    if all(n in params for n in names):
        lever = np.array([float(params[n]) - float(params.get(imu + a, 0.0)) for n, a in
                          zip(names, "XYZ")])
        log.antenna_lever_arm_m = lever
        log.assumptions.append(
            f"GNSS antenna lever arm from the IMU, body FRD: ({lever[0]:.3f}, {lever[1]:.3f}, "
            f"{lever[2]:.3f}) m, from the parameters {antenna}X/Y/Z minus {imu}X/Y/Z; solve "
            "uses it unless --lever-arm (or [gnss] lever_arm_m) says otherwise")
    delays = {n: float(params[n]) * 1e-3 for n in _DELAY_PARAMS[autopilot]
              if n in params and float(params[n]) > 0}
    if delays:
        log.metadata["onboard_gnss_delay_s"] = delays
