"""Initial alignment: stationary detection, levelling, heading, initial sensor errors and noise.

Frames and units follow :mod:`insproc`: body FRD, navigation NED, radians, SI, seconds.

The steps, in the order :func:`align` runs them:

1. :func:`detect_stationary` finds the periods at rest from the IMU (and GNSS speed);
2. levelling: roll and pitch from the mean specific force over the chosen window;
3. heading, from the best source the log has (dual-antenna GNSS, magnetometer with the World
   Magnetic Model declination, gyrocompassing, or in-motion alignment from GNSS velocity with a
   bank of yaw hypotheses), or from the user;
4. gyro bias (Earth rate removed), noise densities and, on long windows, an Allan deviation;
5. checks: residual gravity, units and mounting, the onboard estimator, the first GNSS motion.

No file I/O here: the CLI reads the log and prints :func:`format_alignment`.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.stats import chi2

from ..config import G0, ImuModel
from ..errors import InsprocError
from ..log import GnssData, ImuData, Log, MagData
from ..nav import earth
from ..nav.attitude import (
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    rotation_from_euler,
    wrap_angle,
)

DEG = math.pi / 180.0
HEADING_SOURCES = ("auto", "gnss-dual", "mag", "gyrocompass", "motion", "course")

#: gyrocompassing is refused when its predicted heading sigma exceeds this, rad
GYROCOMPASS_MAX_SIGMA = 10.0 * DEG
#: per-axis noise std of an IMU at rest, rad/s and m/s^2: (floor, cap) for stationary detection
GYRO_REST_STD = (1e-5, 0.05)
ACCEL_REST_STD = (1e-4, 0.5)
#: the window chosen by default is the first stationary period at least this long, s
ALIGN_MIN_WINDOW_S = 10.0
#: GNSS speed below which the vehicle may be at rest, m/s
STATIONARY_MAX_SPEED = 0.3
#: a window at least this long gets an Allan deviation fit, s
ALLAN_MIN_WINDOW_S = 60.0
#: measured noise that differs from the configured model by more than this factor is reported
PRESET_MISMATCH_FACTOR = 3.0
#: horizontal speed from which the in-motion alignment counts the vehicle as moving, m/s
MOTION_MIN_SPEED = 1.0
#: in-motion alignment is reported once its heading sigma stays below this for MOTION_HOLD_S
MOTION_TARGET_SIGMA = 5.0 * DEG
MOTION_HOLD_S = 5.0
#: ... or, failing that, at its best epoch if that is below this
MOTION_MAX_SIGMA = 20.0 * DEG
#: how long after the motion starts the yaw-hypothesis bank runs at most, s
MOTION_MAX_RUN_S = 300.0
#: time-tag uncertainty of GNSS velocity assumed by the in-motion alignment, s
GNSS_TIMING_S = 0.1
#: number of yaw hypotheses in the Gaussian-sum estimator
GSF_HYPOTHESES = 16
#: user heading sigma when --initial-yaw is given without --initial-yaw-sigma, rad
DEFAULT_USER_YAW_SIGMA = 10.0 * DEG


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------

@dataclass
class StationaryPeriod:
    """A period at rest: start and end time (s) and a confidence in 0..1."""

    start_s: float
    end_s: float
    confidence: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass
class Alignment:
    """Initial navigation state and sensor errors.

    ``euler`` (roll, pitch, yaw, rad, body FRD to NED) and ``vel_ned`` (m/s) refer to ``time_s``;
    ``euler_sigma`` are their 1-sigma (rad). Biases are in rad/s and m/s^2 (body axes), noise
    densities in rad/sqrt(s) and m/s/sqrt(s), bias instabilities (Allan fit) in rad/s and m/s^2.
    """

    time_s: float
    euler: np.ndarray
    euler_sigma: np.ndarray
    heading_source: str
    stationary_periods: list[StationaryPeriod]
    window: tuple[float, float] | None
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    gyro_bias_sigma: np.ndarray
    accel_bias_sigma: np.ndarray
    gyro_arw_rad_sqrt_s: float | None
    accel_vrw_m_s_sqrt_s: float | None
    stationary: bool
    vel_ned: np.ndarray
    gyro_bias_instability_rad_s: float | None = None
    accel_bias_instability_m_s2: float | None = None
    lla: np.ndarray | None = None  #: position used (lat rad, lon rad, h m), None if unknown
    gravity_residual_m_s2: float | None = None  #: |mean specific force| - normal gravity
    heading_note: str = ""  #: how the heading was obtained, one line
    warnings: list[str] = field(default_factory=list)
    reference_difference: dict = field(default_factory=dict)

    def to_json_dict(self) -> dict:
        """Plain-JSON view; units in the key names, angles in degrees."""
        def opt(x):
            return None if x is None else float(x)

        return {
            "time_s": float(self.time_s),
            "roll_deg": float(np.degrees(self.euler[0])),
            "pitch_deg": float(np.degrees(self.euler[1])),
            "yaw_deg": float(np.degrees(self.euler[2])),
            "sigma_roll_deg": float(np.degrees(self.euler_sigma[0])),
            "sigma_pitch_deg": float(np.degrees(self.euler_sigma[1])),
            "sigma_yaw_deg": float(np.degrees(self.euler_sigma[2])),
            "heading_source": self.heading_source,
            "heading_note": self.heading_note,
            "stationary": bool(self.stationary),
            "vel_ned_m_s": [float(v) for v in self.vel_ned],
            "lat_deg": None if self.lla is None else float(np.degrees(self.lla[0])),
            "lon_deg": None if self.lla is None else float(np.degrees(self.lla[1])),
            "height_m": None if self.lla is None else float(self.lla[2]),
            "stationary_periods": [[float(p.start_s), float(p.end_s)]
                                   for p in self.stationary_periods],
            "stationary_confidence": [float(p.confidence) for p in self.stationary_periods],
            "window_s": None if self.window is None else [float(w) for w in self.window],
            "gyro_bias_rad_s": [float(v) for v in self.gyro_bias],
            "gyro_bias_sigma_rad_s": [float(v) for v in self.gyro_bias_sigma],
            "accel_bias_m_s2": [float(v) for v in self.accel_bias],
            "accel_bias_sigma_m_s2": [float(v) for v in self.accel_bias_sigma],
            "gyro_arw_rad_sqrt_s": opt(self.gyro_arw_rad_sqrt_s),
            "accel_vrw_m_s_sqrt_s": opt(self.accel_vrw_m_s_sqrt_s),
            "gyro_bias_instability_rad_s": opt(self.gyro_bias_instability_rad_s),
            "accel_bias_instability_m_s2": opt(self.accel_bias_instability_m_s2),
            "gravity_residual_m_s2": opt(self.gravity_residual_m_s2),
            "warnings": list(self.warnings),
            "reference_difference": dict(self.reference_difference),
        }

    @classmethod
    def from_json_dict(cls, d: dict) -> Alignment:
        """Inverse of :meth:`to_json_dict`; raises InsprocError naming a missing key."""
        required = ["time_s", "roll_deg", "pitch_deg", "yaw_deg", "sigma_roll_deg",
                    "sigma_pitch_deg", "sigma_yaw_deg", "heading_source", "gyro_bias_rad_s",
                    "accel_bias_m_s2"]
        missing = [k for k in required if k not in d]
        if missing:
            raise InsprocError(
                f"alignment file lacks {', '.join(missing)}; write it with `insproc align LOG -o FILE`")

        def vec(key, default):
            v = d.get(key)
            return np.asarray(default if v is None else v, dtype=float)

        def opt(key):
            v = d.get(key)
            return None if v is None else float(v)

        periods = d.get("stationary_periods") or []
        conf = d.get("stationary_confidence") or [1.0] * len(periods)
        lla = None
        if d.get("lat_deg") is not None and d.get("lon_deg") is not None:
            lla = np.array([math.radians(d["lat_deg"]), math.radians(d["lon_deg"]),
                            float(d.get("height_m") or 0.0)])
        window = d.get("window_s")
        return cls(
            time_s=float(d["time_s"]),
            euler=np.radians([d["roll_deg"], d["pitch_deg"], d["yaw_deg"]]),
            euler_sigma=np.radians([d["sigma_roll_deg"], d["sigma_pitch_deg"], d["sigma_yaw_deg"]]),
            heading_source=str(d["heading_source"]),
            heading_note=str(d.get("heading_note", "")),
            stationary_periods=[StationaryPeriod(float(a), float(b), float(c))
                                for (a, b), c in zip(periods, conf)],
            window=None if window is None else (float(window[0]), float(window[1])),
            gyro_bias=vec("gyro_bias_rad_s", np.zeros(3)),
            accel_bias=vec("accel_bias_m_s2", np.zeros(3)),
            gyro_bias_sigma=vec("gyro_bias_sigma_rad_s", np.zeros(3)),
            accel_bias_sigma=vec("accel_bias_sigma_m_s2", np.zeros(3)),
            gyro_arw_rad_sqrt_s=opt("gyro_arw_rad_sqrt_s"),
            accel_vrw_m_s_sqrt_s=opt("accel_vrw_m_s_sqrt_s"),
            gyro_bias_instability_rad_s=opt("gyro_bias_instability_rad_s"),
            accel_bias_instability_m_s2=opt("accel_bias_instability_m_s2"),
            gravity_residual_m_s2=opt("gravity_residual_m_s2"),
            stationary=bool(d.get("stationary", True)),
            vel_ned=vec("vel_ned_m_s", np.zeros(3)),
            lla=lla,
            warnings=list(d.get("warnings", [])),
            reference_difference=dict(d.get("reference_difference", {})),
        )


# --------------------------------------------------------------------------------------------
# Stationary detection
# --------------------------------------------------------------------------------------------

def _window_stats(x: np.ndarray, win: int, hop: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance (per axis) of the windows of ``win`` consecutive rows of ``x`` that
    start every ``hop`` rows.

    Cumulative sums of the data minus a median (which keeps the sums well conditioned).
    """
    x = x - np.median(x[::hop], axis=0)
    starts = np.arange(0, len(x) - win + 1, hop)
    c1 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    c2 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, axis=0)])
    s1 = c1[starts + win] - c1[starts]
    s2 = c2[starts + win] - c2[starts]
    mean = s1 / win
    var = np.maximum(s2 / win - mean * mean, 0.0) * win / max(win - 1, 1)
    return mean, var


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [a, b) of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _gnss_velocity(gnss: GnssData) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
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


