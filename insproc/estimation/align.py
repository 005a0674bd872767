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

The pieces live in flat modules: :mod:`.stationary` (rest periods), :mod:`.imu_noise`
(Allan deviation, noise figures), :mod:`.levelling`, :mod:`.heading` (dual antenna, magnetometer,
gyrocompass, course) and :mod:`.yaw_bank` (in-motion alignment); this module orchestrates them.

No file I/O here: the CLI reads the log and prints :func:`format_alignment`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import DEG, G0, ImuModel
from ..errors import InsprocError
from ..log import RATE_BLOCK, GnssData, ImuData, Log
from ..nav import earth
from ..nav.attitude import rotation_from_euler, wrap_angle
from .heading import (
    MotionResult,
    Unavailable,
    course_alignment,
    heading_gnss_dual,
    heading_gyrocompass,
    heading_mag,
    log_date,
    magnetic_model,
    turn_at,
)
from .imu_noise import allan_deviation, compare_noise, fit_allan, noise_figures
from .levelling import (
    accel_bias_along_gravity,
    level_from_specific_force,
    level_matrix,
    quasi_static_level,
)
from .stationary import StationaryPeriod, detect_stationary, gnss_velocity
from .yaw_bank import motion_alignment

# names other modules imported from here before the split
__all__ = ["Alignment", "align", "format_alignment", "detect_stationary", "StationaryPeriod",
           "allan_deviation", "fit_allan", "magnetic_model", "log_date"]

HEADING_SOURCES = ("auto", "gnss-dual", "mag", "gyrocompass", "motion", "course")
#: the window chosen by default is the first stationary period at least this long, s
ALIGN_MIN_WINDOW_S = 10.0
#: user heading sigma when --initial-yaw is given without --initial-yaw-sigma, rad
DEFAULT_USER_YAW_SIGMA = 10.0 * DEG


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
    #: time span (s) of the data the heading came from
    heading_span: tuple[float, float] | None = None
    #: every candidate considered (see :func:`align`), plain-JSON dicts, one marked chosen
    candidates: list[dict] = field(default_factory=list)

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
            "heading_span_s": None if self.heading_span is None
            else [float(x) for x in self.heading_span],
            "candidates": [dict(c) for c in self.candidates],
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
            heading_span=None if d.get("heading_span_s") is None
            else (float(d["heading_span_s"][0]), float(d["heading_span_s"][1])),
            candidates=[dict(c) for c in d.get("candidates") or []],
        )


def _position_near(gnss: GnssData | None, t: float) -> np.ndarray | None:
    """Median of the usable GNSS positions within 30 s of ``t``, else the first usable one."""
    if gnss is None:
        return None
    ok = gnss.usable()
    if not ok.any():
        return None
    near = ok & (np.abs(gnss.time_s - t) < 30.0)
    return np.median(gnss.lla[near if near.any() else ok], axis=0)


def _gyro_rate_percentile(imu: ImuData, q: float) -> float:
    """``np.percentile(np.linalg.norm(imu.rates()[0], axis=1), q)``, the same number, with
    the rates converted a block at a time: one float per sample in memory, not the rates."""
    n = len(imu)
    norms = np.empty(n)
    for a in range(0, n, RATE_BLOCK):
        norms[a:a + RATE_BLOCK] = np.linalg.norm(imu.rates(slice(a, a + RATE_BLOCK))[0], axis=1)
    return float(np.percentile(norms, q, overwrite_input=True))


