"""The clocks of the output files: the log's own clock and, when the log ties it to UTC, UTC
and GPS time.

Every output keeps ``time_s`` on the log's clock (seconds since the autopilot booted, or
whatever the log's time stamps count), so that it lines up with the log itself. When the
reader found how that clock maps to UTC (:attr:`insproc.log.Log.utc_offset_s`), the outputs
carry UTC as well: MCAP log times and message stamps in Unix time (nanoseconds since
1970-01-01 UTC), and ``utc`` (ISO 8601) and ``gps_time_s`` (seconds since the GPS epoch
1980-01-06, GPS time runs ahead of UTC by the leap seconds) columns in the CSV files.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np

from ..readers.gps_time import GPS_EPOCH, leap_seconds


@dataclass(frozen=True)
class TimeBase:
    """How the log's clock maps to UTC: Unix time = log time + ``utc_offset_s``."""

    log_clock: str = "the log's clock, seconds"
    utc_offset_s: float | None = None
    source: str = ""

    @classmethod
    def from_log(cls, log) -> TimeBase:
        if log is None:
            return cls()
        return cls(log_clock=log.metadata.get("time_base", "the log's clock, seconds"),
                   utc_offset_s=log.utc_offset_s, source=log.utc_offset_source)

    @classmethod
    def from_dict(cls, d: dict | None) -> TimeBase:
        """From the ``time`` block of summary.json (:meth:`as_dict`)."""
        if not d:
            return cls()
        return cls(log_clock=d.get("log_clock", "the log's clock, seconds"),
                   utc_offset_s=d.get("utc_offset_s"), source=d.get("utc_offset_source", ""))

    @property
    def has_utc(self) -> bool:
        return self.utc_offset_s is not None

    @property
    def offset_ns(self) -> int:
        """The offset in whole nanoseconds (rounded to microseconds: nothing in a log knows it
        better), 0 without UTC."""
        if self.utc_offset_s is None:
            return 0
        return int(round(self.utc_offset_s * 1e6)) * 1000

    def unix_ns(self, time_s) -> np.ndarray:
        """Int64 nanoseconds since 1970-01-01 UTC of log times ``time_s`` (s); without UTC, the
        log times themselves in ns."""
        return np.round(np.asarray(time_s, dtype=float) * 1e9).astype(np.int64) + self.offset_ns

    def gps_minus_utc_s(self, time_s: float) -> int:
        """GPS - UTC leap seconds at log time ``time_s`` (the table of
        :mod:`insproc.readers.gps_time`)."""
        when = datetime.fromtimestamp(float(time_s) + (self.utc_offset_s or 0.0), tz=timezone.utc)
        return leap_seconds(when)

    def gps_time_s(self, time_s) -> np.ndarray:
        """Seconds since the GPS epoch (1980-01-06) of log times ``time_s``; the leap seconds
        are those at the first time (a log that spans a leap second is off by 1 s after it)."""
        t = np.asarray(time_s, dtype=float)
        if not self.has_utc or not len(t):
            return np.full(t.shape, np.nan)
        leap = self.gps_minus_utc_s(float(t[0]))
        return t + (self.utc_offset_s - GPS_EPOCH.timestamp() + leap)

    def utc_iso(self, time_s, unit: str = "us") -> np.ndarray:
        """ISO 8601 UTC strings (to the ``unit``: "us" or "ms"; ``Z``) of log times ``time_s``,
        vectorized."""
        ns = self.unix_ns(time_s)
        text = np.datetime_as_string(ns.astype("datetime64[ns]"), unit=unit)
        return np.char.add(text, "Z")

    def start_utc(self, time_s: float) -> str | None:
        if not self.has_utc:
            return None
        return datetime.fromtimestamp(float(time_s) + self.utc_offset_s,
                                      tz=timezone.utc).isoformat()

    def as_dict(self, start_s: float | None = None) -> dict:
        """The ``time`` block of summary.json."""
        out = {"log_clock": self.log_clock, "utc_offset_s": self.utc_offset_s,
               "utc_offset_source": self.source if self.has_utc else
               "the log does not tie its clock to UTC (no GPS time, no Unix time stamps)"}
        if self.has_utc and start_s is not None and np.isfinite(start_s):
            out["start_utc"] = self.start_utc(start_s)
            out["gps_minus_utc_s"] = self.gps_minus_utc_s(start_s)
        out["mcap_log_time"] = ("Unix time (ns since 1970-01-01 UTC)" if self.has_utc else
                                "the log's clock in ns (not UTC)")
        return out