def _quantization_variance(x: np.ndarray) -> float:
    """Variance of one quantization step (q^2/12, largest axis) of integer-count data; tiny
    for unquantized floats. Noise-free simulator logs move only by whole counts."""
    d = np.abs(np.diff(x[: min(len(x), 200_000)], axis=0))
    q = [float(col[col > 0].min()) if (col > 0).any() else 0.0 for col in d.T]
    return max(q) ** 2 / 12.0


#: how far (rad/s per axis) the at-rest gyro reading may wander over a log: several sigma of a
#: consumer MEMS bias drift
GYRO_BIAS_WANDER = 0.5 * DEG
#: how well normal gravity (Somigliana, with height) matches the local gravity, m/s^2
GRAVITY_MODEL_SIGMA = 1e-3
#: ... and the specific-force magnitude at rest by at most this fraction of itself
ACCEL_BIAS_WANDER = 0.05


def _centred_sum(x: np.ndarray, half: int) -> np.ndarray:
    """Sum of the rows of ``x`` (N, k) within ``half`` rows either side of each row."""
    c = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    idx = np.arange(len(x))
    return c[np.minimum(idx + half + 1, len(x))] - c[np.maximum(idx - half, 0)]


def detect_stationary(imu: ImuData, gnss: GnssData | None = None,
                      min_duration_s: float = 2.0) -> list[StationaryPeriod]:
    """Periods at rest, from sliding-window IMU statistics and, when present, GNSS speed.

    Each centred window of about 0.5 s (at least 5 samples) is tested for: gyro variance and
    specific-force variance (chi-square test against the noise level), the gyro mean staying at
    its at-rest value (bias plus Earth rate), and the specific-force magnitude staying at its
    at-rest value. The noise level is estimated from the quietest 5 % of windows, corrected for
    the bias of a low percentile of a chi-square statistic, so the thresholds follow the IMU at
    hand. GNSS speed above 0.3 m/s (or 3 sigma) marks motion. Runs of at-rest samples at least
    ``min_duration_s`` long are returned with a confidence in 0..1 (how far below the
    thresholds the statistics stayed; lower without GNSS to confirm).
    """
    n = len(imu)
    if n < 10:
        return []
    gyro, accel = imu.rates()
    rate = imu.rate_hz
    win = int(max(5, round(0.5 * rate)))
    if n < 2 * win:
        return []
    hop = max(1, win // 4)
    g_mean, g_var = _window_stats(gyro, win, hop)
    a_mean, a_var = _window_stats(accel, win, hop)
    a_offset = np.median(accel[::hop], axis=0)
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
    g_floor = max(GYRO_REST_STD[0] ** 2, _quantization_variance(gyro))
    a_floor = max(ACCEL_REST_STD[0] ** 2, _quantization_variance(accel))
    g_ref = float(np.clip(np.percentile(g_var_t, 5) / low, 3 * g_floor, 3 * GYRO_REST_STD[1] ** 2))
    a_ref = float(np.clip(np.percentile(a_var_t, 5) / low, 3 * a_floor,
                          3 * ACCEL_REST_STD[1] ** 2))
    g_thr, a_thr = g_ref * high, a_ref * high
    quiet = (g_var_t <= g_thr) & (a_var_t <= a_thr)
    if not quiet.any():
        return []
    # The at-rest gyro reading is bias plus Earth rate, and a MEMS bias wanders by a fair part
    # of a deg/s over minutes: compare each window with the quiet windows around it (+-10 s),
    # not with one value for the whole log.
    span = max(1, int(round(10.0 * rate / hop)))
    qf = quiet.astype(float)
    count = _centred_sum(qf[:, None], span)[:, 0]
    local = _centred_sum(g_mean * qf[:, None], span)
    g_global = np.median(g_mean[quiet], axis=0)
    g_local = np.where(count[:, None] > 0, local / np.maximum(count, 1.0)[:, None], g_global)
    # a bias wanders, but not by more than this: a steady turn is not a bias
    g_rest = g_global + np.clip(g_local - g_global, -GYRO_BIAS_WANDER, GYRO_BIAS_WANDER)
    a_norm = np.linalg.norm(a_mean, axis=1)
    a_global = np.median(a_norm[quiet])
    # so does an accelerometer bias (tens of mg for a consumer part): the at-rest specific-force
    # magnitude is also taken locally, within the same limit of wander
    a_local = _centred_sum((a_norm * qf)[:, None], span)[:, 0]
    a_local = np.where(count > 0, a_local / np.maximum(count, 1.0), a_global)
    a_rest = a_global + np.clip(a_local - a_global, -ACCEL_BIAS_WANDER * a_global,
                                ACCEL_BIAS_WANDER * a_global)
    dg = np.linalg.norm(g_mean - g_rest, axis=1)
    da = np.abs(a_norm - a_rest)
    dg_thr = max(6.0 * math.sqrt(g_ref / win), 0.2 * DEG)
    da_thr = np.maximum(6.0 * math.sqrt(a_ref / win), 0.02 * a_rest)
    ratio = np.maximum.reduce([g_var_t / g_thr, a_var_t / a_thr, dg / dg_thr, da / da_thr])
    centre_t = imu.time_s[np.arange(len(ratio)) * hop + win // 2]
    have_gnss = False
    if gnss is not None:
        gv = _gnss_velocity(gnss)
        if gv is not None:
            t_g, v_g, s_g = gv
            speed = np.linalg.norm(v_g, axis=1)
            thr = np.maximum(STATIONARY_MAX_SPEED, 3.0 * np.linalg.norm(s_g, axis=1))
            inside = (centre_t >= t_g[0]) & (centre_t <= t_g[-1])
            ratio = np.where(inside, np.maximum(ratio, np.interp(centre_t, t_g, speed / thr)), ratio)
            have_gnss = bool(inside.any())
    still = ratio <= 1.0
    periods = []
    for a, b in _runs(still):
        t0, t1 = float(centre_t[a]), float(centre_t[b - 1])
        if t1 - t0 < min_duration_s:
            continue
        conf = float(np.clip(1.0 - np.mean(ratio[a:b]) ** 2, 0.0, 1.0))
        periods.append(StationaryPeriod(t0, t1, conf if have_gnss else 0.8 * conf))
    return periods


# --------------------------------------------------------------------------------------------
# Noise: Allan deviation
# --------------------------------------------------------------------------------------------

def allan_deviation(rate: np.ndarray, dt: float, points_per_decade: int = 10):
    """Overlapping Allan deviation of a rate signal sampled every ``dt`` seconds.

    ``rate``: (N,) or (N, k). Returns (tau (s), adev (len(tau),) or (len(tau), k)), with cluster
    times from one sample to a third of the record, log-spaced.
    """
    rate = np.asarray(rate, dtype=float)
    squeeze = rate.ndim == 1
    if squeeze:
        rate = rate[:, None]
    n = len(rate)
    theta = np.concatenate([np.zeros((1, rate.shape[1])), np.cumsum(rate - rate.mean(0), 0) * dt])
    m_max = max(1, n // 3)
    ms = np.unique(np.logspace(0, math.log10(m_max), int(points_per_decade * math.log10(m_max)) + 1)
                   .astype(int))
    adev = np.empty((len(ms), rate.shape[1]))
    for i, m in enumerate(ms):
        d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
        adev[i] = np.sqrt(np.mean(d * d, axis=0) / (2.0 * (m * dt) ** 2))
    tau = ms * dt
    return tau, (adev[:, 0] if squeeze else adev)


def fit_allan(tau: np.ndarray, adev: np.ndarray) -> tuple[float, float | None]:
    """White-noise density N (unit*sqrt(s)) and bias instability B (unit) from one Allan curve.

    N: median of adev*sqrt(tau) where the log-log slope is near -1/2 (white noise), else at the
    shortest tau. B: the curve's minimum divided by 0.664 (flicker floor); None when the curve
    is still falling at its longest tau (the record is too short to show it).
    """
    la, lt = np.log(adev), np.log(tau)
    slope = np.gradient(la, lt) if len(tau) > 2 else np.full(len(tau), -0.5)
    white = (slope > -0.75) & (slope < -0.3)
    white[len(tau) // 2:] = False  # the long-tau end is too noisy to fit
    vals = adev * np.sqrt(tau)
    n_white = float(np.median(vals[white])) if white.any() else float(vals[0])
    i_min = int(np.argmin(adev))
    b = float(adev[i_min] / 0.664) if i_min < len(tau) - 2 else None
    return n_white, b


# --------------------------------------------------------------------------------------------
# Heading sources
# --------------------------------------------------------------------------------------------

class _Unavailable(Exception):
    """A heading source that cannot be used; the message says why."""


def _level_matrix(roll: float, pitch: float) -> np.ndarray:
    """Body-to-levelled-frame matrix (the attitude with yaw set to zero)."""
    return rotation_from_euler([roll, pitch, 0.0]).as_matrix()


def _decimal_year(when: _dt.datetime) -> float:
    start = _dt.datetime(when.year, 1, 1, tzinfo=when.tzinfo)
    end = _dt.datetime(when.year + 1, 1, 1, tzinfo=when.tzinfo)
    return when.year + (when - start).total_seconds() / (end - start).total_seconds()


def log_date(log: Log, warnings: list[str]) -> _dt.datetime:
    """UTC date of the log from ``metadata['start_utc']`` (datetime, ISO string or Unix s)."""
    value = log.metadata.get("start_utc")
    try:
        if isinstance(value, _dt.datetime):
            return value
        if isinstance(value, str):
            return _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
        if isinstance(value, (int, float)) and value > 0:
            return _dt.datetime.fromtimestamp(float(value), tz=_dt.timezone.utc)
    except (ValueError, OverflowError, OSError):
        pass
    now = _dt.datetime.now(_dt.timezone.utc)
    warnings.append(f"log has no start date; the magnetic model is evaluated for today "
                    f"({now:%Y-%m-%d}); declination drifts by up to ~0.2 deg/year")
    return now


def magnetic_model(lla: np.ndarray, when: _dt.datetime):
    """World Magnetic Model at ``lla`` (rad, rad, m) and date: (north, east, down field in
    tesla, declination rad, declination sigma rad, model name)."""
    from pygeomag import GeoMag

    year = _decimal_year(when)
    base = min(max(when.year, 2010), 2029)
    gm = GeoMag(base_year=base)
    res = gm.calculate(glat=math.degrees(lla[0]), glon=math.degrees(lla[1]),
                       alt=float(lla[2]) / 1000.0, time=year, allow_date_outside_lifespan=True)
    try:
        d_sigma = math.radians(res.calculate_uncertainty().d)
    except ValueError:  # outside the published error models (before 2015)
        d_sigma = math.radians(math.sqrt(0.3 ** 2 + (5600.0 / max(res.h, 1.0)) ** 2))
    if not (gm.life_span[0] <= year <= gm.life_span[1]):
        d_sigma = math.hypot(d_sigma, 0.5 * DEG)
    field_ned = np.array([res.x, res.y, res.z]) * 1e-9
    return field_ned, math.radians(res.d), d_sigma, gm.model


def _heading_gnss_dual(gnss: GnssData | None, window):
    if gnss is None or gnss.heading_rad is None:
        raise _Unavailable("no dual-antenna GNSS heading in the log")
    sel = (gnss.time_s >= window[0]) & (gnss.time_s <= window[1]) & np.isfinite(gnss.heading_rad)
    if not sel.any():
        raise _Unavailable("no dual-antenna GNSS heading during the stationary window")
    h = gnss.heading_rad[sel]
    yaw = float(np.angle(np.mean(np.exp(1j * h))))
    if gnss.heading_sigma_rad is not None and np.isfinite(gnss.heading_sigma_rad[sel]).any():
        sig = float(np.nanmedian(gnss.heading_sigma_rad[sel]))
    else:
        sig = 1.0 * DEG
    spread = float(np.std(wrap_angle(h - yaw)))
    sig = math.hypot(sig / math.sqrt(sel.sum()), max(spread / math.sqrt(sel.sum()), 0.2 * DEG))
    return yaw, sig, f"dual-antenna GNSS heading, {sel.sum()} epochs", []


def _heading_mag(mag: MagData | None, window, roll, pitch, tilt_sigma, lla, when):
    if mag is None or len(mag) == 0:
        raise _Unavailable("no magnetometer in the log")
    sel = (mag.time_s >= window[0]) & (mag.time_s <= window[1])
    sel &= np.isfinite(mag.field_t).all(axis=1)
    if sel.sum() < 3:
        raise _Unavailable("fewer than 3 magnetometer samples in the stationary window")
    warns = []
    m_b = mag.field_t[sel]
    m_l = _level_matrix(roll, pitch) @ m_b.mean(axis=0)
    h_meas = math.hypot(m_l[0], m_l[1])
    if h_meas <= 0:
        raise _Unavailable("magnetometer reads zero")
    psi_mag = math.atan2(-m_l[1], m_l[0])
    noise = float(np.linalg.norm(m_b.std(axis=0))) / math.sqrt(sel.sum()) / h_meas
    cal = 2.0 * DEG if mag.calibrated else 5.0 * DEG
    if lla is None:
        decl, d_sigma, model = 0.0, 10.0 * DEG, "none"
        warns.append("no GNSS position: magnetic declination taken as 0 (sigma 10 deg)")
        incl_model = None
    else:
        f_ned, decl, d_sigma, model = magnetic_model(lla, when)
        f_model = float(np.linalg.norm(f_ned))
        f_meas = float(np.linalg.norm(m_l))
        incl_model = math.atan2(f_ned[2], math.hypot(f_ned[0], f_ned[1]))
        incl_meas = math.atan2(m_l[2], h_meas)
        ratio = f_meas / f_model
        d_incl = incl_meas - incl_model
        if abs(ratio - 1.0) > 0.25 or abs(d_incl) > 10.0 * DEG:
            warns.append(
                f"magnetometer disagrees with the {model} model: field {f_meas * 1e6:.1f} uT vs "
                f"{f_model * 1e6:.1f} uT, inclination {math.degrees(incl_meas):.1f} deg vs "
                f"{math.degrees(incl_model):.1f} deg; calibrate the compass or choose another "
                "--heading-source")
            # a distorted field tilts the measured horizontal component by about this much
            cal = math.hypot(cal, min(abs(ratio - 1.0) + abs(d_incl), 1.0))
    incl = incl_model if incl_model is not None else math.atan2(m_l[2], h_meas)
    tilt = tilt_sigma * abs(math.tan(incl))  # tilt errors leak into heading through inclination
    sig = math.sqrt(noise ** 2 + cal ** 2 + d_sigma ** 2 + min(tilt, 1.0) ** 2)
    yaw = float(wrap_angle(psi_mag + decl))
    note = (f"magnetometer, {sel.sum()} samples, declination {math.degrees(decl):+.2f} deg "
            f"({model}), {'calibrated' if mag.calibrated else 'uncalibrated'}")
    return yaw, sig, note, warns


def _heading_gyrocompass(w_mean, roll, pitch, lat, gyro_noise, duration, imu_model):
    """Heading from the horizontal Earth rate seen by levelled gyros."""
    if lat is None:
        lat_note = " (latitude unknown, 45 deg assumed)"
        lat = 45.0 * DEG
    else:
        lat_note = ""
    horiz = earth.OMEGA_IE * math.cos(lat)
    noise_of_mean = gyro_noise / math.sqrt(max(duration, 1e-3))
    sig = math.hypot(imu_model.gyro_bias_sigma, noise_of_mean) / horiz
    if sig > GYROCOMPASS_MAX_SIGMA:
        raise _Unavailable(
            f"gyrocompassing would give a heading sigma of {math.degrees(min(sig, math.pi)):.0f} "
            f"deg: gyro bias sigma {imu_model.gyro_bias_sigma / DEG * 3600:.1f} deg/h and noise "
            f"{noise_of_mean / DEG * 3600:.1f} deg/h over {duration:.0f} s vs horizontal Earth "
            f"rate {horiz / DEG * 3600:.1f} deg/h{lat_note}")
    w_l = _level_matrix(roll, pitch) @ w_mean
    yaw = math.atan2(-w_l[1], w_l[0])
    warns = []
    seen = math.hypot(w_l[0], w_l[1])
    if abs(seen - horiz) > 3.0 * math.hypot(imu_model.gyro_bias_sigma, noise_of_mean):
        warns.append(f"gyrocompassing: horizontal rate {seen / DEG * 3600:.2f} deg/h vs Earth rate "
                     f"{horiz / DEG * 3600:.2f} deg/h; the gyro bias may exceed the configured "
                     "sigma, or the vehicle was not still")
    return float(yaw), sig, f"gyrocompassing over {duration:.0f} s{lat_note}", warns


# --------------------------------------------------------------------------------------------
# In-motion alignment: Gaussian sum of yaw hypotheses
# --------------------------------------------------------------------------------------------

@njit(cache=True)
def _level_quat(f_b, c_nb, acc_n, psi):
    """Quaternion with yaw ``psi`` whose tilt puts ``f_b`` minus the known acceleration
    ``acc_n`` (expressed in body through ``c_nb``) along the at-rest specific force."""
    fc = f_b - c_nb.T @ acc_n
    roll = math.atan2(-fc[1], -fc[2])
    pitch = math.atan2(fc[0], math.sqrt(fc[1] * fc[1] + fc[2] * fc[2]))
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    qz = np.array([math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)])
    return quat_multiply(qz, np.array([cr * cp, sr * cp, cr * sp, -sr * sp]))


@njit(cache=True)
def _gsf_kernel(t_imu, gyro, accel, dt, acc_nav, t_gnss, vel_gnss, var_gnss, f0_b, gyro_bias,
                w_ie_n, n_hyp, tilt_sigma0, q_vel, q_tilt, q_yaw):
    """Run a bank of ``n_hyp`` yaw hypotheses over the IMU samples from ``t_gnss[0]``.

    Each hypothesis integrates its own attitude quaternion from the gyros and carries a small
    error-state EKF over (vN, vE, tilt error N, tilt error E, yaw error), predicted with the
    specific force rotated by its attitude and updated with GNSS horizontal velocity; the
    hypotheses are weighted by the likelihood of their innovations. Modelling the tilt errors
    matters: under a constant acceleration a yaw error and a tilt error look alike, and only
    the filter's covariance keeps track of which combination the data has pinned down. No
    assumption links the velocity to the nose direction.

    Each hypothesis starts levelled on ``f0_b`` (specific force at the start) with the initial
    GNSS acceleration ``acc_nav`` compensated through its own yaw; ``tilt_sigma0`` (rad) is the
    initial tilt sigma. Process noise: velocity ``q_vel`` (m/s/sqrt(s)), tilt ``q_tilt`` and
    yaw ``q_yaw`` (rad/sqrt(s)).

    Returns, per GNSS epoch and hypothesis: yaw, yaw variance, log weight, roll, pitch.
    """
    m = len(t_gnss)
    out_yaw = np.full((m, n_hyp), np.nan)
    out_pyy = np.full((m, n_hyp), np.nan)
    out_logw = np.full((m, n_hyp), np.nan)
    out_roll = np.full((m, n_hyp), np.nan)
    out_pitch = np.full((m, n_hyp), np.nan)
    quats = np.zeros((n_hyp, 4))
    x = np.zeros((n_hyp, 2))
    P = np.zeros((n_hyp, 5, 5))
    dv_sum = np.zeros((n_hyp, 3))
    logw = np.full(n_hyp, -math.log(n_hyp))
    i0 = 0
    while i0 < len(t_imu) - 1 and t_imu[i0] < t_gnss[0]:
        i0 += 1
    for k in range(n_hyp):
        psi = 2.0 * math.pi * k / n_hyp - math.pi
        q = _level_quat(f0_b, np.eye(3), np.zeros(3), psi)
        for _ in range(3):
            q = _level_quat(f0_b, quat_to_dcm(q), acc_nav[i0], psi)
        quats[k] = q
        x[k, 0] = vel_gnss[0, 0]
        x[k, 1] = vel_gnss[0, 1]
        P[k, 0, 0] = var_gnss[0, 0]
        P[k, 1, 1] = var_gnss[0, 1]
        P[k, 2, 2] = tilt_sigma0 ** 2
        P[k, 3, 3] = tilt_sigma0 ** 2
        P[k, 4, 4] = (math.pi / n_hyp) ** 2
    j = 1  # next GNSS epoch
    i = i0
    n = len(t_imu)
    t_last = t_gnss[0]
    while i < n and j < m:
        h = dt[i]
        for k in range(n_hyp):
            c = quat_to_dcm(quats[k])
            w = gyro[i] - gyro_bias - c.T @ w_ie_n
            dv = c @ accel[i] * h
            quats[k] = quat_normalize(quat_multiply(quats[k], quat_from_rotvec(w * h)))
            x[k, 0] += dv[0]
            x[k, 1] += dv[1]
            dv_sum[k] += dv
        if i + 1 >= n or t_imu[i + 1] > t_gnss[j]:
            big_t = t_imu[i] - t_last
            t_last = t_imu[i]
            for k in range(n_hyp):
                # transition over the interval: velocity error += phi x sum(dv) (exact, since
                # the velocity errors do not feed back into the attitude errors)
                F = np.eye(5)
                d = dv_sum[k]
                F[0, 3] = d[2]
                F[0, 4] = -d[1]
                F[1, 2] = -d[2]
                F[1, 4] = d[0]
                Pk = F @ P[k] @ F.T
                Pk[0, 0] += q_vel * q_vel * big_t
                Pk[1, 1] += q_vel * q_vel * big_t
                Pk[2, 2] += q_tilt * q_tilt * big_t
                Pk[3, 3] += q_tilt * q_tilt * big_t
                Pk[4, 4] += q_yaw * q_yaw * big_t
                dv_sum[k, :] = 0.0
                nu0 = vel_gnss[j, 0] - x[k, 0]
                nu1 = vel_gnss[j, 1] - x[k, 1]
                s00 = Pk[0, 0] + var_gnss[j, 0]
                s11 = Pk[1, 1] + var_gnss[j, 1]
                s01 = Pk[0, 1]
                det = s00 * s11 - s01 * s01
                i00, i11, i01 = s11 / det, s00 / det, -s01 / det
                K = np.empty((5, 2))
                for r in range(5):
                    K[r, 0] = Pk[r, 0] * i00 + Pk[r, 1] * i01
                    K[r, 1] = Pk[r, 0] * i01 + Pk[r, 1] * i11
                dxs = K[:, 0] * nu0 + K[:, 1] * nu1
                x[k, 0] += dxs[0]
                x[k, 1] += dxs[1]
                KH = np.zeros((5, 5))
                for r in range(5):
                    KH[r, 0] = K[r, 0]
                    KH[r, 1] = K[r, 1]
                Pn = (np.eye(5) - KH) @ Pk
                P[k] = 0.5 * (Pn + Pn.T)
                # apply the attitude error as a rotation in the navigation frame and reset it
                qc = quat_from_rotvec(dxs[2:5])
                quats[k] = quat_normalize(quat_multiply(qc, quats[k]))
                md = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i01 * nu0 + i11 * nu1)
                logw[k] += -0.5 * md - 0.5 * math.log(det)
            lmax = logw.max()
            tot = 0.0
            for k in range(n_hyp):
                tot += math.exp(logw[k] - lmax)
            for k in range(n_hyp):
                logw[k] = max(logw[k] - lmax - math.log(tot), math.log(1e-6))
            for k in range(n_hyp):
                q = quats[k]
                out_yaw[j, k] = math.atan2(2.0 * (q[0] * q[3] + q[1] * q[2]),
                                           1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]))
                out_roll[j, k] = math.atan2(2.0 * (q[0] * q[1] + q[2] * q[3]),
                                            1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
                out_pitch[j, k] = math.asin(max(-1.0, min(1.0, 2.0 * (q[0] * q[2] - q[3] * q[1]))))
                out_pyy[j, k] = P[k, 4, 4]
                out_logw[j, k] = logw[k]
            j += 1
        i += 1
    return out_yaw, out_pyy, out_logw, out_roll, out_pitch


@dataclass
class _MotionResult:
    time_s: float
    euler: np.ndarray
    euler_sigma: np.ndarray
    vel_ned: np.ndarray
    note: str
    warnings: list[str]


def _motion_alignment(imu: ImuData, gnss: GnssData | None, t_start: float,
                      gyro_bias: np.ndarray, gyro_bias_sigma: float, lat: float,
                      imu_model: ImuModel, gyro_noise: float | None) -> _MotionResult:
    """Attitude at a moving epoch from the Gaussian sum of yaw hypotheses (see _gsf_kernel).

    ``gyro_bias`` (rad/s) is removed from the gyros; ``gyro_bias_sigma`` (rad/s) is what is
    left unknown of it (the preset sigma when no stationary window measured it).
    """
    gv = _gnss_velocity(gnss) if gnss is not None else None
    if gv is None:
        raise _Unavailable("no GNSS velocity for in-motion alignment")
    t_g, v_g, s_g = gv
    speed_h = np.hypot(v_g[:, 0], v_g[:, 1])
    moving = np.flatnonzero((t_g >= t_start) & (speed_h > MOTION_MIN_SPEED))
    if not len(moving):
        raise _Unavailable(f"GNSS shows no motion above {MOTION_MIN_SPEED} m/s after "
                           f"t={t_start:.1f} s")
    t_move = t_g[moving[0]]
    # start a few seconds before the motion (the hypotheses need no motion to start) or at t_start
    sel = (t_g >= max(t_start, t_move - 5.0, imu.time_s[0])) & (t_g <= t_move + MOTION_MAX_RUN_S)
    sel &= t_g <= imu.time_s[-1]
    t_gs, v_gs, s_gs = t_g[sel], v_g[sel], s_g[sel]
    if len(t_gs) < 5:
        raise _Unavailable("fewer than 5 GNSS epochs overlap the IMU during the motion")
    gyro, accel = imu.rates()
    dt = imu.sample_intervals()
    i0 = max(int(np.searchsorted(imu.time_s, t_gs[0])) - 1, 0)
    i1 = int(np.searchsorted(imu.time_s, t_gs[-1])) + 1
    t_i, g_i, a_i, dt_i = imu.time_s[i0:i1], gyro[i0:i1], accel[i0:i1], dt[i0:i1]
    # GNSS acceleration over about one second, for the tilt correction of the AHRS
    span = max(1, int(round(0.5 / max(np.median(np.diff(t_gs)), 1e-3))))
    idx = np.arange(len(t_gs))
    lo, hi = np.maximum(idx - span, 0), np.minimum(idx + span, len(t_gs) - 1)
    acc_g = (v_gs[hi] - v_gs[lo]) / np.maximum(t_gs[hi] - t_gs[lo], 1e-3)[:, None]
    acc_nav = np.stack([np.interp(t_i, t_gs, acc_g[:, k]) for k in range(3)], axis=1)
    # specific force over the first half second, levelled per hypothesis in the kernel
    nf = min(len(a_i), max(1, int(round(0.5 * imu.rate_hz))))
    f0_b = a_i[:nf].mean(axis=0)
    # Process noise. Velocity (m/s/sqrt(s)): accelerometer noise, with a floor for vibration
    # and GNSS timing; tilt and yaw (rad/sqrt(s)): gyro noise plus the unknown gyro bias,
    # whose angle error grows like sigma*t, approximated by a random walk matched at ~30 s.
    q_vel = max(3.0 * imu_model.accel_vrw, 0.3)
    arw = max(gyro_noise or imu_model.gyro_arw, imu_model.gyro_arw)
    q_att = math.sqrt(arw ** 2 + gyro_bias_sigma ** 2 * 30.0)
    tilt_sigma0 = math.hypot(imu_model.accel_bias_sigma / G0, 2.0 * DEG)
    w_ie_n = np.asarray(earth.earth_rate_ned(lat))
    # GNSS velocity is time-tagged to within ~0.1 s on small receivers: under acceleration that
    # is a velocity error the filter must not read as a yaw or tilt error
    var = s_gs[:, :2] ** 2 + (GNSS_TIMING_S * np.abs(acc_g[:, :2])) ** 2
    yaw, pyy, logw, roll, pitch = _gsf_kernel(
        t_i, np.ascontiguousarray(g_i), np.ascontiguousarray(a_i), dt_i, acc_nav, t_gs,
        np.ascontiguousarray(v_gs[:, :2]), np.ascontiguousarray(var), f0_b,
        np.asarray(gyro_bias, dtype=float), w_ie_n, GSF_HYPOTHESES, tilt_sigma0, q_vel, q_att,
        q_att)
    w = np.exp(logw)
    w /= np.nansum(w, axis=1, keepdims=True)
    mean_yaw = np.angle(np.nansum(w * np.exp(1j * yaw), axis=1))
    spread = wrap_angle(yaw - mean_yaw[:, None])
    sig_yaw = np.sqrt(np.nansum(w * (pyy + spread ** 2), axis=1))
    valid = np.isfinite(logw).all(axis=1)
    sig_yaw[~valid] = np.inf
    # the heading is only trusted once the vehicle has moved: some velocity change since start
    dv_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(v_gs[:, :2], axis=0),
                                                            axis=1))])
    good = (sig_yaw < MOTION_TARGET_SIGMA) & (dv_cum > 2.0)
    choice = None
    for a, b in _runs(good):
        if t_gs[b - 1] - t_gs[a] >= MOTION_HOLD_S:
            choice = int(np.searchsorted(t_gs, t_gs[a] + MOTION_HOLD_S))
            break
    warns = []
    if choice is None:
        cand = np.where(dv_cum > 2.0, sig_yaw, np.inf)
        best = int(np.argmin(cand))
        if not np.isfinite(cand[best]) or cand[best] > MOTION_MAX_SIGMA:
            best_sig = math.degrees(cand[best]) if np.isfinite(cand[best]) else float("inf")
            raise _Unavailable(
                f"in-motion alignment did not converge (best heading sigma {best_sig:.0f} deg): "
                "the vehicle did not accelerate or turn enough")
        choice = best
        warns.append(f"in-motion heading sigma is {math.degrees(sig_yaw[best]):.1f} deg (target "
                     f"{math.degrees(MOTION_TARGET_SIGMA):.0f} deg): the motion was gentle")
    wk = w[choice]
    r = float(np.nansum(wk * roll[choice]))
    p = float(np.nansum(wk * pitch[choice]))
    tilt_spread = math.sqrt(float(np.nansum(wk * ((roll[choice] - r) ** 2
                                                  + (pitch[choice] - p) ** 2))))
    tilt_sig = math.sqrt((imu_model.accel_bias_sigma / G0) ** 2 + (1.0 * DEG) ** 2
                         + tilt_spread ** 2)
    note = (f"in-motion alignment from GNSS velocity: {GSF_HYPOTHESES} yaw hypotheses, "
            f"converged {t_gs[choice] - t_move:.1f} s after the motion started at t={t_move:.1f} s")
    return _MotionResult(
        time_s=float(t_gs[choice]),
        euler=np.array([r, p, float(mean_yaw[choice])]),
        euler_sigma=np.array([tilt_sig, tilt_sig, float(sig_yaw[choice])]),
        vel_ned=v_gs[choice].copy(), note=note, warnings=warns)