def _check_units(imu: ImuData, f_norm: float, roll: float, pitch: float,
                 warnings: list[str]) -> None:
    """Warn about specific force in g or mg, gyro rates in deg/s, and gravity off the z axis."""
    if f_norm > 500.0:
        warnings.append(f"specific force magnitude at rest is {f_norm:.0f}: the accelerometer "
                        "looks like mg, not m/s^2; fix the reader's scaling or convert the log")
    elif f_norm < 2.0:
        warnings.append(f"specific force magnitude at rest is {f_norm:.2f}: the accelerometer "
                        "looks like g, not m/s^2; fix the reader's scaling or convert the log")
    if _gyro_rate_percentile(imu, 99) > 20.0:
        warnings.append("gyro rates above 20 rad/s in 1 % of samples: they look like deg/s, "
                        "not rad/s; fix the reader's scaling or convert the log")
    if abs(roll) > 30.0 * DEG or abs(pitch) > 30.0 * DEG:
        rr = 90.0 * round(math.degrees(roll) / 90.0)
        pp = 90.0 * round(math.degrees(pitch) / 90.0)
        warnings.append(
            f"gravity is far from the body z axis (roll {math.degrees(roll):.0f} deg, pitch "
            f"{math.degrees(pitch):.0f} deg at rest): if the vehicle stood level the IMU is "
            f"mounted rotated; pass --imu-rotation {rr:.0f},{pp:.0f},0")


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
    gv = gnss_velocity(gnss) if gnss is not None else None
    if gv is None:
        return
    t_g, v_g, _ = gv
    fast = np.flatnonzero((t_g > t0) & (t_g < t0 + 120.0) & (np.hypot(v_g[:, 0], v_g[:, 1]) > 2.0))
    if not len(fast) or t_g[fast[0]] > imu.time_s[-1]:
        return
    t1 = t_g[fast[0]]
    course = math.atan2(v_g[fast[0], 1], v_g[fast[0], 0])
    sel = slice(int(np.searchsorted(imu.time_s, t0, side="right")),
                int(np.searchsorted(imu.time_s, t1, side="right")))  # t0 < time <= t1
    gyro, _ = imu.rates(sel)
    dt = imu.sample_intervals(sel)
    # yaw change about the body z axis: a rough propagation, good enough for a sanity check
    dyaw = float(np.sum((gyro[:, 2] - gyro_bias[2]) * dt))
    predicted = wrap_angle(yaw + dyaw)
    diff = float(wrap_angle(course - predicted))
    if abs(diff) > 60.0 * DEG:
        warnings.append(
            f"heading {math.degrees(predicted):.0f} deg (propagated to t={t1:.1f} s) differs from "
            f"the first GNSS course {math.degrees(course):.0f} deg by {math.degrees(diff):.0f} deg; "
            "fine for a vehicle that moved sideways or backwards, otherwise the heading source is "
            "wrong (try another --heading-source or --initial-yaw)")


#: candidates within this factor (or this margin) of the best heading sigma count as equally
#: good; of those the one the filter starts earliest from wins (more of the log forward)
CHOICE_SIGMA_FACTOR = 1.25
CHOICE_SIGMA_MARGIN = 0.5 * DEG
#: rest periods tried as candidates at most: the longest ones, and always the first and last
MAX_REST_CANDIDATES = 6
#: a motion heading at least this good can overrule a course heading that contradicts it
CONTRADICTION_MAX_SIGMA = 10.0 * DEG
#: the motion bank after a rest starts this long before the rest's detected end, s
MOTION_LEAD_S = 3.0


