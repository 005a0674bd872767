"""The one in-memory log model that every reader produces and every algorithm consumes.

All streams are in insproc's conventions (see :mod:`insproc`): body FRD, navigation NED, WGS84,
SI units, radians, seconds on a single clock. A reader converts at the boundary and records, in
:attr:`Log.assumptions`, every convention it had to assume (for example "GPS altitude is above mean
sea level; converted to ellipsoidal height with the EGM96 geoid offset") and, in
:attr:`Log.warnings`, every oddity it found (dropped records, clock jumps, units that looked wrong).
Nothing is silently dropped: readers count what they discard in :attr:`Log.dropped`.

Arrays are float64 numpy arrays; per-sample vectors are shaped ``(N, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: IMU rows read, converted to rates or summed at a time by every whole-log statistic that works
#: block-wise (stationary detection's sums, the read checks, the alignment's percentiles):
#: 2^18 rows are 6 MB per float64 triad, small beside the log yet large enough that the Python
#: loop over blocks costs nothing (a 10-hour 400 Hz log is 55 blocks), so a long log's rates,
#: 0.35 GB per triad, are never all in memory
RATE_BLOCK = 1 << 18


def _one_layout(stream) -> None:
    """Make every array field of ``stream`` C-contiguous and writable, floating ones float64.

    Readers hand over column slices of wider tables (strided), Fortran-ordered frames and
    float32 columns; each layout and dtype is a separate compilation of every numba kernel the
    arrays reach (tens of seconds per reader on the first run). One layout for all readers
    compiles each kernel once (see :mod:`insproc.startup`). Arrays already in that layout are
    kept as they are (no copy).
    """
    for name, value in vars(stream).items():
        if isinstance(value, np.ndarray) and value.dtype.kind in "fiub":
            dtype = np.float64 if value.dtype.kind == "f" else None
            fixed = np.ascontiguousarray(value, dtype=dtype)
            if not fixed.flags.writeable:  # numba types read-only arrays apart, too
                fixed = fixed.copy()
            if fixed is not value:
                setattr(stream, name, fixed)


class _Stream:
    """What every stream of a log shares: one array layout (:func:`_one_layout`) and its
    length, the number of its time stamps ``time_s``."""

    def __post_init__(self) -> None:
        _one_layout(self)

    def __len__(self) -> int:
        return len(self.time_s)


def _check_time(name: str, time_s: np.ndarray, n: int) -> None:
    if time_s.ndim != 1 or time_s.shape[0] != n:
        raise ValueError(f"{name}: time_s must have shape ({n},), got {time_s.shape}")


@dataclass
class ImuData(_Stream):
    """Inertial samples in the body frame (FRD).

    Either rates or increments, as :attr:`increments` says:

    * rates: ``gyro`` is angular rate in rad/s, ``accel`` is specific force in m/s^2, both
      sampled at ``time_s``;
    * increments: ``gyro`` is delta-angle in rad and ``accel`` is delta-velocity in m/s, each
      integrated over the interval that *ends* at ``time_s``.

    ``time_s`` is strictly increasing after a reader has finished with it.
    """

    time_s: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    increments: bool = False
    name: str = "imu"
    #: (time_s, its median interval): see :meth:`median_interval`
    _median_interval: tuple | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        n = len(self.time_s)
        _check_time(self.name, self.time_s, n)
        if self.gyro.shape != (n, 3) or self.accel.shape != (n, 3):
            raise ValueError(f"{self.name}: gyro and accel must have shape ({n}, 3)")

    @property
    def rate_hz(self) -> float:
        """Median sample rate in Hz."""
        if len(self.time_s) < 2:
            return 0.0
        return float(1.0 / self.median_interval())

    def median_interval(self) -> np.float64:
        """Median interval between samples, s (NaN with fewer than two samples).

        Kept once per ``time_s`` array (a long log's median is a pass over all of it, and
        every windowed :meth:`rates` that starts at the first sample needs it); a new
        ``time_s`` assigned to the stream is seen and its median taken afresh."""
        cached = self._median_interval
        if cached is None or cached[0] is not self.time_s:
            t = self.time_s
            value = np.median(np.diff(t)) if len(t) > 1 else np.float64(np.nan)
            cached = self._median_interval = (t, value)
        return cached[1]

    def rates(self, rows: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Angular rate (rad/s) and specific force (m/s^2) at each sample of ``rows`` (a
        slice with a positive step; all samples by default).

        Increments are divided by their own interval; the first increment uses the median
        interval, since the interval before the first sample is unknown. The rows of a slice
        are those rows of the whole stream's rates, the same numbers: a long log's windows and
        blocks need not convert the whole log (two (N, 3) arrays) to read a few rows.
        """
        if not self.increments:
            if rows == slice(None):
                return self.gyro, self.accel
            return self.gyro[rows], self.accel[rows]
        dt = self.sample_intervals(rows)[:, None]
        return self.gyro[rows] / dt, self.accel[rows] / dt

    def rate_rows(self, stream: str) -> RateRows:
        """The rates of ``stream`` ("gyro" or "accel") converted as slices of rows are read:
        ``imu.rate_rows("accel")[a:b]`` is ``imu.rates()[1][a:b]``, the same numbers, for code
        that reads a few windows of a long log (see :class:`RateRows`)."""
        return RateRows(self, stream)

    def rate_column(self, stream: str, axis: int) -> np.ndarray:
        """One axis of :meth:`rates` as a new array: ``rates()[0][:, axis]`` for ``stream``
        "gyro", ``rates()[1][:, axis]`` for "accel", the same numbers, with one float per
        sample in memory instead of the two triads."""
        x = getattr(self, stream)[:, axis]
        return x / self.sample_intervals() if self.increments else x.copy()

    def median_specific_force(self, where: np.ndarray | None = None) -> np.ndarray:
        """Per-axis median specific force (m/s^2, body FRD) of the samples ``where`` (a boolean
        mask; all by default): ``np.median(rates()[1][where], axis=0)``, the same numbers, one
        axis at a time (one float per sample in memory besides the intervals, not the rates).
        The median, since corrupt samples (huge values) must not move it."""
        out = np.empty(3)
        for k in range(3):
            x = self.rate_column("accel", k)
            out[k] = np.median(x if where is None else x[where], overwrite_input=True)
        return out

    def sample_intervals(self, rows: slice = slice(None)) -> np.ndarray:
        """Interval in seconds that ends at each sample of ``rows`` (a slice with a positive
        step; all samples by default); the first sample's is the median interval."""
        t = self.time_s
        start, stop, step = rows.indices(len(t))
        if step < 1:
            raise ValueError("sample_intervals: the slice step must be positive")
        n = len(range(start, stop, step))
        if len(t) < 2:
            return np.zeros(n)
        if n == 0:
            return np.empty(0)
        if start == 0:
            # the interval before the first sample is unknown: the median one
            dt = np.empty(n)
            dt[0] = self.median_interval()
            dt[1:] = t[step:stop:step] - t[step - 1:stop - 1:step]
            return dt
        return t[start:stop:step] - t[start - 1:stop - 1:step]