#: course-over-ground heading: track fitted over this long, at least this far, this straight
COURSE_WINDOW_S = 10.0
COURSE_MIN_DISTANCE_M = 8.0
COURSE_MAX_TURN = 5.0 * DEG
COURSE_MIN_SPEED = 0.5
#: how far a wheeled vehicle's track may point from its nose (slip, mounting), 1-sigma
COURSE_CRAB_SIGMA = 3.0 * DEG
COURSE_MAX_SIGMA = 10.0 * DEG


def _course_alignment(imu: ImuData, gnss: GnssData | None, odometry, t_start: float,
                      roll: float, pitch: float, tilt_sigma: float) -> _MotionResult:
    """Heading of a wheeled vehicle from its GNSS track: on a straight stretch the nose points
    along the course over ground (forward, or backward when the odometer says it reverses).

    The track direction is a least-squares line through the fixes of a window of
    ``COURSE_WINDOW_S``; the window must cover ``COURSE_MIN_DISTANCE_M`` and the gyro must show
    less than ``COURSE_MAX_TURN`` of turning in it. Works without GNSS velocity and at walking
    speed, where the Gaussian-sum bank sees too little acceleration.
    """
    if gnss is None:
        raise _Unavailable("no GNSS for a course-over-ground heading")
    ok = gnss.usable()
    t = gnss.time_s[ok]
    t = t[(t >= t_start) & (t <= imu.time_s[-1])]
    if len(t) < 5:
        raise _Unavailable("too few GNSS fixes after the rest period")
    sel = ok & (gnss.time_s >= t_start) & (gnss.time_s <= imu.time_s[-1])
    ned = earth.lla_to_ned(gnss.lla[sel], gnss.lla[sel][0])[:, :2]
    pos_sigma = (float(np.nanmedian(gnss.pos_sigma_ned[sel][:, :2]))
                 if gnss.pos_sigma_ned is not None else 1.5)
    gyro, _ = imu.rates()
    # heading change integrated from the gyro (near-level ground vehicle: body z ~ down)
    turn = np.concatenate([[0.0], np.cumsum(0.5 * (gyro[1:, 2] + gyro[:-1, 2])
                                            * np.diff(imu.time_s))])
    for i in range(len(t)):
        j0 = int(np.searchsorted(t, t[i] - COURSE_WINDOW_S))
        if t[i] - t[j0] < 0.8 * COURSE_WINDOW_S or i - j0 < 4:
            continue
        p = ned[j0:i + 1]
        dist = float(np.hypot(*(p[-1] - p[0])))
        if dist < COURSE_MIN_DISTANCE_M or dist / (t[i] - t[j0]) < COURSE_MIN_SPEED:
            continue
        d_turn = np.interp([t[j0], t[i]], imu.time_s, turn)
        if abs(d_turn[1] - d_turn[0]) > COURSE_MAX_TURN:
            continue
        # principal direction of the fixes, signed by the direction of travel
        centred = p - p.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        axis = vt[0] if vt[0] @ (p[-1] - p[0]) > 0 else -vt[0]
        course = math.atan2(axis[1], axis[0])
        # direction of a line fitted to n points spread over a length L with noise s:
        # sigma ~ s sqrt(12 / n) / L; fixes are time-correlated, so n counts seconds, not fixes
        n_eff = max(2.0, t[i] - t[j0])
        sig = math.hypot(pos_sigma * math.sqrt(12.0 / n_eff) / dist, COURSE_CRAB_SIGMA)
        if sig > COURSE_MAX_SIGMA:
            continue
        reverse = False
        note_dir = "forward (assumed: no odometry)"
        if odometry is not None and len(odometry):
            m = (odometry.time_s >= t[j0]) & (odometry.time_s <= t[i])
            if m.any():
                reverse = float(np.median(odometry.vel_body[m, 0])) < 0.0
                note_dir = "backward (odometry)" if reverse else "forward (odometry)"
        yaw = float(wrap_angle(course + (math.pi if reverse else 0.0)))
        speed = dist / (t[i] - t[j0])
        vel = np.array([axis[0] * speed, axis[1] * speed, 0.0])
        note = (f"course over ground of a {dist:.0f} m straight stretch of GNSS track "
                f"{t[j0]:.1f}-{t[i]:.1f} s, driving {note_dir}")
        return _MotionResult(time_s=float(t[i]), euler=np.array([roll, pitch, yaw]),
                             euler_sigma=np.array([tilt_sigma, tilt_sigma, sig]),
                             vel_ned=vel, note=note, warnings=[])
    raise _Unavailable(f"no straight GNSS track of {COURSE_MIN_DISTANCE_M:.0f} m within "
                       f"{COURSE_WINDOW_S:.0f} s after t={t_start:.1f} s")