def align(log: Log, imu_model: ImuModel, heading_source: str = "auto",
          initial_yaw: float | None = None, initial_yaw_sigma: float | None = None,
          window: tuple | None = None, ground_vehicle: bool = False,
          periods: list[StationaryPeriod] | None = None) -> Alignment:
    """Align on ``log``; see the module docstring. Angles in radians; ``window`` in seconds.

    Every candidate is considered: each rest period (levelled there, with the heading from a
    dual antenna, the magnetometer, gyrocompassing, or the motion or track that follows it) and
    the stretches without a rest (the bank of yaw hypotheses from the first sample, the course
    over ground, the magnetometer or dual antenna on a quasi-static stretch). The one with the
    smallest heading sigma wins, not the first in the log; near-ties go to a long rest, then to
    the one the filter starts from earliest. All candidates are listed in ``Alignment.candidates``. When none
    gives a good heading the best wide one is returned with its honest sigma; only a log that
    could never show the heading is refused.

    ``window`` (s) forces the rest period; ``initial_yaw`` (rad, with ``initial_yaw_sigma``)
    overrides every heading source. ``ground_vehicle``: the vehicle rolls on wheels, nose along
    its track, so the course over ground is trusted without turns and with a narrow crab sigma
    (``heading_source="course"`` says the same).
    ``periods``: the log's rest periods when the caller has them already (``detect_stationary(
    log.imu, log.gnss)``, e.g. the ``stationary_periods`` of an earlier alignment of the same
    log): they depend on the samples only, not on ``imu_model``, and are most of the cost of an
    alignment on a long log (a realignment with an identified model redid them).
    Raises InsprocError when no alignment is possible, naming what would make one possible.
    """
    if heading_source not in HEADING_SOURCES:
        raise InsprocError(f"unknown heading source '{heading_source}'; choose one of "
                           f"{', '.join(HEADING_SOURCES)}")
    imu = log.imu
    if imu is None or len(imu) < 10:
        raise InsprocError(f"{log.source}: no IMU samples to align on; the log needs an IMU "
                           "stream (check --imu, or enable IMU logging on the vehicle)")
    warnings: list[str] = []
    if periods is None:
        periods = detect_stationary(imu, log.gnss)
    reasons: dict[str, str] = {}
    # asking for the course says the nose follows the track, as a wheeled vehicle's does
    ground_vehicle = ground_vehicle or heading_source == "course"
    if window is not None:
        w0, w1 = float(window[0]), float(window[1])
        if not (w1 > w0):
            raise InsprocError(f"--window {w0},{w1}: the end must be after the start")
        n_in = int(((imu.time_s >= w0) & (imu.time_s <= w1)).sum())
        if n_in < 10:
            raise InsprocError(
                f"--window {w0:g},{w1:g}: only {n_in} IMU samples in it (IMU covers "
                f"{imu.time_s[0]:.1f}..{imu.time_s[-1]:.1f} s); choose a window inside the log")
        if not any(p.start_s <= 0.5 * (w0 + w1) <= p.end_s for p in periods):
            warnings.append(f"the forced window {w0:g}..{w1:g} s is not detected as stationary")
        cands = _rest_alignments(log, imu_model, (w0, w1), periods, heading_source,
                                 initial_yaw, initial_yaw_sigma, ground_vehicle, warnings,
                                 reasons)
    elif initial_yaw is not None:
        if periods:
            # the user gives the heading: level on the first period long enough for a good
            # levelling and bias, else the longest
            long_enough = [p for p in periods if p.duration_s >= ALIGN_MIN_WINDOW_S]
            best = long_enough[0] if long_enough else max(periods, key=lambda p: p.duration_s)
            cands = _rest_alignments(log, imu_model, (best.start_s, best.end_s), periods,
                                     heading_source, initial_yaw, initial_yaw_sigma,
                                     ground_vehicle, warnings, reasons)
        else:
            cands = [_user_heading_without_rest(log, imu_model, initial_yaw, initial_yaw_sigma,
                                                periods, warnings)]
    else:
        cands = []
        for p in _rest_choice(periods):
            cands += _rest_alignments(log, imu_model, (p.start_s, p.end_s), periods,
                                      heading_source, None, None, ground_vehicle, warnings,
                                      reasons)
        cands += _moving_alignments(log, imu_model, periods, heading_source, ground_vehicle,
                                    warnings, reasons)
        cands = _drop_contradicted(imu, cands, ground_vehicle)
    if not cands:
        raise _no_heading(log, periods, reasons, heading_source, ground_vehicle)
    chosen = _choose(cands)
    others = [c.heading_source for c in cands if c is not chosen]
    if len(cands) > 1:
        chosen.heading_note += (f" (best of {len(cands)} candidates; also considered: "
                                + ", ".join(sorted(set(others))) + ")")
    chosen.candidates = [_candidate_summary(c, c is chosen) for c in
                         sorted(cands, key=_filter_start)]
    return chosen


