"""PX4-ECL replay CSV: the long format read by PX4-ECL's ``SensorSimulator::loadSensorDataFromFile``.

No header; each row is ``timestamp_us, sensor, values...`` with, per sensor (from that loader):

* ``imu``: accel x, y, z (m/s^2), gyro x, y, z (rad/s): rates, body FRD (at rest accel z ~ -g);
* ``mag``: field x, y, z, gauss, body FRD;
* ``baro``: altitude, m;
* ``gps``: altitude (mm, MSL), two int32 1e-7 deg coordinates, vN, vE, vD (m/s). The loader names
  them latitude then longitude, but recorded files (``iris_gps.csv``) hold longitude first; the
  order is decided from the data (see :func:`_lat_lon_columns`);
* ``airspeed``: true airspeed (m/s), EAS to TAS ratio; ``range``: distance, quality;
  ``flow``: flow x, y, gyro x, y, z, quality; ``vio``: unused by the loader. These are counted
  and not used;
* ``landed``: 1 on the ground, 0 in the air.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData
from ..nav.earth import A
from .clean import clean_time

SENSORS = {"imu", "mag", "baro", "gps", "airspeed", "range", "flow", "vio", "landed"}
UNUSED = ("airspeed", "range", "flow", "vio")
MAX_VALUES = 10  # the loader refuses rows with more values
GAUSS_TO_TESLA = 1e-4
#: GPS quality the ECL sensor simulator uses when a file gives none (gps.cpp defaults)
ECL_GPS_EPH_M, ECL_GPS_EPV_M, ECL_GPS_SACC_M_S = 0.5, 0.8, 0.2


def read_px4_ecl_csv(path: Path, options=None) -> Log:
    """Read a PX4-ECL replay CSV (see the module docstring) into insproc's frames and units."""
    names = ["t_us", "sensor"] + [f"v{i}" for i in range(MAX_VALUES)]
    try:
        df = pd.read_csv(path, header=None, names=names, skipinitialspace=True,
                         dtype={"sensor": str}, on_bad_lines="skip")
    except pd.errors.EmptyDataError:
        raise LogFormatError(f"{path}: file is empty") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise LogFormatError(f"{path}: not a readable PX4-ECL CSV "
                             f"({str(exc).splitlines()[0]})") from None
    log = Log(source=str(path), format="PX4-ECL replay CSV")
    raw = path.read_bytes()
    lines = raw.count(b"\n") + (0 if raw.endswith(b"\n") else 1) - raw.count(b"\n\n")
    log.note_dropped(f"rows with more than {MAX_VALUES} values", lines - len(df))
    df["sensor"] = df["sensor"].astype(str).str.strip()
    values = df[names[2:]].apply(pd.to_numeric, errors="coerce").to_numpy(float)
    t = pd.to_numeric(df["t_us"], errors="coerce").to_numpy(float) * 1e-6
    sensor = df["sensor"].to_numpy()
    log.metadata["rows"] = {s: int(n) for s, n in df["sensor"].value_counts().items()}
    unknown = ~np.isin(sensor, list(SENSORS))
    log.note_dropped("rows with an unknown sensor name", int(unknown.sum()))
    log.assumptions.append("PX4-ECL replay CSV: body FRD, IMU rates (m/s^2, rad/s), mag gauss, "
                           "baro altitude m, GPS 1e-7 deg / mm / m/s NED, time us")

    def rows(name: str, n_values: int) -> np.ndarray:
        sel = sensor == name
        block = np.column_stack([t[sel], values[sel, :n_values]])
        bad = ~np.all(np.isfinite(block[:, 1:]), axis=1)
        log.note_dropped(f"{name}: rows with missing values", int(bad.sum()))
        return clean_time(block[~bad], log, f"{path.name} {name}")

    imu = rows("imu", 6)
    if len(imu):
        log.imu = ImuData(imu[:, 0], imu[:, 4:7], imu[:, 1:4], increments=False, name="imu")
    else:
        log.warnings.append("no imu rows in the file: imu=None")
    mag = rows("mag", 3)
    if len(mag):
        log.mag = MagData(mag[:, 0], mag[:, 1:4] * GAUSS_TO_TESLA, calibrated=False, name="mag")
    baro = rows("baro", 1)
    if len(baro):
        log.baro = BaroData(baro[:, 0], baro[:, 1], None, name="baro")
    gps = rows("gps", 6)
    if len(gps):
        log.gnss = _gnss(gps, log)
    else:
        log.warnings.append("no gps rows in the file: gnss=None")
    landed = rows("landed", 1)
    if len(landed):
        log.metadata["landed_intervals"] = _landed_intervals(landed, log.time_span()[1])
    for name in UNUSED:
        if np.any(sensor == name):
            log.warnings.append(f"{int(np.sum(sensor == name))} {name} rows not used "
                                "(no such stream in insproc)")
    return log