# --------------------------------------------------------------------------------------------
# Alignment
# --------------------------------------------------------------------------------------------

def _level_from_specific_force(f: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad) from a mean at-rest specific force in body FRD (m/s^2)."""
    return float(math.atan2(-f[1], -f[2])), float(math.atan2(f[0], math.hypot(f[1], f[2])))


def _accel_bias_along_gravity(f_mean, g_normal, f_noise_mean, imu_model,
                              position_known: bool):
    """Accelerometer bias (body, m/s^2) and per-axis 1-sigma from one attitude at rest: the
    component along the measured specific force is ``|f| - g``; across it nothing is known.
    Without a position (gravity at an assumed latitude and height) nothing is estimated."""
    sigma_h = imu_model.accel_bias_sigma
    if not position_known:
        return np.zeros(3), np.full(3, sigma_h)
    u = np.asarray(f_mean, float) / max(float(np.linalg.norm(f_mean)), 1e-9)
    along = float(np.linalg.norm(f_mean)) - g_normal
    sigma_v = math.sqrt(f_noise_mean ** 2 + (imu_model.accel_scale_sigma * g_normal) ** 2
                        + GRAVITY_MODEL_SIGMA ** 2)
    if sigma_v >= sigma_h:
        return np.zeros(3), np.full(3, sigma_h)
    return along * u, np.sqrt(sigma_h ** 2 * (1.0 - u ** 2) + sigma_v ** 2 * u ** 2)


def _position_near(gnss: GnssData | None, t: float) -> np.ndarray | None:
    """Median of the usable GNSS positions within 30 s of ``t``, else the first usable one."""
    if gnss is None:
        return None
    ok = gnss.usable()
    if not ok.any():
        return None
    near = ok & (np.abs(gnss.time_s - t) < 30.0)
    return np.median(gnss.lla[near if near.any() else ok], axis=0)


def _check_units(gyro: np.ndarray, f_norm: float, roll: float, pitch: float,
                 warnings: list[str]) -> None:
    """Warn about specific force in g or mg, gyro rates in deg/s, and gravity off the z axis."""
    if f_norm > 500.0:
        warnings.append(f"specific force magnitude at rest is {f_norm:.0f}: the accelerometer "
                        "looks like mg, not m/s^2; fix the reader's scaling or convert the log")
    elif f_norm < 2.0:
        warnings.append(f"specific force magnitude at rest is {f_norm:.2f}: the accelerometer "
                        "looks like g, not m/s^2; fix the reader's scaling or convert the log")
    if np.percentile(np.linalg.norm(gyro, axis=1), 99) > 20.0:
        warnings.append("gyro rates above 20 rad/s in 1 % of samples: they look like deg/s, "
                        "not rad/s; fix the reader's scaling or convert the log")
    if abs(roll) > 30.0 * DEG or abs(pitch) > 30.0 * DEG:
        rr = 90.0 * round(math.degrees(roll) / 90.0)
        pp = 90.0 * round(math.degrees(pitch) / 90.0)
        warnings.append(
            f"gravity is far from the body z axis (roll {math.degrees(roll):.0f} deg, pitch "
            f"{math.degrees(pitch):.0f} deg at rest): if the vehicle stood level the IMU is "
            f"mounted rotated; pass --imu-rotation {rr:.0f},{pp:.0f},0")


def _noise_figures(rate: np.ndarray, dt: float, duration: float):
    """White-noise density (unit*sqrt(s)) and bias instability (unit or None) of a stationary
    (N, 3) signal: Allan fit on long windows, sample std * sqrt(dt) otherwise."""
    density = float(np.sqrt(np.mean(rate.var(axis=0))) * math.sqrt(dt))
    if duration < ALLAN_MIN_WINDOW_S or len(rate) < 100:
        return density, None
    tau, adev = allan_deviation(rate, dt)
    fits = [fit_allan(tau, adev[:, k]) for k in range(rate.shape[1])]
    dens = float(np.sqrt(np.mean([f[0] ** 2 for f in fits])))
    bis = [f[1] for f in fits if f[1] is not None]
    return dens, (float(np.sqrt(np.mean(np.square(bis)))) if len(bis) == len(fits) else None)


def _compare_noise(name, measured, configured, unit_factor, unit, warnings):
    if measured is None or configured <= 0:
        return
    if measured < 1e-3 * configured:
        warnings.append(f"no measurable {name} at rest (noise-free simulation or coarse "
                        "quantization): the configured noise is kept")
        return
    ratio = measured / configured
    if ratio > PRESET_MISMATCH_FACTOR:
        warnings.append(f"measured {name} {measured * unit_factor:.3g} {unit} is {ratio:.1f}x the "
                        f"configured {configured * unit_factor:.3g} {unit}: the IMU preset looks "
                        "optimistic; choose a noisier --preset or set it in --config")
    elif ratio < 1.0 / PRESET_MISMATCH_FACTOR:
        warnings.append(f"measured {name} at rest {measured * unit_factor:.3g} {unit} is "
                        f"{1 / ratio:.1f}x below the configured {configured * unit_factor:.3g} "
                        f"{unit}: the preset may be pessimistic (vibration in motion can justify "
                        "it); consider a better --preset or --config")


def _reference_difference(log: Log, t: float, euler: np.ndarray) -> dict:
    ref = log.reference
    if ref is None or ref.euler is None or len(ref) < 2:
        return {}
    ok = np.isfinite(ref.euler).all(axis=1)
    tr, er = ref.time_s[ok], ref.euler[ok]
    if not len(tr) or t < tr[0] - 1.0 or t > tr[-1] + 1.0:
        return {}
    unwrapped = np.unwrap(er, axis=0)
    e = np.array([np.interp(t, tr, unwrapped[:, k]) for k in range(3)])
    d = wrap_angle(euler - e)
    return {"source": ref.name, "time_s": float(t),
            "reference_roll_deg": float(np.degrees(e[0])),
            "reference_pitch_deg": float(np.degrees(e[1])),
            "reference_yaw_deg": float(np.degrees(wrap_angle(e[2]))),
            "roll_deg": float(np.degrees(d[0])), "pitch_deg": float(np.degrees(d[1])),
            "yaw_deg": float(np.degrees(d[2]))}


def _check_first_motion(imu: ImuData, gnss: GnssData | None, t0: float, yaw: float,
                        gyro_bias: np.ndarray, warnings: list[str]) -> None:
    """Warn when the first GNSS course after ``t0`` contradicts the heading (gyro-propagated)."""
    gv = _gnss_velocity(gnss) if gnss is not None else None
    if gv is None:
        return
    t_g, v_g, _ = gv
    fast = np.flatnonzero((t_g > t0) & (t_g < t0 + 120.0) & (np.hypot(v_g[:, 0], v_g[:, 1]) > 2.0))
    if not len(fast) or t_g[fast[0]] > imu.time_s[-1]:
        return
    t1 = t_g[fast[0]]
    course = math.atan2(v_g[fast[0], 1], v_g[fast[0], 0])
    gyro, _ = imu.rates()
    sel = (imu.time_s > t0) & (imu.time_s <= t1)
    dt = imu.sample_intervals()[sel]
    # yaw change about the body z axis: a rough propagation, good enough for a sanity check
    dyaw = float(np.sum((gyro[sel, 2] - gyro_bias[2]) * dt))
    predicted = wrap_angle(yaw + dyaw)
    diff = float(wrap_angle(course - predicted))
    if abs(diff) > 60.0 * DEG:
        warnings.append(
            f"heading {math.degrees(predicted):.0f} deg (propagated to t={t1:.1f} s) differs from "
            f"the first GNSS course {math.degrees(course):.0f} deg by {math.degrees(diff):.0f} deg; "
            "fine for a vehicle that moved sideways or backwards, otherwise the heading source is "
            "wrong (try another --heading-source or --initial-yaw)")


def align(log: Log, imu_model: ImuModel, heading_source: str = "auto",
          initial_yaw: float | None = None, initial_yaw_sigma: float | None = None,
          window: tuple | None = None, ground_vehicle: bool = False) -> Alignment:
    """Align on ``log``; see the module docstring. Angles in radians; ``window`` in seconds.

    ``initial_yaw`` (rad, with ``initial_yaw_sigma``) overrides every heading source.
    ``ground_vehicle``: the vehicle rolls on wheels, nose along its track, so the course over
    ground is a last heading source in ``auto`` (after the in-motion bank).
    Raises InsprocError when no alignment is possible, naming the option that helps.
    """
    if heading_source not in HEADING_SOURCES:
        raise InsprocError(f"unknown heading source '{heading_source}'; choose one of "
                           f"{', '.join(HEADING_SOURCES)}")
    imu = log.imu
    if imu is None or len(imu) < 10:
        raise InsprocError(f"{log.source}: no IMU samples to align on; the log needs an IMU "
                           "stream (check --imu, or enable IMU logging on the vehicle)")
    warnings: list[str] = []
    gyro, accel = imu.rates()
    periods = detect_stationary(imu, log.gnss)
    dt_nom = 1.0 / imu.rate_hz
    if window is not None:
        w0, w1 = float(window[0]), float(window[1])
        if not (w1 > w0):
            raise InsprocError(f"--window {w0},{w1}: the end must be after the start")
        sel = (imu.time_s >= w0) & (imu.time_s <= w1)
        if sel.sum() < 10:
            raise InsprocError(
                f"--window {w0:g},{w1:g}: only {sel.sum()} IMU samples in it (IMU covers "
                f"{imu.time_s[0]:.1f}..{imu.time_s[-1]:.1f} s); choose a window inside the log")
        win = (w0, w1)
        if not any(p.start_s <= 0.5 * (w0 + w1) <= p.end_s for p in periods):
            warnings.append(f"the forced window {w0:g}..{w1:g} s is not detected as stationary")
    elif periods:
        # the first period long enough for a good levelling and bias, else the longest
        long_enough = [p for p in periods if p.duration_s >= ALIGN_MIN_WINDOW_S]
        best = long_enough[0] if long_enough else max(periods, key=lambda p: p.duration_s)
        win = (best.start_s, best.end_s)
    else:
        win = None

    sel = None if win is None else (imu.time_s >= win[0]) & (imu.time_s <= win[1])
    t_ref = win[1] if win is not None else float(imu.time_s[0])
    lla = _position_near(log.gnss, t_ref)
    if lla is None:
        warnings.append("no GNSS position: gravity and Earth rate evaluated at 45 deg latitude, "
                        "sea level")
    lat = float(lla[0]) if lla is not None else 45.0 * DEG
    height = float(lla[2]) if lla is not None else 0.0
    g_normal = float(earth.gravity(lat, height))
    w_ie_n = np.asarray(earth.earth_rate_ned(lat))

    # units and mounting, from the whole log (a window may be missing because of them)
    f_med = np.median(accel[sel] if win is not None else accel, axis=0)
    _check_units(gyro, np.linalg.norm(f_med), *_level_from_specific_force(f_med), warnings)

    if win is None:
        return _align_without_window(log, imu, imu_model, heading_source, initial_yaw,
                                     initial_yaw_sigma, periods, lla, lat, warnings)

    f_w, w_w = accel[sel], gyro[sel]
    duration = float(imu.time_s[sel][-1] - imu.time_s[sel][0]) + dt_nom
    f_mean, w_mean = f_w.mean(axis=0), w_w.mean(axis=0)
    f_norm = float(np.linalg.norm(f_mean))
    roll, pitch = _level_from_specific_force(f_mean)

    # noise figures from the stationary data
    accel_vrw, accel_bi = _noise_figures(f_w, dt_nom, duration)
    gyro_arw, gyro_bi = _noise_figures(w_w, dt_nom, duration)
    _compare_noise("gyro ARW", gyro_arw, imu_model.gyro_arw, 60.0 / DEG, "deg/sqrt(h)", warnings)
    _compare_noise("accel VRW", accel_vrw, imu_model.accel_vrw, 60.0, "m/s/sqrt(h)", warnings)

    # levelling uncertainty: noise of the mean plus the unobservable horizontal accel bias
    f_noise_mean = accel_vrw / math.sqrt(duration)
    tilt_sigma = math.hypot(f_noise_mean, imu_model.accel_bias_sigma) / max(f_norm, 1e-6)
    gravity_residual = f_norm - g_normal
    grav_tol = 3.0 * math.hypot(imu_model.accel_bias_sigma, f_noise_mean) + 0.002 * g_normal
    if lla is not None or abs(gravity_residual) > 0.06:  # without position allow +-0.3 % of g
        if abs(gravity_residual) > grav_tol:
            warnings.append(
                f"mean specific force at rest {f_norm:.4f} m/s^2 vs normal gravity "
                f"{g_normal:.4f} m/s^2 (residual {gravity_residual:+.4f}, tolerance "
                f"{grav_tol:.4f}): accelerometer bias or scale error beyond the preset, or the "
                "vehicle was not at rest")

    # heading
    when = log_date(log, warnings) if (log.mag is not None and heading_source in ("auto", "mag")
                                        and initial_yaw is None) else None
    motion = None
    reasons: list[str] = []
    yaw = yaw_sigma = None
    note = ""
    source = heading_source
    if initial_yaw is not None:
        yaw = float(wrap_angle(initial_yaw))
        yaw_sigma = DEFAULT_USER_YAW_SIGMA if initial_yaw_sigma is None else float(initial_yaw_sigma)
        source, note = "user", "given with --initial-yaw"
    else:
        order = ["gnss-dual", "mag", "gyrocompass", "motion"] + (
            ["course"] if ground_vehicle else []) if heading_source == "auto" \
            else [heading_source]
        gyro_noise = max(gyro_arw, imu_model.gyro_arw)
        # vertical Earth rate is known from roll/pitch alone; remove it for the motion bank
        c_level = _level_matrix(roll, pitch)
        bias_no_heading = w_mean - c_level.T @ np.array([0.0, 0.0, w_ie_n[2]])
        for src in order:
            try:
                if src == "gnss-dual":
                    yaw, yaw_sigma, note, extra = _heading_gnss_dual(log.gnss, win)
                elif src == "mag":
                    yaw, yaw_sigma, note, extra = _heading_mag(log.mag, win, roll, pitch,
                                                               tilt_sigma, lla, when)
                elif src == "gyrocompass":
                    yaw, yaw_sigma, note, extra = _heading_gyrocompass(
                        w_mean, roll, pitch, None if lla is None else lat, gyro_noise, duration,
                        imu_model)
                elif src == "course":
                    motion = _course_alignment(imu, log.gnss, log.odometry, win[1], roll, pitch,
                                               tilt_sigma)
                    yaw, yaw_sigma, note, extra = (motion.euler[2], motion.euler_sigma[2],
                                                   motion.note, motion.warnings)
                else:
                    motion = _motion_alignment(
                        imu, log.gnss, win[1], bias_no_heading,
                        math.hypot(gyro_noise / math.sqrt(duration), earth.OMEGA_IE * math.cos(lat)),
                        lat, imu_model, gyro_arw)
                    yaw, yaw_sigma, note, extra = (motion.euler[2], motion.euler_sigma[2],
                                                   motion.note, motion.warnings)
                source = src
                warnings.extend(extra)
                break
            except _Unavailable as exc:
                reasons.append(f"{src}: {exc}")
        if yaw is None:
            raise InsprocError(f"{log.source}: no heading: " + "; ".join(reasons)
                               + "; pass --initial-yaw DEG (and --initial-yaw-sigma DEG)"
                               + ("" if ground_vehicle else
                                  ", or --vehicle car|rover for a wheeled vehicle (its heading "
                                  "follows its GNSS track)"))
        if heading_source == "auto" and reasons:
            note += " (not used: " + "; ".join(reasons) + ")"

    # gyro bias: mean rate minus Earth rate in body; when the heading is only known later (in
    # motion), the horizontal Earth rate direction is unknown at the window and goes to sigma
    gyro_noise_mean = max(gyro_arw, 1e-12) / math.sqrt(duration)
    if motion is None:
        c_nb = rotation_from_euler([roll, pitch, yaw]).as_matrix()
        gyro_bias = w_mean - c_nb.T @ w_ie_n
        # heading error moves the horizontal Earth rate across the body axes
        heading_part = np.abs(c_nb.T @ np.array([0.0, w_ie_n[0], 0.0])) * min(yaw_sigma, 1.0)
        gyro_bias_sigma = np.sqrt(gyro_noise_mean ** 2 + heading_part ** 2)
    else:
        c_level = _level_matrix(roll, pitch)
        gyro_bias = w_mean - c_level.T @ np.array([0.0, 0.0, w_ie_n[2]])
        cov_n = np.diag([0.5 * w_ie_n[0] ** 2, 0.5 * w_ie_n[0] ** 2, 0.0])
        cov_b = c_level.T @ cov_n @ c_level
        gyro_bias_sigma = np.sqrt(gyro_noise_mean ** 2 + np.diag(cov_b))
    if np.any(np.abs(gyro_bias) > 3.0 * imu_model.gyro_bias_sigma):
        warnings.append(
            f"gyro bias {np.round(gyro_bias / DEG * 3600, 1).tolist()} deg/h exceeds 3x the "
            f"configured sigma {imu_model.gyro_bias_sigma / DEG * 3600:.1f} deg/h; choose a "
            "noisier --preset or set gyro_bias_sigma_deg_h in --config")
    # accelerometer bias: with one attitude only its component along gravity shows, as the
    # specific-force magnitude minus normal gravity (the gravity model is good to ~1e-4 m/s^2;
    # a scale-factor error of the vertical axis mixes in, hence that term of the sigma). The
    # horizontal components are indistinguishable from tilt and keep the configured sigma.
    accel_bias, accel_bias_sigma = _accel_bias_along_gravity(
        f_mean, g_normal, f_noise_mean, imu_model, position_known=lla is not None)

    if motion is None:
        euler = np.array([roll, pitch, yaw])
        euler_sigma = np.array([tilt_sigma, tilt_sigma, yaw_sigma])
        t_al, stationary, vel = float(imu.time_s[sel][-1]), True, np.zeros(3)
        _check_first_motion(imu, log.gnss, t_al, yaw, gyro_bias, warnings)
    else:
        euler, euler_sigma = motion.euler, motion.euler_sigma
        t_al, stationary, vel = motion.time_s, False, motion.vel_ned
    return Alignment(
        time_s=t_al, euler=euler, euler_sigma=euler_sigma, heading_source=source,
        heading_note=note, stationary_periods=periods, window=win, gyro_bias=gyro_bias,
        accel_bias=accel_bias, gyro_bias_sigma=gyro_bias_sigma, accel_bias_sigma=accel_bias_sigma,
        gyro_arw_rad_sqrt_s=gyro_arw, accel_vrw_m_s_sqrt_s=accel_vrw,
        gyro_bias_instability_rad_s=gyro_bi, accel_bias_instability_m_s2=accel_bi,
        stationary=stationary, vel_ned=vel, lla=lla, gravity_residual_m_s2=gravity_residual,
        warnings=warnings, reference_difference=_reference_difference(log, t_al, euler))


def _align_without_window(log, imu, imu_model, heading_source, initial_yaw, initial_yaw_sigma,
                          periods, lla, lat, warnings) -> Alignment:
    """No stationary period: in-motion alignment from GNSS, or levelling on the first second
    with the user's heading."""
    zeros = np.zeros(3)
    if initial_yaw is not None:
        _, accel = imu.rates()
        n1 = min(len(imu), max(10, int(round(imu.rate_hz))))
        roll, pitch = _level_from_specific_force(accel[:n1].mean(axis=0))
        tilt = math.hypot(imu_model.accel_bias_sigma / G0, 5.0 * DEG)
        warnings.append("no stationary period: roll/pitch from the first second assume it was "
                        "unaccelerated (sigma 5 deg); pass --window START,END over a period at "
                        "rest for a better levelling")
        t_al = float(imu.time_s[n1 - 1])
        gv = _gnss_velocity(log.gnss) if log.gnss is not None else None
        vel = zeros if gv is None else np.array([np.interp(t_al, gv[0], gv[1][:, k])
                                                 for k in range(3)])
        euler = np.array([roll, pitch, float(wrap_angle(initial_yaw))])
        sig = np.array([tilt, tilt, DEFAULT_USER_YAW_SIGMA if initial_yaw_sigma is None
                        else float(initial_yaw_sigma)])
        source, note, stationary = "user", "given with --initial-yaw", False
    else:
        if heading_source not in ("auto", "motion"):
            raise InsprocError(
                f"{log.source}: heading source '{heading_source}' needs a stationary period and "
                "none was found; pass --window START,END over a period at rest, or use "
                "--heading-source motion or --initial-yaw DEG")
        try:
            m = _motion_alignment(imu, log.gnss, float(imu.time_s[0]), zeros,
                                  imu_model.gyro_bias_sigma, lat,
                                  imu_model, None)
        except _Unavailable as exc:
            raise InsprocError(
                f"{log.source}: no stationary period and no usable GNSS motion ({exc}); pass "
                "--window START,END over a period at rest, or --initial-yaw DEG") from None
        warnings.extend(m.warnings)
        t_al, euler, sig, vel, note = m.time_s, m.euler, m.euler_sigma, m.vel_ned, m.note
        source, stationary = "motion", False
        warnings.append("no stationary period: gyro bias unknown (zero, configured sigma), "
                        "noise not measured")
    return Alignment(
        time_s=t_al, euler=euler, euler_sigma=sig, heading_source=source, heading_note=note,
        stationary_periods=periods, window=None, gyro_bias=zeros.copy(), accel_bias=zeros.copy(),
        gyro_bias_sigma=np.full(3, imu_model.gyro_bias_sigma),
        accel_bias_sigma=np.full(3, imu_model.accel_bias_sigma),
        gyro_arw_rad_sqrt_s=None, accel_vrw_m_s_sqrt_s=None, stationary=stationary, vel_ned=vel,
        lla=lla, warnings=warnings, reference_difference=_reference_difference(log, t_al, euler))


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------