def _filter_start(al: Alignment) -> float:
    """Where the filter starts from this alignment (see pipeline.initial_state)."""
    if al.stationary and al.window is not None:
        return float(al.window[0])
    return float(al.time_s)


def _choose(cands: list[Alignment]) -> Alignment:
    """Smallest heading sigma. Among near-ties, one levelled on a rest of at least
    ``ALIGN_MIN_WINDOW_S`` (a sound levelling, gyro bias and noise figures; a couple of seconds
    between handling and take-off may not be a rest at all), then the earliest filter start."""
    best = min(float(c.euler_sigma[2]) for c in cands)
    tol = max(best * CHOICE_SIGMA_FACTOR, best + CHOICE_SIGMA_MARGIN)
    pool = [c for c in cands if float(c.euler_sigma[2]) <= tol]

    def short_rest(c):
        return c.window is None or c.window[1] - c.window[0] < ALIGN_MIN_WINDOW_S

    return min(pool, key=lambda c: (short_rest(c), _filter_start(c), float(c.euler_sigma[2])))


def _candidate_summary(al: Alignment, chosen: bool) -> dict:
    span = al.heading_span or ((al.window[0], al.window[1]) if al.window else
                               (al.time_s, al.time_s))
    return {"start_s": float(span[0]), "end_s": float(span[1]), "time_s": float(al.time_s),
            "filter_start_s": _filter_start(al), "heading_source": al.heading_source,
            "yaw_deg": float(np.degrees(al.euler[2])),
            "sigma_yaw_deg": float(np.degrees(al.euler_sigma[2])),
            "stationary": bool(al.stationary),
            "window_s": None if al.window is None else [float(w) for w in al.window],
            "chosen": bool(chosen), "note": al.heading_note}


def _rest_choice(periods: list[StationaryPeriod]) -> list[StationaryPeriod]:
    """The rest periods tried as candidates, in time order."""
    if len(periods) <= MAX_REST_CANDIDATES:
        return list(periods)
    keep = {0, len(periods) - 1}
    for i in sorted(range(len(periods)), key=lambda i: -periods[i].duration_s):
        if len(keep) >= MAX_REST_CANDIDATES:
            break
        keep.add(i)
    return [periods[i] for i in sorted(keep)]


def _no_heading(log, periods, reasons, heading_source, ground_vehicle) -> InsprocError:
    why = "; ".join(f"{k}: {v}" for k, v in reasons.items())
    rest = "" if periods else "no stationary period; "
    if heading_source != "auto":
        return InsprocError(
            f"{log.source}: no heading from '{heading_source}': {rest}{why}; choose another "
            "--heading-source, pass --window START,END over a period at rest, or --initial-yaw "
            "DEG")
    return InsprocError(
        f"{log.source}: no heading: {rest}{why}. Nothing in this log can show the heading; it "
        "would take GNSS velocity (or a GNSS track) while the vehicle moves, a magnetometer, a "
        "dual-antenna GNSS heading, or a gyro good enough to gyrocompass; pass --initial-yaw "
        "DEG (and --initial-yaw-sigma DEG)"
        + ("" if ground_vehicle else ", or --vehicle car|rover for a wheeled vehicle (its "
           "heading follows its GNSS track)"))


def _latitude(lla) -> tuple[float, float]:
    return (float(lla[0]), float(lla[2])) if lla is not None else (45.0 * DEG, 0.0)