@dataclass(frozen=True)
class RateRows:
    """Rows of one stream's rates of an :class:`ImuData`, converted when a slice is read
    (:meth:`ImuData.rate_rows`): a long log's whole rates (0.35 GB per triad at 10 h, 400 Hz)
    are never made for a few windows of them."""

    imu: ImuData
    stream: str  #: "gyro" or "accel"

    def __len__(self) -> int:
        return len(self.imu)

    def __getitem__(self, rows: slice) -> np.ndarray:
        if not isinstance(rows, slice):
            raise TypeError("RateRows: read slices of rows")
        return self.imu.rates(rows)[("gyro", "accel").index(self.stream)]


@dataclass
class GnssData(_Stream):
    """GNSS receiver solutions.

    ``lla``: (N, 3) geodetic latitude (rad), longitude (rad), ellipsoidal height (m).
    ``vel_ned``: (N, 3) m/s or ``None``. ``pos_sigma_ned`` / ``vel_sigma_ned``: (N, 3) 1-sigma
    in m and m/s, ``None`` when the log gives no accuracy. ``fix_type``: 0 no fix, 1 dead
    reckoning / time only, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed (MAVLink
    GPS_FIX_TYPE numbering, shifted so that 3 means a 3D fix); ``None`` when unknown.
    ``num_sats``: satellites used (or visible, as the format gives it), NaN where unknown.
    ``hdop`` / ``vdop``: horizontal and vertical dilution of precision (dimensionless), NaN
    where the receiver did not report it, ``None`` when the format has no such field.
    Rows without a usable fix are kept (for ``info``) and marked by ``fix_type < 3`` or NaN.
    """

    time_s: np.ndarray
    lla: np.ndarray
    vel_ned: np.ndarray | None = None
    pos_sigma_ned: np.ndarray | None = None
    vel_sigma_ned: np.ndarray | None = None
    fix_type: np.ndarray | None = None
    num_sats: np.ndarray | None = None
    hdop: np.ndarray | None = None
    vdop: np.ndarray | None = None
    heading_rad: np.ndarray | None = None
    heading_sigma_rad: np.ndarray | None = None
    name: str = "gnss"

    def __post_init__(self) -> None:
        super().__post_init__()
        n = len(self.time_s)
        _check_time(self.name, self.time_s, n)
        if self.lla.shape != (n, 3):
            raise ValueError(f"{self.name}: lla must have shape ({n}, 3)")
        for name in ("hdop", "vdop", "num_sats"):
            a = getattr(self, name)
            if a is not None and np.shape(a) != (n,):
                raise ValueError(f"{self.name}: {name} must have shape ({n},)")

    def usable(self) -> np.ndarray:
        """Boolean mask of rows that hold a finite 3D (or better) fix."""
        ok = np.all(np.isfinite(self.lla), axis=1)
        if self.fix_type is not None:
            ok &= self.fix_type >= 3
        return ok


