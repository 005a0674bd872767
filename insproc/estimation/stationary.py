"""Stationary detection: the periods at rest in a log, from IMU statistics and GNSS speed.

Frames and units follow :mod:`insproc`: body FRD, navigation NED, radians, SI, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..chisquare import chi2
from ..log import RATE_BLOCK, GnssData, ImuData
from ..nav import earth

DEG = math.pi / 180.0
#: per-axis noise std of an IMU at rest, rad/s and m/s^2: (floor, cap) for stationary detection
GYRO_REST_STD = (1e-5, 0.05)
ACCEL_REST_STD = (1e-4, 0.5)
#: GNSS speed below which the vehicle may be at rest, m/s
STATIONARY_MAX_SPEED = 0.3
#: the GNSS velocity is averaged over this many seconds either side of each epoch before it is
#: compared with its at-rest threshold: single fixes are noisy (a 0.3 m/s rover looks at rest
#: against a receiver's 3-sigma of 1 m/s), their mean over a few seconds is not
GNSS_SPEED_HALF_WINDOW_S = 2.0
#: floor of the at-rest threshold on that mean, m/s
STATIONARY_MAX_MEAN_SPEED = 0.15
#: how far (rad/s per axis) the at-rest gyro reading may wander over a log: several sigma of a
#: consumer MEMS bias drift
GYRO_BIAS_WANDER = 0.5 * DEG
#: ... and the specific-force magnitude at rest by at most this fraction of itself
ACCEL_BIAS_WANDER = 0.05
#: vibration widens the at-rest variance thresholds by at most this factor
VIBRATION_MAX_WIDEN = 3.0


@dataclass
class StationaryPeriod:
    """A period at rest: start and end time (s) and a confidence in 0..1."""

    start_s: float
    end_s: float
    confidence: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def cumulative_sums_at(rows, n: int, positions: np.ndarray) -> np.ndarray:
    """``c[positions]`` of the cumulative sums ``c[j]`` of the first ``j`` of ``n`` rows
    (``c[0] = 0``), where ``rows(a, b)`` gives rows ``a..b-1`` as an (b - a, k) array.

    Taken a block of rows at a time, each block's sums continuing from the last: the same
    additions in the same order as ``np.cumsum`` over all the rows (so the same numbers), with
    neither the rows nor their sums of a long log in memory at once. Rows after the last
    position are not asked for (its sum does not include them)."""
    ends, back = np.unique(np.asarray(positions, np.int64), return_inverse=True)
    n = min(n, int(ends[-1])) if len(ends) else n
    out, carry = None, None
    for a in range(0, max(n, 1), RATE_BLOCK):
        b = min(a + RATE_BLOCK, n)
        block = rows(a, b)
        if out is None:
            out, carry = np.zeros((len(ends), block.shape[1])), np.zeros((1, block.shape[1]))
        sums = np.cumsum(np.concatenate([carry, block]), axis=0)  # sums[j]: rows < a + j
        i0, i1 = np.searchsorted(ends, a), np.searchsorted(ends, b, side="right")
        out[i0:i1] = sums[ends[i0:i1] - a]
        carry = sums[-1:]
    return out[back.ravel()]


def _moment_sums_at(rows, n: int, positions: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """:func:`cumulative_sums_at` of the rows ``[d, d * d]``, ``d = rows(a, b) - ref``, the
    same numbers, from one compiled pass over each block of rows
    (:func:`.moment_sums.add_block`): no block-sized temporaries."""
    from .moment_sums import add_block

    ends, back = np.unique(np.asarray(positions, np.int64), return_inverse=True)
    ref = np.ascontiguousarray(ref, dtype=float)
    sums, out, q = np.zeros(2 * len(ref)), np.zeros((len(ends), 2 * len(ref))), 0
    n = min(n, int(ends[-1])) if len(ends) else n
    for a in range(0, max(n, 1), RATE_BLOCK):
        block = np.ascontiguousarray(rows(a, min(a + RATE_BLOCK, n)), dtype=float)
        q = add_block(block.reshape(len(block), len(ref)), ref, a, ends, q, sums, out)
    out[q:][ends[q:] == n] = sums  # the positions after the last row
    return out[back.ravel()]


def window_stats(x: np.ndarray, win: int, hop: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance (per axis) of the windows of ``win`` consecutive rows of ``x`` that
    start every ``hop`` rows.

    Cumulative sums of the data minus a median (which keeps the sums well conditioned), read
    at the window ends (:func:`cumulative_sums_at`).
    """
    return window_stats_rows(lambda a, b: x[a:b], len(x), win, hop,
                             np.median(x[::hop], axis=0))