def _rest_alignments(log, imu_model, win, periods, heading_source, initial_yaw,
                     initial_yaw_sigma, ground_vehicle, warnings_in, reasons) -> list[Alignment]:
    """The alignments levelled on the rest period ``win``: one per heading source that works
    there (or the user's heading). Unavailable sources go into ``reasons``."""
    imu = log.imu
    dt_nom = 1.0 / imu.rate_hz
    warnings = list(warnings_in)
    sel = slice(int(np.searchsorted(imu.time_s, win[0])),
                int(np.searchsorted(imu.time_s, win[1], side="right")))  # inside the window
    w_w, f_w = imu.rates(sel)  # the window's rates only
    t_w = imu.time_s[sel]
    lla = _position_near(log.gnss, win[1])
    if lla is None:
        warnings.append("no GNSS position: gravity and Earth rate evaluated at 45 deg latitude, "
                        "sea level")
    lat, height = _latitude(lla)
    g_normal = float(earth.gravity(lat, height))
    w_ie_n = np.asarray(earth.earth_rate_ned(lat))

    # units and mounting, from the whole log (a window may be missing because of them)
    f_med = np.median(f_w, axis=0)
    _check_units(imu, np.linalg.norm(f_med), *level_from_specific_force(f_med), warnings)

    duration = float(t_w[-1] - t_w[0]) + dt_nom
    f_mean, w_mean = f_w.mean(axis=0), w_w.mean(axis=0)
    f_norm = float(np.linalg.norm(f_mean))
    roll, pitch = level_from_specific_force(f_mean)

    # noise figures from the stationary data
    accel_vrw, accel_bi = noise_figures(f_w, dt_nom, duration)
    gyro_arw, gyro_bi = noise_figures(w_w, dt_nom, duration)
    compare_noise("gyro ARW", gyro_arw, imu_model.gyro_arw, 60.0 / DEG, "deg/sqrt(h)", warnings)
    compare_noise("accel VRW", accel_vrw, imu_model.accel_vrw, 60.0, "m/s/sqrt(h)", warnings)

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
    # accelerometer bias: with one attitude only its component along gravity shows, as the
    # specific-force magnitude minus normal gravity (the gravity model is good to ~1e-4 m/s^2;
    # a scale-factor error of the vertical axis mixes in, hence that term of the sigma). The
    # horizontal components are indistinguishable from tilt and keep the configured sigma.
    accel_bias, accel_bias_sigma = accel_bias_along_gravity(
        f_mean, g_normal, f_noise_mean, imu_model, position_known=lla is not None)
    gyro_noise_mean = max(gyro_arw, 1e-12) / math.sqrt(duration)
    c_level = level_matrix(roll, pitch)

    def finish(yaw, yaw_sigma, source, note, extra, motion) -> Alignment:
        # gyro bias: mean rate minus Earth rate in body; when the heading is only known later
        # (in motion), the horizontal Earth rate direction is unknown at the window and goes to
        # sigma
        warns = list(warnings) + list(extra)
        if motion is None:
            c_nb = rotation_from_euler([roll, pitch, yaw]).as_matrix()
            gyro_bias = w_mean - c_nb.T @ w_ie_n
            # heading error moves the horizontal Earth rate across the body axes
            heading_part = np.abs(c_nb.T @ np.array([0.0, w_ie_n[0], 0.0])) * min(yaw_sigma, 1.0)
            gyro_bias_sigma = np.sqrt(gyro_noise_mean ** 2 + heading_part ** 2)
        else:
            gyro_bias = w_mean - c_level.T @ np.array([0.0, 0.0, w_ie_n[2]])
            cov_n = np.diag([0.5 * w_ie_n[0] ** 2, 0.5 * w_ie_n[0] ** 2, 0.0])
            cov_b = c_level.T @ cov_n @ c_level
            gyro_bias_sigma = np.sqrt(gyro_noise_mean ** 2 + np.diag(cov_b))
        if np.any(np.abs(gyro_bias) > 3.0 * imu_model.gyro_bias_sigma):
            warns.append(
                f"gyro bias {np.round(gyro_bias / DEG * 3600, 1).tolist()} deg/h exceeds 3x the "
                f"configured sigma {imu_model.gyro_bias_sigma / DEG * 3600:.1f} deg/h; choose a "
                "noisier --preset or set gyro_bias_sigma_deg_h in --config")
        if motion is None:
            euler = np.array([roll, pitch, yaw])
            euler_sigma = np.array([tilt_sigma, tilt_sigma, yaw_sigma])
            t_al, stationary, vel = float(t_w[-1]), True, np.zeros(3)
            _check_first_motion(imu, log.gnss, t_al, yaw, gyro_bias, warns)
            span = win
        else:
            euler, euler_sigma = motion.euler, motion.euler_sigma
            t_al, stationary, vel = motion.time_s, False, motion.vel_ned
            span = (win[0], motion.span[1] if motion.span else motion.time_s)
        return Alignment(
            time_s=t_al, euler=euler, euler_sigma=euler_sigma, heading_source=source,
            heading_note=note, stationary_periods=periods, window=win, gyro_bias=gyro_bias,
            accel_bias=accel_bias, gyro_bias_sigma=gyro_bias_sigma,
            accel_bias_sigma=accel_bias_sigma, gyro_arw_rad_sqrt_s=gyro_arw,
            accel_vrw_m_s_sqrt_s=accel_vrw, gyro_bias_instability_rad_s=gyro_bi,
            accel_bias_instability_m_s2=accel_bi, stationary=stationary, vel_ned=vel, lla=lla,
            gravity_residual_m_s2=gravity_residual, warnings=warns,
            reference_difference=_reference_difference(log, t_al, euler), heading_span=span)

    if initial_yaw is not None:
        sig = DEFAULT_USER_YAW_SIGMA if initial_yaw_sigma is None else float(initial_yaw_sigma)
        return [finish(float(wrap_angle(initial_yaw)), sig, "user", "given with --initial-yaw",
                       [], None)]
    order = (["gnss-dual", "mag", "gyrocompass", "motion", "course"]
             if heading_source == "auto" else [heading_source])
    when = log_date(log, warnings) if (log.mag is not None and "mag" in order) else None
    gyro_noise = max(gyro_arw, imu_model.gyro_arw)
    # vertical Earth rate is known from roll/pitch alone; remove it for the motion bank
    bias_no_heading = w_mean - c_level.T @ np.array([0.0, 0.0, w_ie_n[2]])
    bias_sigma = math.hypot(gyro_noise / math.sqrt(duration), earth.OMEGA_IE * math.cos(lat))
    out, missing = [], []
    for src in order:
        try:
            if src == "gnss-dual":
                yaw, sig, note, extra = heading_gnss_dual(log.gnss, win)
                out.append(finish(yaw, sig, src, note, extra, None))
            elif src == "mag":
                yaw, sig, note, extra = heading_mag(log.mag, win, roll, pitch, tilt_sigma, lla,
                                                    when)
                out.append(finish(yaw, sig, src, note, extra, None))
            elif src == "gyrocompass":
                yaw, sig, note, extra = heading_gyrocompass(
                    w_mean, roll, pitch, None if lla is None else lat, gyro_noise, duration,
                    imu_model)
                out.append(finish(yaw, sig, src, note, extra, None))
            elif src == "course":
                m = course_alignment(imu, log.gnss, log.odometry, win[1],
                                     lambda t: (roll, pitch, tilt_sigma), bias_no_heading,
                                     bias_sigma, lat, ground_vehicle)
                out.append(finish(m.euler[2], m.euler_sigma[2], src, m.note, m.warnings, m))
            else:
                # the bank may start inside the rest (it needs no motion to start): a rest's
                # detected end lags the first metres of motion
                m = motion_alignment(imu, log.gnss, max(win[0], win[1] - MOTION_LEAD_S),
                                     bias_no_heading, bias_sigma, lat, imu_model, gyro_arw,
                                     accept_wide=True)
                out.append(finish(m.euler[2], m.euler_sigma[2], src, m.note, m.warnings, m))
        except Unavailable as exc:
            missing.append(f"{src}: {exc}")
            reasons[src] = str(exc)
    if missing and heading_source == "auto":
        for al in out:
            al.heading_note += " (not used: " + "; ".join(missing) + ")"
    return out


