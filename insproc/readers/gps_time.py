"""GPS time helpers shared by the readers: GPS week / time of week to UTC."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np

GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)
SECONDS_PER_WEEK = 604800.0

#: (GPS seconds since the GPS epoch from which it applies, GPS - UTC in seconds)
_LEAP_SECONDS = [
    (datetime(2012, 7, 1, tzinfo=timezone.utc), 16),
    (datetime(2015, 7, 1, tzinfo=timezone.utc), 17),
    (datetime(2017, 1, 1, tzinfo=timezone.utc), 18),
]


def gps_seconds(week, ms_of_week) -> np.ndarray:
    """Seconds since the GPS epoch from GPS week number and milliseconds of week."""
    return np.asarray(week, dtype=float) * SECONDS_PER_WEEK + np.asarray(ms_of_week) * 1e-3


def leap_seconds(utc: datetime) -> int:
    """GPS - UTC in seconds at ``utc`` (table from 2012 on; earlier dates get 15, the value
    from 2009)."""
    leap = 15
    for start, offset in _LEAP_SECONDS:
        if utc >= start:
            leap = offset
    return leap


def gps_to_utc(gps_s: float) -> datetime:
    """UTC time of ``gps_s`` seconds since the GPS epoch."""
    t = GPS_EPOCH + timedelta(seconds=float(gps_s))
    return t - timedelta(seconds=leap_seconds(t - timedelta(seconds=18)))


def unix_to_gps_seconds(unix_s: float) -> float:
    """Seconds since the GPS epoch of a UNIX (UTC) time stamp in seconds."""
    utc = datetime.fromtimestamp(float(unix_s), tz=timezone.utc)
    return float(unix_s) - GPS_EPOCH.timestamp() + leap_seconds(utc)


def log_clock_offset(log_time_s: np.ndarray, gps_s: np.ndarray) -> float | None:
    """Median of ``gps_s - log_time_s`` over finite pairs: add it to a log time to get GPS time.
    ``None`` when there is no pair."""
    d = np.asarray(gps_s) - np.asarray(log_time_s)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if len(d) else None


def gps_to_unix_seconds(gps_s: float) -> float:
    """UNIX (UTC) time stamp in seconds of ``gps_s`` seconds since the GPS epoch."""
    return gps_to_utc(gps_s).timestamp()


#: log time stamps above this are taken as Unix time already (2001-09-09; no boot clock of a
#: vehicle runs for 31 years)
UNIX_TIME_MIN_S = 1e9


def set_utc_offset(log, offset_s: float, source: str) -> None:
    """Record that Unix time (UTC) = log time + ``offset_s`` (``source`` says how it is known)
    in ``log.utc_offset_s`` / ``utc_offset_source``, with ``metadata['start_utc']`` (the first
    time stamp in UTC, ISO 8601; the magnetic model's date) when it is not set yet."""
    log.utc_offset_s = float(offset_s)
    log.utc_offset_source = source
    t0 = log.time_span()[0]
    if "start_utc" not in log.metadata and np.isfinite(t0):
        log.metadata["start_utc"] = datetime.fromtimestamp(
            t0 + offset_s, tz=timezone.utc).isoformat()


def derive_utc_offset(log) -> None:
    """Fill ``log.utc_offset_s`` after a reader, when it did not: from the GPS time offset a
    reader found (``metadata['gps_time_offset_s']``, with the GPS - UTC leap seconds at that
    date), else, when the log's own time stamps are Unix time (ROS stamps, PX4 SITL), zero."""
    if log.utc_offset_s is not None:
        return
    gps_offset = log.metadata.get("gps_time_offset_s")
    t0 = log.time_span()[0]
    if gps_offset is not None and np.isfinite(t0):
        unix0 = gps_to_unix_seconds(gps_offset + t0)
        set_utc_offset(log, unix0 - t0, "GPS time of the receiver's fixes (GPS week and time of "
                       f"week, GPS - UTC = {leap_seconds(gps_to_utc(gps_offset + t0))} s)")
    elif np.isfinite(t0) and t0 > UNIX_TIME_MIN_S:
        set_utc_offset(log, 0.0, "the log's time stamps are Unix time")
        log.metadata.setdefault("time_base", "Unix time (UTC), seconds: the log's own stamps")