def format_alignment(al: Alignment) -> str:
    """Readable multi-line terminal report of an alignment."""
    d = np.degrees
    lines = [f"alignment at t = {al.time_s:.3f} s "
             f"({'at rest' if al.stationary else 'moving'})"]
    for name, v, s in zip(("roll", "pitch", "yaw"), al.euler, al.euler_sigma):
        lines.append(f"  {name:<6}{d(v):9.3f} deg   sigma {d(s):7.3f} deg")
    lines.append(f"  heading source: {al.heading_source}" +
                 (f" ({al.heading_note})" if al.heading_note else ""))
    if not al.stationary:
        lines.append("  velocity NED: " + ", ".join(f"{v:.2f}" for v in al.vel_ned) + " m/s")
    if al.lla is not None:
        lines.append(f"  position: {d(al.lla[0]):.6f} deg, {d(al.lla[1]):.6f} deg, "
                     f"{al.lla[2]:.1f} m")
    lines.append("stationary periods:" + ("" if al.stationary_periods else " none"))
    shown = 12
    for p in al.stationary_periods[:shown]:
        mark = "  <- window" if al.window and abs(p.start_s - al.window[0]) < 1e-9 else ""
        lines.append(f"  {p.start_s:9.2f} .. {p.end_s:9.2f} s  ({p.duration_s:7.1f} s, "
                     f"confidence {p.confidence:.2f}){mark}")
    if len(al.stationary_periods) > shown:
        rest = al.stationary_periods[shown:]
        lines.append(f"  ... {len(rest)} more, {sum(p.duration_s for p in rest):.1f} s in all "
                     "(all of them in the JSON)")
    if al.window is not None:
        lines.append(f"window used: {al.window[0]:.2f} .. {al.window[1]:.2f} s")
    lines.append("sensor errors:")
    lines.append("  gyro bias     " + ", ".join(f"{v:+.2f}" for v in al.gyro_bias / DEG * 3600)
                 + " deg/h  (sigma " + ", ".join(f"{v:.2f}" for v in al.gyro_bias_sigma / DEG * 3600)
                 + ")")
    lines.append("  accel bias    " + ", ".join(f"{v * 1e3 / G0:+.2f}" for v in al.accel_bias)
                 + " mg  (sigma " + ", ".join(f"{v * 1e3 / G0:.2f}" for v in al.accel_bias_sigma)
                 + ", only the component along gravity is observable at one attitude)")
    if al.gravity_residual_m_s2 is not None:
        lines.append(f"  gravity residual {al.gravity_residual_m_s2 * 1e3 / G0:+.2f} mg")
    if al.gyro_arw_rad_sqrt_s is not None:
        lines.append(f"  gyro ARW      {al.gyro_arw_rad_sqrt_s / DEG * 60:.4f} deg/sqrt(h)")
    if al.accel_vrw_m_s_sqrt_s is not None:
        lines.append(f"  accel VRW     {al.accel_vrw_m_s_sqrt_s * 60:.4f} m/s/sqrt(h)")
    if al.gyro_bias_instability_rad_s is not None:
        lines.append(f"  gyro bias instability  {al.gyro_bias_instability_rad_s / DEG * 3600:.2f}"
                     " deg/h (Allan)")
    if al.accel_bias_instability_m_s2 is not None:
        lines.append(f"  accel bias instability {al.accel_bias_instability_m_s2 * 1e3 / G0:.3f}"
                     " mg (Allan)")
    rd = al.reference_difference
    if rd:
        lines.append(f"vs onboard estimator ({rd['source']}): roll {rd['roll_deg']:+.2f}, pitch "
                     f"{rd['pitch_deg']:+.2f}, yaw {rd['yaw_deg']:+.2f} deg")
    for w in al.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)