def _moving_alignment(log, imu_model, m, source, periods, lla, warnings) -> Alignment:
    """An alignment at a moving epoch without a rest: gyro bias unknown, noise not measured."""
    zeros = np.zeros(3)
    warns = list(warnings) + list(m.warnings) + [
        "aligned without a stationary period: gyro bias unknown (zero, configured sigma), "
        "noise not measured"]
    return Alignment(
        time_s=m.time_s, euler=m.euler, euler_sigma=m.euler_sigma, heading_source=source,
        heading_note=m.note, stationary_periods=periods, window=None, gyro_bias=zeros.copy(),
        accel_bias=zeros.copy(), gyro_bias_sigma=np.full(3, imu_model.gyro_bias_sigma),
        accel_bias_sigma=np.full(3, imu_model.accel_bias_sigma), gyro_arw_rad_sqrt_s=None,
        accel_vrw_m_s_sqrt_s=None, stationary=False, vel_ned=m.vel_ned, lla=lla,
        warnings=warns, reference_difference=_reference_difference(log, m.time_s, m.euler),
        heading_span=m.span)


def _velocity_at(gv, t: float) -> np.ndarray:
    if gv is None:
        return np.zeros(3)
    return np.array([np.interp(t, gv[0], gv[1][:, k]) for k in range(3)])