@dataclass
class BaroData(_Stream):
    """Barometric altitude (m, above the pressure reference, positive up) and pressure (Pa)."""

    time_s: np.ndarray
    alt_m: np.ndarray
    pressure_pa: np.ndarray | None = None
    name: str = "baro"


@dataclass
class MagData(_Stream):
    """Magnetic field in the body frame (FRD), tesla, calibration offsets already applied when
    :attr:`calibrated` is true."""

    time_s: np.ndarray
    field_t: np.ndarray
    calibrated: bool = False
    name: str = "mag"


@dataclass
class OdometryData(_Stream):
    """Wheel odometry: velocity of the odometry frame expressed in the body frame (FRD), m/s."""

    time_s: np.ndarray
    vel_body: np.ndarray
    name: str = "odometry"


@dataclass
class Trajectory(_Stream):
    """A trajectory that is not ours: the onboard estimator's output, or simulator truth.

    Any of ``lla`` (N, 3: lat rad, lon rad, height m), ``vel_ned`` (N, 3, m/s) and ``euler``
    (N, 3: roll, pitch, yaw in rad) may be ``None`` when the source lacks it.
    """

    time_s: np.ndarray
    lla: np.ndarray | None = None
    vel_ned: np.ndarray | None = None
    euler: np.ndarray | None = None
    name: str = "reference"


@dataclass
class Log:
    """Everything a reader found in one log file, in insproc's frames and units."""

    source: str
    format: str
    imu: ImuData | None = None
    other_imus: list[ImuData] = field(default_factory=list)
    gnss: GnssData | None = None
    baro: BaroData | None = None
    mag: MagData | None = None
    odometry: OdometryData | None = None
    reference: Trajectory | None = None
    truth: Trajectory | None = None
    #: GNSS antenna position from the IMU as the autopilot was configured (body FRD, m), or
    #: None when the log does not say
    antenna_lever_arm_m: np.ndarray | None = None
    #: Unix time (UTC, s since 1970-01-01) = log time + ``utc_offset_s``, or None when the log
    #: cannot tie its clock to UTC; ``utc_offset_source`` says where it came from (see
    #: :func:`insproc.readers.gps_time.set_utc_offset`)
    utc_offset_s: float | None = None
    utc_offset_source: str = ""
    metadata: dict = field(default_factory=dict)
    assumptions: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)

    def streams(self) -> dict[str, object]:
        """Sensor streams present, by name."""
        out: dict[str, object] = {}
        for s in [self.imu, *self.other_imus, self.gnss, self.baro, self.mag, self.odometry,
                  self.reference, self.truth]:
            if s is not None:
                out[s.name] = s
        return out

    def time_span(self) -> tuple[float, float]:
        """First and last time stamp over all streams, seconds."""
        t0, t1 = np.inf, -np.inf
        for s in self.streams().values():
            t = s.time_s
            if len(t):
                t0, t1 = min(t0, float(t[0])), max(t1, float(t[-1]))
        return t0, t1

    def note_dropped(self, what: str, count: int) -> None:
        """Count records discarded for reason ``what`` (shown by ``insproc info``)."""
        if count:
            self.dropped[what] = self.dropped.get(what, 0) + int(count)