def _lat_lon_columns(gps: np.ndarray) -> tuple[int, int, str]:
    """Columns of latitude and longitude among the two coordinate columns (2 and 3), and why.

    The order whose position changes agree better with the integrated NED velocity wins. When the
    vehicle hardly moves, a value outside +-90 deg cannot be a latitude; otherwise we keep the
    order recorded files use (longitude first).
    """
    a, b = np.radians(gps[:, 2] * 1e-7), np.radians(gps[:, 3] * 1e-7)
    dt = np.diff(gps[:, 0])
    v = 0.5 * (gps[1:, 4:6] + gps[:-1, 4:6])  # mean vN, vE over each interval
    path_m = float(np.sum(np.hypot(v[:, 0], v[:, 1]) * dt))
    if path_m > 20.0:
        def misfit(lat, lon):
            dn = np.diff(lat) * A
            de = np.diff(lon) * A * np.cos(lat[1:])
            return float(np.sum((dn - v[:, 0] * dt) ** 2 + (de - v[:, 1] * dt) ** 2))
        lat_first, lon_first = misfit(a, b), misfit(b, a)
        if lat_first < lon_first:
            return 2, 3, f"latitude first: fits the velocity ({path_m:.0f} m travelled)"
        return 3, 2, f"longitude first: fits the velocity ({path_m:.0f} m travelled)"
    if np.any(np.abs(gps[:, 2]) > 90e7):
        return 3, 2, "longitude first: the first coordinate exceeds 90 deg"
    if np.any(np.abs(gps[:, 3]) > 90e7):
        return 2, 3, "latitude first: the second coordinate exceeds 90 deg"
    return 3, 2, "longitude first: as in PX4-ECL's recorded files (vehicle too still to tell)"


def _gnss(gps: np.ndarray, log: Log) -> GnssData:
    lat_col, lon_col, why = _lat_lon_columns(gps)
    log.assumptions.append(f"gps coordinate order: {why}")
    log.assumptions.append("gps altitude (mm above MSL) used as ellipsoidal height (SITL has no "
                           "geoid); the file has no accuracies: PX4-ECL's replay defaults used "
                           f"(eph {ECL_GPS_EPH_M} m, epv {ECL_GPS_EPV_M} m, "
                           f"speed {ECL_GPS_SACC_M_S} m/s, 3D fix)")
    n = len(gps)
    lla = np.column_stack([np.radians(gps[:, lat_col] * 1e-7), np.radians(gps[:, lon_col] * 1e-7),
                           gps[:, 1] * 1e-3])
    return GnssData(gps[:, 0], lla, vel_ned=gps[:, 4:7].copy(),
                    pos_sigma_ned=np.tile([ECL_GPS_EPH_M, ECL_GPS_EPH_M, ECL_GPS_EPV_M], (n, 1)),
                    vel_sigma_ned=np.full((n, 3), ECL_GPS_SACC_M_S),
                    fix_type=np.full(n, 3), name="gnss")


def _landed_intervals(landed: np.ndarray, t_end: float) -> list[tuple[float, float]]:
    """(start, end) seconds of each stretch with the landed flag set; the last one runs to the end
    of the log."""
    on = landed[:, 1] > 0.5
    change = np.flatnonzero(np.diff(on.astype(int))) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(on)]])
    return [(float(landed[s, 0]), float(landed[e, 0]) if e < len(on) else float(t_end))
            for s, e in zip(starts, ends) if on[s]]