def _moving_alignments(log, imu_model, periods, heading_source, ground_vehicle, warnings,
                       reasons) -> list[Alignment]:
    """Candidates that need no rest period: the yaw bank from the first sample, the course
    over ground, and the magnetometer or dual antenna on a quasi-static stretch near the
    start (levelled without a rest)."""
    imu = log.imu
    t0 = float(imu.time_s[0])
    lla = _position_near(log.gnss, t0)
    lat, height = _latitude(lla)
    g = float(earth.gravity(lat, height))
    gv = gnss_velocity(log.gnss) if log.gnss is not None else None
    warnings = list(warnings)
    if not periods:
        f_med = imu.median_specific_force()
        _check_units(imu, np.linalg.norm(f_med), *level_from_specific_force(f_med), warnings)

    def level(t):
        r, p, s, _ = quasi_static_level(imu, gv, t, imu_model.accel_bias_sigma, g)
        return r, p, s

    zeros = np.zeros(3)
    out = []
    if heading_source in ("auto", "motion"):
        try:
            m = motion_alignment(imu, log.gnss, t0, zeros, imu_model.gyro_bias_sigma, lat,
                                 imu_model, None, accept_wide=True)
            out.append(_moving_alignment(log, imu_model, m, "motion", periods, lla, warnings))
        except Unavailable as exc:
            reasons["motion"] = str(exc)
    if heading_source in ("auto", "course"):
        try:
            m = course_alignment(imu, log.gnss, log.odometry, t0, level, zeros,
                                 imu_model.gyro_bias_sigma, lat, ground_vehicle)
            out.append(_moving_alignment(log, imu_model, m, "course", periods, lla, warnings))
        except Unavailable as exc:
            reasons["course"] = str(exc)
    t_gnss = float(gv[0][0]) if gv is not None else t0
    roll, pitch, tilt, stretch = quasi_static_level(imu, gv, max(t0, t_gnss),
                                                    imu_model.accel_bias_sigma, g)
    static = []
    if heading_source in ("auto", "mag") and log.mag is not None:
        try:
            static.append(("mag", heading_mag(log.mag, stretch, roll, pitch, tilt, lla,
                                              log_date(log, warnings))))
        except Unavailable as exc:
            reasons.setdefault("mag", str(exc))
    if heading_source in ("auto", "gnss-dual") and log.gnss is not None \
            and log.gnss.heading_rad is not None:
        try:
            static.append(("gnss-dual", heading_gnss_dual(log.gnss, stretch)))
        except Unavailable as exc:
            reasons.setdefault("gnss-dual", str(exc))
    for src, (yaw, sig, note, extra) in static:
        t_al = stretch[1]
        m = MotionResult(time_s=t_al, euler=np.array([roll, pitch, yaw]),
                         euler_sigma=np.array([tilt, tilt, sig]), vel_ned=_velocity_at(gv, t_al),
                         note=note + f", levelled on the quasi-static stretch "
                         f"{stretch[0]:.1f}-{stretch[1]:.1f} s",
                         warnings=list(extra), span=stretch)
        out.append(_moving_alignment(log, imu_model, m, src, periods, lla, warnings))
    return out


