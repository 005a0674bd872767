"""Sanity checks every log goes through after it is read, and the unit fixes a user can ask for.

:func:`check_log` looks at a :class:`~insproc.log.Log` that a reader has already converted into
insproc's frames and units and appends one plain warning per problem to :attr:`Log.warnings`;
each warning says the consequence and, where one exists, the reader option that fixes it. It
never changes the data. :func:`apply_imu_units` is the fix for accelerometer / gyro samples
that a log stored in g, mg or deg/s; :func:`insproc.readers.read_log` applies it (from
``ReadOptions.accel_unit`` / ``gyro_unit``) before the checks run.

The time-stream helpers (:func:`find_gaps`, :func:`find_time_jumps`, :func:`quietest_window`)
are shared with :mod:`insproc.inspect`, which reports the same numbers in ``insproc info``.
All checks are vectorized: a one-hour 400 Hz log takes well under a second.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import InsprocError
from .log import RATE_BLOCK, BaroData, GnssData, ImuData, Log, MagData, OdometryData

STANDARD_GRAVITY = 9.80665  #: m/s^2, the conventional value that defines the unit g

#: accelerometer unit name -> factor to m/s^2 (for rates; the same factor scales increments)
ACCEL_UNIT_SCALE = {"m/s^2": 1.0, "g": STANDARD_GRAVITY, "mg": STANDARD_GRAVITY * 1e-3}
#: gyro unit name -> factor to rad/s
GYRO_UNIT_SCALE = {"rad/s": 1.0, "deg/s": np.pi / 180.0}

#: below this IMU rate strapdown mechanization loses the motion between samples; a nominal
#: 50 Hz log with clock jitter has a median rate a little under 50, hence the small margin
MIN_MECHANIZATION_RATE_HZ = 50.0
RATE_JITTER_MARGIN = 0.98
#: an interval longer than this many median intervals is a gap (samples are missing there):
#: the one definition, for ``info``, the readers' warnings and the filter, which widens its
#: covariance across each gap (``[filter] gap_factor``, whose default this is); a single
#: dropped sample (2 intervals) is not a gap, jitter never is
GAP_FACTOR = 2.5
#: an interval longer than this (and than JUMP_FACTOR median intervals) is a clock jump or a
#: logging pause rather than a few lost samples
JUMP_MIN_S = 1.0
JUMP_FACTOR = 50.0
#: the quietest window is this long; one second is enough to average accelerometer noise
QUIET_WINDOW_S = 1.0
#: a window whose accelerometer wanders less than this fraction of gravity (summed axis
#: standard deviations over the mean magnitude) is at rest
REST_SCORE = 0.05
#: the largest rate (rad/s) a gyro can plausibly read at rest: an uncalibrated MEMS bias
#: (a few deg/s) plus noise; deg/s data at rest reads tens of times more
MAX_REST_RATE_RAD_S = 0.15
#: beyond the full scale of MEMS gyros (2000 deg/s): rad/s data cannot read this much
MAX_PLAUSIBLE_RATE_RAD_S = 35.0
#: identical extreme values repeated this many samples in a row are sensor clipping
SATURATION_RUN = 3
#: accelerometer values below this multiple of gravity are never called saturated
SATURATION_ACCEL_G = 1.5
#: gyro values below this rate (rad/s, under the smallest common 250 deg/s range) are never
#: called saturated
SATURATION_GYRO_RAD_S = 3.0

#: statistical unit checks look at an evenly spread subsample of about this many samples
STATISTICS_SAMPLES = 100_000


# ---------------------------------------------------------------------------------------------
# unit fixes


def apply_imu_units(log: Log, accel_unit: str | None = None, gyro_unit: str | None = None) -> None:
    """Scale every IMU stream of ``log`` from the stated units into m/s^2 and rad/s.

    ``accel_unit`` is one of :data:`ACCEL_UNIT_SCALE` ("g", "mg", "m/s^2"), ``gyro_unit`` one of
    :data:`GYRO_UNIT_SCALE` ("deg/s", "rad/s"); ``None`` leaves that sensor as the reader gave
    it. Increments are scaled by the same factor (g*s -> m/s, deg -> rad). The conversion is
    recorded in :attr:`Log.assumptions`.
    """
    accel_scale = _unit_scale(accel_unit, ACCEL_UNIT_SCALE, "--accel-unit")
    gyro_scale = _unit_scale(gyro_unit, GYRO_UNIT_SCALE, "--gyro-unit")
    for imu in [log.imu, *log.other_imus]:
        if imu is None:
            continue
        if accel_scale != 1.0:
            imu.accel = imu.accel * accel_scale
        if gyro_scale != 1.0:
            imu.gyro = imu.gyro * gyro_scale
    if accel_unit is not None:
        log.assumptions.append(f"accelerometer samples were in {accel_unit}; scaled to m/s^2 "
                               f"(--accel-unit {accel_unit})")
    if gyro_unit is not None:
        log.assumptions.append(f"gyro samples were in {gyro_unit}; scaled to rad/s "
                               f"(--gyro-unit {gyro_unit})")


def _unit_scale(unit: str | None, table: dict[str, float], option: str) -> float:
    if unit is None:
        return 1.0
    try:
        return table[unit]
    except KeyError:
        raise InsprocError(f"{option} '{unit}': use one of {', '.join(table)}") from None


# ---------------------------------------------------------------------------------------------
# time-stream helpers (shared with insproc.inspect)


@dataclass
class GapReport:
    """Intervals between samples longer than :data:`GAP_FACTOR` median intervals, excluding
    the clock jumps that :func:`find_time_jumps` reports."""

    count: int
    largest_s: float  #: length of the longest gap, s (0 when there is none)
    largest_at_s: float | None  #: log time of the sample before the longest gap
    total_s: float  #: time covered by all gaps, s


@dataclass
class TimeJumps:
    """Clock discontinuities: forward jumps (or logging pauses) and steps that do not advance."""

    forward: int  #: intervals longer than JUMP_MIN_S and JUMP_FACTOR median intervals
    largest_s: float
    largest_at_s: float | None
    not_increasing: int  #: intervals <= 0 (a reader should have removed them)
    first_not_increasing_at_s: float | None


def median_interval(time_s: np.ndarray) -> float:
    """Median of the positive sample intervals, s (NaN with fewer than two samples)."""
    dt = np.diff(time_s)
    dt = dt[dt > 0]
    return float(np.median(dt)) if len(dt) else float("nan")


def gap_threshold_s(time_s: np.ndarray, factor: float = GAP_FACTOR) -> float:
    """An interval of ``time_s`` longer than this (``factor`` median intervals, s) is a gap
    (NaN with fewer than two samples)."""
    return factor * median_interval(time_s)


def _jump_threshold(median_dt: float) -> float:
    return max(JUMP_MIN_S, JUMP_FACTOR * median_dt)


def find_gaps(time_s: np.ndarray, factor: float = GAP_FACTOR,
              min_gap_s: float = 0.0) -> GapReport:
    """Gaps in a time stream: intervals longer than ``factor`` median intervals (and than
    ``min_gap_s``) but shorter than a clock jump."""
    med = median_interval(time_s)
    if not np.isfinite(med):
        return GapReport(0, 0.0, None, 0.0)
    dt = np.diff(time_s)
    is_gap = (dt > max(gap_threshold_s(time_s, factor), min_gap_s)) & (dt <= _jump_threshold(med))
    if not is_gap.any():
        return GapReport(0, 0.0, None, 0.0)
    idx = np.flatnonzero(is_gap)
    worst = idx[np.argmax(dt[idx])]
    return GapReport(int(len(idx)), float(dt[worst]), float(time_s[worst]), float(dt[idx].sum()))


def find_time_jumps(time_s: np.ndarray) -> TimeJumps:
    """Forward clock jumps and non-increasing steps in a time stream."""
    med = median_interval(time_s)
    if not np.isfinite(med):
        return TimeJumps(0, 0.0, None, 0, None)
    dt = np.diff(time_s)
    fwd = np.flatnonzero(dt > _jump_threshold(med))
    back = np.flatnonzero(dt <= 0)
    worst = fwd[np.argmax(dt[fwd])] if len(fwd) else None
    return TimeJumps(
        forward=int(len(fwd)),
        largest_s=float(dt[worst]) if worst is not None else 0.0,
        largest_at_s=float(time_s[worst]) if worst is not None else None,
        not_increasing=int(len(back)),
        first_not_increasing_at_s=float(time_s[back[0]]) if len(back) else None)


@dataclass
class QuietWindow:
    """The stretch of IMU data where the accelerometer varies least (the vehicle most still)."""

    start_s: float
    end_s: float
    mean_accel: np.ndarray  #: (3,) mean specific force in the stored unit, body frame
    mean_gyro_norm: float  #: mean angular-rate magnitude in the stored unit
    score: float  #: summed accelerometer axis std over mean magnitude (0 = perfectly still)

    @property
    def at_rest(self) -> bool:
        return self.score < REST_SCORE

    @property
    def gravity_magnitude(self) -> float:
        return float(np.linalg.norm(self.mean_accel))


def quietest_window(imu: ImuData, window_s: float = QUIET_WINDOW_S) -> QuietWindow | None:
    """The window of about ``window_s`` seconds with the stillest accelerometer, or ``None``
    when the stream has no finite window. Works on rates (increments are divided by their
    intervals) and is independent of the accelerometer unit."""
    n = len(imu)
    if n < 2:
        return None
    rate = imu.rate_hz
    per_window = int(np.clip(round(window_s * rate) if np.isfinite(rate) else n, 5, n))
    k = n // per_window
    # per-window sums of whole windows a block at a time (a long log's rates are never all
    # in memory; each window's numbers are those of the whole-log arrays)
    mean_a, sq_a, gyro_sum = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
    gyro_norm = np.empty(k)
    chunk = max(1, RATE_BLOCK // per_window)
    for c0 in range(0, k, chunk):
        c1 = min(c0 + chunk, k)
        gyro, accel = imu.rates(slice(c0 * per_window, c1 * per_window))
        a = accel.reshape(c1 - c0, per_window, 3)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            mean_a[c0:c1] = a.mean(axis=1)
            sq_a[c0:c1] = np.einsum("kij,kij->kj", a, a)
            gyro_sum[c0:c1] = gyro.reshape(c1 - c0, per_window * 3).sum(axis=1)
            gyro_norm[c0:c1] = np.linalg.norm(gyro, axis=1).reshape(c1 - c0,
                                                                    per_window).mean(axis=1)
    # window variance from the first two moments: one pass, and precise enough for windows of
    # a few hundred samples with noise far above 1e-7 of gravity
    with np.errstate(invalid="ignore", divide="ignore"):  # NaN windows are discarded below
        var_a = np.maximum(sq_a / per_window - mean_a**2, 0.0)
        score = np.sqrt(var_a).sum(axis=1) / np.linalg.norm(mean_a, axis=1)
    # NaN anywhere in a window (accelerometer or gyro) disqualifies it
    score[~np.isfinite(score) | ~np.isfinite(gyro_sum)] = np.inf
    best = int(np.argmin(score))
    if not np.isfinite(score[best]):
        return None
    # A steady turn at constant speed is as still for the accelerometer as rest is; among the
    # still windows, rest is the one where the gyro reads least.
    still = np.flatnonzero(score < REST_SCORE)
    if len(still):
        best = int(still[np.argmin(gyro_norm[still])])
    mean_gyro_norm = float(gyro_norm[best])
    t = imu.time_s
    return QuietWindow(float(t[best * per_window]), float(t[(best + 1) * per_window - 1]),
                       mean_a[best], mean_gyro_norm, float(score[best]))


# ---------------------------------------------------------------------------------------------
# the checks


def counted(n: int, noun: str) -> str:
    """``"1 gap"``, ``"3 gaps"``."""
    return f"{n} {noun}" + ("" if n == 1 else "s")


def check_log(log: Log) -> None:
    """Append a plain, actionable warning to ``log.warnings`` for every problem found.

    Checks: IMU rate too low for mechanization, gravity on an unexpected axis, accelerometer
    units that look like g or mg, gyro units that look like deg/s, saturated samples, gaps
    and clock jumps in the IMU, GNSS samples without a 3D fix, and NaN values in any stream.
    """
    warnings: list[str] = []
    if log.imu is not None and len(log.imu) > 0:
        warnings += _check_imu_rate(log)
        quiet = quietest_window(log.imu)
        if quiet is not None:
            warnings += _check_accel_units(log.imu, quiet)
            warnings += _check_gravity_axis(log.imu, quiet)
            warnings += _check_gyro_units(log.imu, quiet)
        elif len(log.imu) >= 2:
            warnings.append(f"{log.imu.name}: the accelerometer has no stretch of finite, nonzero "
                            "samples (all zero or NaN): the sensor or the reader failed, and "
                            "the log cannot be used for mechanization")
        warnings += _check_saturation(log.imu, quiet)
        warnings += _check_imu_time(log.imu)
    if log.gnss is not None:
        warnings += _check_gnss_fix(log.gnss)
    warnings += _check_nan(log)
    log.warnings.extend(warnings)


def _check_imu_rate(log: Log) -> list[str]:
    rate = log.imu.rate_hz
    if rate >= MIN_MECHANIZATION_RATE_HZ * RATE_JITTER_MARGIN or len(log.imu) < 2:
        return []
    msg = (f"{log.imu.name}: sample rate is {rate:.1f} Hz, too low for strapdown mechanization "
           f"(needs >= {MIN_MECHANIZATION_RATE_HZ:.0f} Hz): motion between samples is lost, so "
           "attitude and position drift fast between GNSS updates and the solution is little "
           "better than GNSS alone")
    faster = [(i, o.rate_hz) for i, o in enumerate(log.other_imus) if o.rate_hz > rate]
    if faster:
        i, r = max(faster, key=lambda x: x[1])
        msg += (f"; the log has a faster IMU ({log.other_imus[i].name}, {r:.0f} Hz): choose it "
                "with --imu N (its instance number)")
    else:
        msg += "; log the IMU faster (e.g. ArduPilot fast IMU logging, a higher ULog rate)"
    return [msg]


def _check_accel_units(imu: ImuData, quiet: QuietWindow) -> list[str]:
    mag = quiet.gravity_magnitude
    where = f"t={quiet.start_s:.1f}-{quiet.end_s:.1f} s"
    for unit, lo, hi in (("g", 0.5, 2.0), ("mg", 500.0, 2000.0)):
        if lo < mag < hi:
            return [f"{imu.name}: accelerometer reads gravity as {mag:.4g} in its stillest "
                    f"window ({where}), which looks like {unit}, not m/s^2; read the log with "
                    f"--accel-unit {unit}"]
    if not 7.0 < mag < 13.0:
        return [f"{imu.name}: accelerometer reads gravity as {mag:.4g} m/s^2 in its stillest "
                f"window ({where}), expected about 9.8; the accelerometer scale is wrong "
                f"(if the log stores g or mg use --accel-unit g or mg; if you already gave "
                "--accel-unit, remove it)"]
    return []


def leveling_rotation_deg(mean_accel: np.ndarray) -> tuple[float, float, float]:
    """``--imu-rotation`` roll, pitch, yaw (deg) that turns the measured specific force
    ``mean_accel`` (sensor frame, any unit) into -Z of body FRD. Near-axis cases give whole
    multiples of 90 deg; yaw is always 0 because gravity cannot show it."""
    u = mean_accel / np.linalg.norm(mean_accel)
    axis = int(np.argmax(np.abs(u)))
    if abs(u[axis]) > np.cos(np.radians(10.0)):
        # the exact axis case: roll is undefined when gravity lies on X, so give 0, not noise
        sign = 1 if u[axis] > 0 else -1
        return {(0, 1): (0.0, 90.0, 0.0), (0, -1): (0.0, -90.0, 0.0),
                (1, 1): (-90.0, 0.0, 0.0), (1, -1): (90.0, 0.0, 0.0),
                (2, 1): (180.0, 0.0, 0.0), (2, -1): (0.0, 0.0, 0.0)}[(axis, sign)]
    # a level sensor reads f = g (sin p, -sin r cos p, -cos r cos p)
    roll = np.degrees(np.arctan2(-u[1], -u[2]))
    pitch = np.degrees(np.arctan2(u[0], np.hypot(u[1], u[2])))
    return round(float(roll), 1), round(float(pitch), 1), 0.0


def _check_gravity_axis(imu: ImuData, quiet: QuietWindow) -> list[str]:
    u = quiet.mean_accel / np.linalg.norm(quiet.mean_accel)
    axis = int(np.argmax(np.abs(u)))
    if axis == 2 and u[2] < 0:
        return []
    sign = "+" if u[axis] > 0 else "-"
    r, p, y = leveling_rotation_deg(quiet.mean_accel)
    return [f"{imu.name}: gravity (the upward specific force at rest) is on the {sign}"
            f"{'XYZ'[axis]} axis, not -Z of body FRD (mean direction "
            f"{u[0]:+.2f},{u[1]:+.2f},{u[2]:+.2f} at t={quiet.start_s:.1f}-{quiet.end_s:.1f} s): "
            f"the IMU is mounted rotated or the reader's axes are wrong, and alignment and "
            f"mechanization would treat gravity as acceleration; read with "
            f"--imu-rotation {r:g},{p:g},{y:g} (assumes the vehicle was level then; add a yaw if "
            "the sensor's forward axis differs)"]


def _check_gyro_units(imu: ImuData, quiet: QuietWindow) -> list[str]:
    reasons = []
    if quiet.at_rest and quiet.mean_gyro_norm > MAX_REST_RATE_RAD_S:
        reasons.append(f"it reads {quiet.mean_gyro_norm:.3g} at rest "
                       f"(t={quiet.start_s:.1f}-{quiet.end_s:.1f} s), where rad/s data stays "
                       f"below {MAX_REST_RATE_RAD_S}")
    # the statistics below need no more than an evenly spread subsample of the log
    step = max(1, len(imu) // STATISTICS_SAMPLES)
    norm = np.linalg.norm(imu.rates(slice(None, None, step))[0], axis=1)
    norm = norm[np.isfinite(norm)]
    if len(norm):
        high = float(np.percentile(norm, 99.9))
        if high > MAX_PLAUSIBLE_RATE_RAD_S:
            reasons.append(f"0.1% of its samples exceed {high:.0f}, beyond the range of any "
                           "MEMS gyro in rad/s")
    stored = imu.gyro[::step]
    moving = stored[np.any(stored != 0, axis=1)]
    if len(moving) >= 100:
        whole = np.all(moving == np.round(moving), axis=1).mean()
        if whole > 0.9:
            reasons.append(f"{whole:.0%} of its nonzero samples are whole numbers")
    if not reasons:
        return []
    return [f"{imu.name}: gyro values look like deg/s, not rad/s ({'; '.join(reasons)}); "
            "read the log with --gyro-unit deg/s"]


def _saturated_runs(column: np.ndarray, limit: float) -> tuple[int, int, float]:
    """Samples and runs (of >= SATURATION_RUN) equal to the column's max or min beyond ``limit``;
    also the clipping value with the most samples."""
    samples = runs = 0
    value = 0.0
    best = 0
    finite = column[np.isfinite(column)]
    if not len(finite):
        return 0, 0, 0.0
    for extreme in (finite.max(), finite.min()):
        if abs(extreme) < limit:
            continue
        hit = np.concatenate([[0], (column == extreme).astype(np.int8), [0]])
        edges = np.diff(hit)
        lengths = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        lengths = lengths[lengths >= SATURATION_RUN]
        if len(lengths):
            samples += int(lengths.sum())
            runs += len(lengths)
            if lengths.sum() > best:
                best, value = int(lengths.sum()), float(extreme)
    return samples, runs, value


def _check_saturation(imu: ImuData, quiet: QuietWindow | None) -> list[str]:
    # thresholds in the stored unit: gravity as the accelerometer reads it, and for
    # increments the rate thresholds times the median interval
    dt = median_interval(imu.time_s) if imu.increments else 1.0
    g = quiet.gravity_magnitude if quiet is not None else STANDARD_GRAVITY
    out = []
    for sensor, data, limit, unit in (
            ("accelerometer", imu.accel, SATURATION_ACCEL_G * g * dt,
             "m/s" if imu.increments else "m/s^2"),
            ("gyro", imu.gyro, SATURATION_GYRO_RAD_S * dt, "rad" if imu.increments else "rad/s")):
        found = [(axis, *_saturated_runs(data[:, axis], limit)) for axis in range(3)]
        found = [f for f in found if f[1]]
        if not found:
            continue
        samples = sum(f[1] for f in found)
        runs = sum(f[2] for f in found)
        axes = ", ".join(f"{'XYZ'[a]} at {v:+.4g} {unit} ({counted(s, 'sample')})"
                         for a, s, _, v in found)
        out.append(f"{imu.name}: {sensor} saturated: {counted(samples, 'sample')} in "
                   f"{counted(runs, 'run')} of "
                   f"identical extreme values ({axes}); the true motion exceeded the sensor "
                   "range there, so the solution is wrong during those intervals; raise the "
                   "sensor range or reduce vibration")
    return out


def _check_imu_time(imu: ImuData) -> list[str]:
    out = []
    med = median_interval(imu.time_s)
    gaps = find_gaps(imu.time_s)
    if gaps.count:
        out.append(f"{imu.name}: {counted(gaps.count, 'gap')} in the samples (intervals over "
                   f"{GAP_FACTOR:g}x the {med * 1e3:.3g} ms median), {gaps.total_s:.3g} s in all; "
                   f"largest {gaps.largest_s:.3g} s at t={gaps.largest_at_s:.3f} s; the INS "
                   "coasts across gaps, so errors grow there; check the logging (storage "
                   "speed, log rate)")
    jumps = find_time_jumps(imu.time_s)
    if jumps.forward:
        out.append(f"{imu.name}: {counted(jumps.forward, 'clock jump')} or logging pauses "
                   f"(intervals over {_jump_threshold(med):.3g} s); largest "
                   f"{jumps.largest_s:.4g} s at t={jumps.largest_at_s:.3f} s; the INS has no "
                   "data across each, so expect a step in the solution there; process the "
                   "pieces separately if it diverges")
    if jumps.not_increasing:
        out.append(f"{imu.name}: time does not increase "
                   f"{counted(jumps.not_increasing, 'time')} (first at "
                   f"t={jumps.first_not_increasing_at_s:.3f} s); this is a reader bug, "
                   "please report it with the log")
    return out


def _check_gnss_fix(gnss: GnssData) -> list[str]:
    n = len(gnss)
    if n == 0:
        return [f"{gnss.name}: stream is empty; the solution will be IMU-only and drift"]
    usable = gnss.usable()
    bad = int(n - usable.sum())
    if bad == 0:
        return []
    if bad == n:
        return [f"{gnss.name}: none of the {n} samples has a 3D fix (fix type < 3 or no "
                "position); GNSS cannot aid the solution, which will be IMU-only and drift"]
    first = float(gnss.time_s[np.argmax(usable)])
    return [f"{gnss.name}: {bad} of {n} samples ({bad / n:.0%}) have no 3D fix (fix type < 3 "
            f"or no position) and are not used for aiding; first 3D fix at t={first:.1f} s"]


def _check_nan(log: Log) -> list[str]:
    out = []
    # (stream, its times, the (N, k) arrays whose rows must be finite)
    checks: list[tuple[str, np.ndarray, list[np.ndarray]]] = []
    for imu in [log.imu, *log.other_imus]:
        if imu is not None:
            checks.append((imu.name, imu.time_s, [imu.gyro, imu.accel]))
    gnss = log.gnss
    if gnss is not None:
        # rows without a position are the no-fix rows counted above; here only the other fields
        usable = gnss.usable()
        extra = [a[usable] for a in (gnss.vel_ned, gnss.pos_sigma_ned, gnss.vel_sigma_ned)
                 if a is not None]
        if extra:
            checks.append((f"{gnss.name} velocity/accuracy", gnss.time_s[usable], extra))
    if log.baro is not None:
        checks.append((log.baro.name, log.baro.time_s, [log.baro.alt_m[:, None]]))
    if log.mag is not None:
        checks.append((log.mag.name, log.mag.time_s, [log.mag.field_t]))
    if log.odometry is not None:
        checks.append((log.odometry.name, log.odometry.time_s, [log.odometry.vel_body]))
    for what, t, arrays in checks:
        # fast path: a sum is finite only when every value is
        if all(np.isfinite(a.sum()) for a in arrays):
            continue
        bad = np.zeros(len(t), dtype=bool)
        for a in arrays:
            bad |= ~np.isfinite(a).all(axis=1)
        count = int(bad.sum())
        if count:
            out.append(f"{what}: {count} of {len(bad)} samples contain NaN or infinite values "
                       f"(first at t={float(t[np.argmax(bad)]):.3f} s); they cannot be used and "
                       "are not repaired; remove those rows from the log")
    return out


# ---------------------------------------------------------------------------------------------
# records no vehicle can produce: dropped and counted before anything else looks at the log

#: the physical envelope of any vehicle insproc is for (well beyond every one of them, so that
#: only damaged records fall outside it): height from the Dead Sea shore's deepest mines to
#: stratospheric balloons, speeds up to fast jets, a 1000 g shock, 10,000 rad/s (both far
#: beyond MEMS full scales even in the wrong unit, so that --accel-unit / --gyro-unit can still
#: fix a log read in mg or deg/s), a field 20 times the Earth's strongest
MIN_HEIGHT_M = -2_000.0
MAX_HEIGHT_M = 100_000.0
MAX_SPEED_M_S = 1_500.0
MAX_ACCEL_M_S2 = 1e5
MAX_RATE_RAD_S = 1e4
MAX_FIELD_T = 1e-3
#: a run of at most this many samples (and under STRAY_FRACTION of a stream) cut off from the
#: rest by clock jumps is a corrupted time stamp, not data: one bad TimeMS would otherwise
#: stretch a 4-minute log to 50 minutes
STRAY_MAX_SAMPLES = 3
STRAY_FRACTION = 0.01


def _stray_samples(t: np.ndarray) -> np.ndarray:
    """Mask of samples in short runs that clock jumps cut off from the rest of the stream."""
    bad = np.zeros(len(t), dtype=bool)
    if len(t) < 10:
        return bad
    med = median_interval(t)
    if not np.isfinite(med):
        return bad
    cuts = np.flatnonzero(np.abs(np.diff(t)) > _jump_threshold(med)) + 1
    if not len(cuts):
        return bad
    edges = np.concatenate([[0], cuts, [len(t)]])
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a <= STRAY_MAX_SAMPLES and b - a < STRAY_FRACTION * len(t):
            bad[a:b] = True
    return bad


def _rows_outside(stream) -> tuple[np.ndarray, str]:
    """Mask of records of ``stream`` that are not finite or outside the physical envelope,
    and what was wrong with them (for the report)."""
    n = len(stream.time_s)
    bad = np.zeros(n, dtype=bool)
    with np.errstate(invalid="ignore", over="ignore"):
        if isinstance(stream, ImuData):
            for a in range(0, n, RATE_BLOCK):  # the rates a block at a time
                rows = slice(a, a + RATE_BLOCK)
                gyro, accel = stream.rates(rows)
                bad[rows] |= ~np.all(np.isfinite(stream.gyro[rows])
                                     & np.isfinite(stream.accel[rows]), axis=1)
                bad[rows] |= np.linalg.norm(gyro, axis=1) > MAX_RATE_RAD_S
                bad[rows] |= np.linalg.norm(accel, axis=1) > MAX_ACCEL_M_S2
            return bad, (f"NaN/inf or beyond {MAX_ACCEL_M_S2:g} m/s^2, "
                         f"{MAX_RATE_RAD_S:g} rad/s")
        lla = getattr(stream, "lla", None)
        if lla is not None:
            # rows without a position are no-fix rows (kept, and counted by the fix check)
            bad |= np.abs(lla[:, 0]) > np.pi / 2
            bad |= np.abs(lla[:, 1]) > np.pi
            bad |= (lla[:, 2] < MIN_HEIGHT_M) | (lla[:, 2] > MAX_HEIGHT_M)
        vel = getattr(stream, "vel_ned", None)
        if vel is None:
            vel = getattr(stream, "vel_body", None)
        if vel is not None:
            bad |= np.linalg.norm(vel, axis=1) > MAX_SPEED_M_S
            bad |= np.isinf(vel).any(axis=1)
        if isinstance(stream, BaroData):
            alt = stream.alt_m
            bad |= ~np.isfinite(alt) | (alt < MIN_HEIGHT_M) | (alt > MAX_HEIGHT_M)
        if isinstance(stream, MagData):
            bad |= ~np.all(np.isfinite(stream.field_t), axis=1)
            bad |= np.linalg.norm(stream.field_t, axis=1) > MAX_FIELD_T
        if isinstance(stream, OdometryData):
            bad |= ~np.all(np.isfinite(stream.vel_body), axis=1)
    return bad, (f"NaN/inf or outside |lat| <= 90 deg, |lon| <= 180 deg, height "
                 f"{MIN_HEIGHT_M:g}..{MAX_HEIGHT_M:g} m, speed <= {MAX_SPEED_M_S:g} m/s")


def _subset(stream, keep: np.ndarray):
    """A copy of ``stream`` with only the rows in ``keep`` (every per-row array cut)."""
    n = len(stream.time_s)
    changes = {}
    for f in dataclasses.fields(stream):
        value = getattr(stream, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n:
            changes[f.name] = value[keep]
    return dataclasses.replace(stream, **changes)


def drop_bad_records(log: Log) -> None:
    """Drop, count (``log.dropped``) and report (``log.warnings``) the records of every stream
    that no vehicle can produce: non-finite or non-increasing times, corrupted time stamps cut
    off by clock jumps, NaN/inf samples, positions off the globe, heights and speeds outside
    the envelope above. Runs after the unit fixes, so that the limits are in SI units."""
    def clean(stream):
        if stream is None or len(stream.time_s) == 0:
            return stream
        t = np.asarray(stream.time_s, dtype=float)
        n = len(t)
        bad_time = ~np.isfinite(t)
        bad_value, what = _rows_outside(stream)
        keep = ~(bad_time | bad_value)
        idx = np.flatnonzero(keep)
        stray = np.zeros(n, dtype=bool)
        stray[idx[_stray_samples(t[idx])]] = True
        keep &= ~stray
        # strictly increasing after the rest: a record not later than the last kept one goes
        idx = np.flatnonzero(keep)
        if len(idx) > 1:
            tk = t[idx]
            prior = np.concatenate([[-np.inf], np.maximum.accumulate(tk)[:-1]])
            late = tk <= prior
            keep[idx[late]] = False
            bad_time[idx[late]] = True
        if keep.all():
            return stream
        counts = [(int(bad_time.sum()), "time not finite or not increasing"),
                  (int((bad_value & ~bad_time).sum()), what),
                  (int(stray.sum()), "time stamps cut off from the rest by clock jumps "
                                     "(corrupted records)")]
        for count, reason in counts:
            log.note_dropped(f"{stream.name}: {reason}", count)
        reasons = "; ".join(f"{c} {r}" for c, r in counts if c)
        log.warnings.append(f"{stream.name}: dropped {int((~keep).sum())} of {n} records that no "
                            f"vehicle can produce ({reasons}); the rest is used")
        return _subset(stream, keep)

    log.imu = clean(log.imu)
    log.other_imus = [clean(i) for i in log.other_imus]
    for name in ("gnss", "baro", "mag", "odometry", "reference", "truth"):
        setattr(log, name, clean(getattr(log, name)))
