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