def _drop_contradicted(imu: ImuData, cands: list[Alignment], ground_vehicle: bool):
    """Drop course headings that a good motion heading contradicts: without a vehicle profile
    the course assumes the nose follows the track, which a vehicle flying sideways breaks."""
    if ground_vehicle:
        return cands
    good = [c for c in cands if c.heading_source == "motion"
            and c.euler_sigma[2] < CONTRADICTION_MAX_SIGMA]
    if not good:
        return cands
    keep = []
    for c in cands:
        if c.heading_source == "course":
            bad = False
            for m in good:
                turn = turn_at(imu, [m.time_s, c.time_s], lambda gyro: gyro[:, 2])
                d_turn = float(turn[0] - turn[1])
                diff = float(wrap_angle(c.euler[2] + d_turn - m.euler[2]))
                drift = float(np.max(m.gyro_bias_sigma)) * abs(m.time_s - c.time_s)
                if abs(diff) > 3.0 * math.hypot(c.euler_sigma[2], m.euler_sigma[2]) + drift:
                    bad = True
            if bad:
                continue
        keep.append(c)
    return keep


def _user_heading_without_rest(log, imu_model, initial_yaw, initial_yaw_sigma, periods,
                               warnings) -> Alignment:
    """The user's heading and no rest period: levelled on the quietest stretch near the
    start (quasi-static)."""
    imu = log.imu
    gv = gnss_velocity(log.gnss) if log.gnss is not None else None
    lla = _position_near(log.gnss, float(imu.time_s[0]))
    lat, height = _latitude(lla)
    f_med = imu.median_specific_force()
    warnings = list(warnings)
    _check_units(imu, np.linalg.norm(f_med), *level_from_specific_force(f_med), warnings)
    roll, pitch, tilt, stretch = quasi_static_level(imu, gv, float(imu.time_s[0]),
                                                    imu_model.accel_bias_sigma,
                                                    float(earth.gravity(lat, height)))
    warnings.append(f"no stationary period: roll/pitch from the quasi-static stretch "
                    f"{stretch[0]:.1f}-{stretch[1]:.1f} s (sigma {math.degrees(tilt):.1f} deg); "
                    "pass --window START,END over a period at rest for a better levelling")
    sig = DEFAULT_USER_YAW_SIGMA if initial_yaw_sigma is None else float(initial_yaw_sigma)
    m = MotionResult(time_s=stretch[1], euler=np.array([roll, pitch,
                                                        float(wrap_angle(initial_yaw))]),
                     euler_sigma=np.array([tilt, tilt, sig]),
                     vel_ned=_velocity_at(gv, stretch[1]), note="given with --initial-yaw",
                     warnings=[], span=stretch)
    al = _moving_alignment(log, imu_model, m, "user", periods, lla, warnings)
    al.warnings = [w for w in al.warnings if not w.startswith("aligned without a stationary")]
    al.warnings.append("no stationary period: gyro bias unknown (zero, configured sigma), noise "
                       "not measured")
    return al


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
    if al.candidates:
        lines.append("candidates considered (heading sigma decides; the filter starts at "
                     "'start'):")
        lines.append(f"  {'data span s':>21}  {'start s':>8}  {'source':<12}{'yaw deg':>8}"
                     f"{'sigma deg':>10}")
        for c in al.candidates:
            lines.append(f"  {c['start_s']:9.2f} .. {c['end_s']:8.2f}  {c['filter_start_s']:8.2f}"
                         f"  {c['heading_source']:<12}{c['yaw_deg']:8.1f}{c['sigma_yaw_deg']:10.2f}"
                         + ("  <- chosen" if c["chosen"] else ""))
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