def window_stats_rows(rows, n: int, win: int, hop: int, med: np.ndarray):
    """:func:`window_stats` of the ``n`` rows that ``rows(a, b)`` gives ((b - a, k) arrays,
    as :func:`cumulative_sums_at` takes them), ``med`` (k,) being the median of every
    ``hop``-th row: a long log's rates are then converted a block at a time, and the sums of
    the data and of their squares are taken in the same pass (column by column, so the same
    numbers as one column or stream at a time)."""
    med = np.asarray(med, dtype=float)
    k = len(med)
    starts = np.arange(0, n - win + 1, hop)

    ends = np.concatenate([starts, starts + win])
    c = _moment_sums_at(rows, n, ends, med)
    m = len(starts)
    s1 = c[m:, :k] - c[:m, :k]
    s2 = c[m:, k:] - c[:m, k:]
    mean = s1 / win
    var = np.maximum(s2 / win - mean * mean, 0.0) * win / max(win - 1, 1)
    return mean, var


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [a, b) of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def gnss_velocity(gnss: GnssData) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Times, NED velocities (m/s) and their 1-sigma of the usable GNSS epochs.

    When the receiver gives no velocity it is differenced from the positions (central
    differences), with a sigma from the position noise.
    """
    ok = gnss.usable()
    if ok.sum() < 2:
        return None
    t = gnss.time_s[ok]
    if gnss.vel_ned is not None and np.isfinite(gnss.vel_ned[ok]).all():
        vel = gnss.vel_ned[ok]
        if gnss.vel_sigma_ned is not None and np.isfinite(gnss.vel_sigma_ned[ok]).all():
            sig = np.maximum(gnss.vel_sigma_ned[ok], 0.05)
        else:
            sig = np.tile([0.15, 0.15, 0.25], (len(t), 1))
        return t, vel, sig
    ned = earth.lla_to_ned(gnss.lla[ok], gnss.lla[ok][0])
    vel = np.gradient(ned, t, axis=0)
    dt = np.gradient(t)
    pos_sig = (gnss.pos_sigma_ned[ok] if gnss.pos_sigma_ned is not None
               and np.isfinite(gnss.pos_sigma_ned[ok]).all() else np.full((len(t), 3), 1.5))
    return t, vel, np.maximum(pos_sig / dt[:, None], 0.1)


#: rows of a stream that :func:`quantization_variance` looks at (the first ones)
QUANTIZATION_ROWS = 200_000


def quantization_variance(x: np.ndarray) -> float:
    """Variance of one quantization step (q^2/12, largest axis) of integer-count data; tiny
    for unquantized floats. Noise-free simulator logs move only by whole counts."""
    d = np.abs(np.diff(x[: min(len(x), QUANTIZATION_ROWS)], axis=0))
    q = [float(col[col > 0].min()) if (col > 0).any() else 0.0 for col in d.T]
    return max(q) ** 2 / 12.0


def centred_sum(x: np.ndarray, half: int) -> np.ndarray:
    """Sum of the rows of ``x`` (N, k) within ``half`` rows either side of each row."""
    c = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    idx = np.arange(len(x))
    return c[np.minimum(idx + half + 1, len(x))] - c[np.maximum(idx - half, 0)]


#: floor under the GNSS velocity noise the fixes themselves show, m/s per axis
MIN_OBSERVED_VEL_NOISE = 0.05
#: the fixes' own noise replaces the reported sigma when below this share of it
OVERSTATED_SHARE = 0.5


def observed_velocity_noise(vel: np.ndarray) -> np.ndarray:
    """Per-axis white noise (m/s) of GNSS velocities (M, 3) as their fix-to-fix differences
    show it (robust: 1.4826 median |diff| / sqrt 2, so accelerations between fixes barely
    count), floored at MIN_OBSERVED_VEL_NOISE. A receiver may report a sigma several times its
    actual noise (PX4 SITL: 0.25 m/s per axis, fixes that read 0.00 at rest): 3 of those
    sigmas let a 0.73 m/s descent pass for rest."""
    if len(vel) < 3:
        return np.full(3, np.inf)
    d = np.abs(np.diff(vel, axis=0))
    return np.maximum(1.4826 * np.median(d, axis=0) / math.sqrt(2.0), MIN_OBSERVED_VEL_NOISE)


def _gnss_speed_ratio(gnss: GnssData | None, t: np.ndarray) -> np.ndarray | None:
    """GNSS speed over its at-rest threshold at times ``t``: the larger of the single fix's
    (0.3 m/s or 3 sigma) and that of the mean velocity over GNSS_SPEED_HALF_WINDOW_S before and
    after it (0.15 m/s or 3 sigma of the mean, the smaller of the two sides); NaN outside the
    GNSS span, None without GNSS velocity."""
    gv = gnss_velocity(gnss) if gnss is not None else None
    if gv is None:
        return None
    t_g, v_g, s_g = gv
    ok = gnss.usable()
    if gnss.vel_ned is not None and np.isfinite(gnss.vel_ned[ok]).all():
        # the receiver's own velocities (differenced positions are correlated from fix to fix,
        # their differences would understate the noise)
        # and only where the receiver clearly overstates (its sigma more than twice what its
        # fixes show): near the reported sigma the thresholds stay the receiver's
        seen = observed_velocity_noise(v_g)
        s_g = np.minimum(s_g, np.where(seen < OVERSTATED_SHARE * np.median(s_g, axis=0),
                                       seen, np.inf))
    speed = np.linalg.norm(v_g, axis=1)
    thr = np.maximum(STATIONARY_MAX_SPEED, 3.0 * np.linalg.norm(s_g, axis=1))
    # the mean velocity over a few seconds, against 3 sigma of that mean (white noise: the
    # single-fix sigma over sqrt(n); velocities differenced from positions average down
    # faster); over the seconds before and after each fix, the smaller of the two, so that
    # the mean does not carry motion across the edge of a rest
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(v_g, axis=0)])
    idx = np.arange(len(t_g))
    sig_g = np.linalg.norm(s_g, axis=1)
    mean_ratio = np.full(len(t_g), np.inf)
    for lo, hi in ((np.searchsorted(t_g, t_g - GNSS_SPEED_HALF_WINDOW_S), idx + 1),
                   (idx, np.searchsorted(t_g, t_g + GNSS_SPEED_HALF_WINDOW_S, side="right"))):
        n = (hi - lo).astype(float)
        mean_speed = np.linalg.norm((csum[hi] - csum[lo]) / n[:, None], axis=1)
        mean_thr = np.maximum(STATIONARY_MAX_MEAN_SPEED, 3.0 * sig_g / np.sqrt(n))
        mean_ratio = np.minimum(mean_ratio, mean_speed / mean_thr)
    ratio_g = np.maximum(speed / thr, mean_ratio)
    inside = (t >= t_g[0]) & (t <= t_g[-1])
    return np.where(inside, np.interp(t, t_g, ratio_g), np.nan)


def detect_stationary(imu: ImuData, gnss: GnssData | None = None,
                      min_duration_s: float = 2.0) -> list[StationaryPeriod]:
    """Periods at rest, from sliding-window IMU statistics and, when present, GNSS speed.

    Each centred window of about 0.5 s (at least 5 samples) is tested for: gyro variance and
    specific-force variance (chi-square test against the noise level), the gyro mean staying at
    its at-rest value (bias plus Earth rate), and the specific-force magnitude staying at its
    at-rest value. The noise level is estimated from the quietest 5 % of windows, corrected for
    the bias of a low percentile of a chi-square statistic, so the thresholds follow the IMU at
    hand. On a vibrating vehicle (idling engine, spinning propellers) the thresholds widen by
    the spread of the window variance where GNSS says the vehicle stands (or among the quiet
    windows without GNSS), up to ``VIBRATION_MAX_WIDEN``: the log's own vibration level, not a
    quiet-IMU one. GNSS speed above 0.3 m/s (or 3 sigma) marks motion. Runs of at-rest samples at least
    ``min_duration_s`` long are returned with a confidence in 0..1 (how far below the
    thresholds the statistics stayed; lower without GNSS to confirm).
    """
    n = len(imu)
    if n < 10:
        return []
    rate = imu.rate_hz
    win = int(max(5, round(0.5 * rate)))
    if n < 2 * win:
        return []
    hop = max(1, win // 4)
    # the window statistics of gyro and accelerometer in one pass over the log, its rates
    # converted a block at a time (a long log's are never all in memory)
    g_med, a_offset = (np.median(x, axis=0) for x in imu.rates(slice(None, None, hop)))
    mean, var = window_stats_rows(lambda a, b: np.hstack(imu.rates(slice(a, b))), n, win, hop,
                                  np.concatenate([g_med, a_offset]))
    g_mean, a_mean = np.ascontiguousarray(mean[:, :3]), np.ascontiguousarray(mean[:, 3:])
    g_var, a_var = np.ascontiguousarray(var[:, :3]), np.ascontiguousarray(var[:, 3:])
    a_mean += a_offset
    g_var_t = g_var.sum(axis=1)
    a_var_t = a_var.sum(axis=1)
    dof = 3 * (win - 1)
    # The quietest windows are assumed to be at rest; the 5th percentile of a chi-square
    # statistic sits below its mean by the factor chi2.ppf(0.05)/dof, which is undone here.
    # The noise level is kept between a floor (noise-free simulators, quantized data) and a cap
    # no IMU at rest exceeds, so that a log moving throughout is not taken as at rest.
    low = chi2.ppf(0.05, dof) / dof
    high = 2.0 * chi2.ppf(1.0 - 1e-4, dof) / dof  # factor 2: noise varies with temperature, load
    head_g, head_a = imu.rates(slice(0, QUANTIZATION_ROWS))
    g_floor = max(GYRO_REST_STD[0] ** 2, quantization_variance(head_g))
    a_floor = max(ACCEL_REST_STD[0] ** 2, quantization_variance(head_a))
    g_ref = float(np.clip(np.percentile(g_var_t, 5) / low, 3 * g_floor, 3 * GYRO_REST_STD[1] ** 2))
    a_ref = float(np.clip(np.percentile(a_var_t, 5) / low, 3 * a_floor,
                          3 * ACCEL_REST_STD[1] ** 2))
    g_thr, a_thr = g_ref * high, a_ref * high
    quiet = (g_var_t <= g_thr) & (a_var_t <= a_thr)
    if not quiet.any():
        return []
    centre_t = imu.time_s[np.arange(len(g_var_t)) * hop + win // 2]
    gnss_ratio = _gnss_speed_ratio(gnss, centre_t)
    have_gnss = gnss_ratio is not None and bool(np.isfinite(gnss_ratio).any())
    # Engine or propeller vibration is narrow-band and its power beats, so the variance of a
    # short window fluctuates far more than white noise lets a chi-square expect. The
    # thresholds are widened by the spread the log itself shows at rest: where GNSS says the
    # vehicle stands (any IMU level below the cap), else among the quiet windows.
    if have_gnss:
        ref_set = (gnss_ratio < 0.5) & (g_var_t <= 3 * GYRO_REST_STD[1] ** 2) & (
            a_var_t <= 3 * ACCEL_REST_STD[1] ** 2)
    else:
        ref_set = quiet
    if ref_set.sum() >= 20:
        expected = chi2.ppf(0.95, dof) / chi2.ppf(0.5, dof)
        for var_t, name in ((g_var_t, "g"), (a_var_t, "a")):
            spread = np.percentile(var_t[ref_set], 95) / max(np.median(var_t[ref_set]), 1e-30)
            widen = float(np.clip(spread / expected, 1.0, VIBRATION_MAX_WIDEN))
            if name == "g":
                g_thr = max(g_thr, min(np.median(var_t[ref_set]) * high * widen,
                                       3 * GYRO_REST_STD[1] ** 2 * high))
            else:
                a_thr = max(a_thr, min(np.median(var_t[ref_set]) * high * widen,
                                       3 * ACCEL_REST_STD[1] ** 2 * high))
        quiet = (g_var_t <= g_thr) & (a_var_t <= a_thr)
    # The at-rest gyro reading is bias plus Earth rate, and a MEMS bias wanders by a fair part
    # of a deg/s over minutes: compare each window with the quiet windows around it (+-10 s),
    # not with one value for the whole log.
    span = max(1, int(round(10.0 * rate / hop)))
    qf = quiet.astype(float)
    count = centred_sum(qf[:, None], span)[:, 0]
    local = centred_sum(g_mean * qf[:, None], span)
    g_global = np.median(g_mean[quiet], axis=0)
    g_local = np.where(count[:, None] > 0, local / np.maximum(count, 1.0)[:, None], g_global)
    # a bias wanders, but not by more than this: a steady turn is not a bias
    g_rest = g_global + np.clip(g_local - g_global, -GYRO_BIAS_WANDER, GYRO_BIAS_WANDER)
    a_norm = np.linalg.norm(a_mean, axis=1)
    a_global = np.median(a_norm[quiet])
    # so does an accelerometer bias (tens of mg for a consumer part): the at-rest specific-force
    # magnitude is also taken locally, within the same limit of wander
    a_local = centred_sum((a_norm * qf)[:, None], span)[:, 0]
    a_local = np.where(count > 0, a_local / np.maximum(count, 1.0), a_global)
    a_rest = a_global + np.clip(a_local - a_global, -ACCEL_BIAS_WANDER * a_global,
                                ACCEL_BIAS_WANDER * a_global)
    dg = np.linalg.norm(g_mean - g_rest, axis=1)
    da = np.abs(a_norm - a_rest)
    dg_thr = max(6.0 * math.sqrt(g_ref / win), 0.2 * DEG)
    da_thr = np.maximum(6.0 * math.sqrt(a_ref / win), 0.02 * a_rest)
    ratio = np.maximum.reduce([g_var_t / g_thr, a_var_t / a_thr, dg / dg_thr, da / da_thr])
    if gnss_ratio is not None:
        ratio = np.where(np.isfinite(gnss_ratio), np.maximum(ratio, gnss_ratio), ratio)
    still = ratio <= 1.0
    periods = []
    for a, b in runs(still):
        t0, t1 = float(centre_t[a]), float(centre_t[b - 1])
        if t1 - t0 < min_duration_s:
            continue
        # a window is tested on all its samples: a still first (last) window means the log
        # starts (ends) at rest, not half a window later (earlier); issue 10: a solution that
        # starts at its first sample should find the rest it starts in
        if a == 0:
            t0 = float(imu.time_s[0])
        if b == len(still):  # the last window ends within a hop of the last sample
            t1 = float(imu.time_s[-1])
        conf = float(np.clip(1.0 - np.mean(ratio[a:b]) ** 2, 0.0, 1.0))
        periods.append(StationaryPeriod(t0, t1, conf if have_gnss else 0.8 * conf))
    return periods
