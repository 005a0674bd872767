"""Heading sources for the alignment: dual-antenna GNSS, magnetometer with the World Magnetic
Model declination, gyrocompassing, and the course over ground of a wheeled vehicle. The in-motion
bank of yaw hypotheses is in :mod:`.yaw_bank`.

Each source returns ``(yaw rad, yaw sigma rad, note, warnings)`` or raises :class:`Unavailable`
saying why it cannot be used. Yaw is clockwise from true north, body FRD to NED.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

import numpy as np

from ..config import DEG
from ..log import GnssData, ImuData, Log, MagData
from ..nav import earth
from ..nav.attitude import wrap_angle
from .levelling import level_matrix

#: gyrocompassing is refused when its predicted heading sigma exceeds this, rad
GYROCOMPASS_MAX_SIGMA = 10.0 * DEG


class Unavailable(Exception):
    """A heading source that cannot be used; the message says why."""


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


def heading_gnss_dual(gnss: GnssData | None, window):
    if gnss is None or gnss.heading_rad is None:
        raise Unavailable("no dual-antenna GNSS heading in the log")
    sel = (gnss.time_s >= window[0]) & (gnss.time_s <= window[1]) & np.isfinite(gnss.heading_rad)
    if not sel.any():
        raise Unavailable("no dual-antenna GNSS heading during the stationary window")
    h = gnss.heading_rad[sel]
    yaw = float(np.angle(np.mean(np.exp(1j * h))))
    if gnss.heading_sigma_rad is not None and np.isfinite(gnss.heading_sigma_rad[sel]).any():
        sig = float(np.nanmedian(gnss.heading_sigma_rad[sel]))
    else:
        sig = 1.0 * DEG
    spread = float(np.std(wrap_angle(h - yaw)))
    sig = math.hypot(sig / math.sqrt(sel.sum()), max(spread / math.sqrt(sel.sum()), 0.2 * DEG))
    return yaw, sig, f"dual-antenna GNSS heading, {sel.sum()} epochs", []


def heading_mag(mag: MagData | None, window, roll, pitch, tilt_sigma, lla, when):
    if mag is None or len(mag) == 0:
        raise Unavailable("no magnetometer in the log")
    sel = (mag.time_s >= window[0]) & (mag.time_s <= window[1])
    sel &= np.isfinite(mag.field_t).all(axis=1)
    if sel.sum() < 3:
        raise Unavailable("fewer than 3 magnetometer samples in the stationary window")
    warns = []
    m_b = mag.field_t[sel]
    m_l = level_matrix(roll, pitch) @ m_b.mean(axis=0)
    h_meas = math.hypot(m_l[0], m_l[1])
    if h_meas <= 0:
        raise Unavailable("magnetometer reads zero")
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


def heading_gyrocompass(w_mean, roll, pitch, lat, gyro_noise, duration, imu_model):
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
        raise Unavailable(
            f"gyrocompassing would give a heading sigma of {math.degrees(min(sig, math.pi)):.0f} "
            f"deg: gyro bias sigma {imu_model.gyro_bias_sigma / DEG * 3600:.1f} deg/h and noise "
            f"{noise_of_mean / DEG * 3600:.1f} deg/h over {duration:.0f} s vs horizontal Earth "
            f"rate {horiz / DEG * 3600:.1f} deg/h{lat_note}")
    w_l = level_matrix(roll, pitch) @ w_mean
    yaw = math.atan2(-w_l[1], w_l[0])
    warns = []
    seen = math.hypot(w_l[0], w_l[1])
    if abs(seen - horiz) > 3.0 * math.hypot(imu_model.gyro_bias_sigma, noise_of_mean):
        warns.append(f"gyrocompassing: horizontal rate {seen / DEG * 3600:.2f} deg/h vs Earth rate "
                     f"{horiz / DEG * 3600:.2f} deg/h; the gyro bias may exceed the configured "
                     "sigma, or the vehicle was not still")
    return float(yaw), sig, f"gyrocompassing over {duration:.0f} s{lat_note}", warns


@dataclass
class MotionResult:
    """Attitude at a moving epoch ``time_s``, from a heading source that needs motion."""

    time_s: float
    euler: np.ndarray
    euler_sigma: np.ndarray
    vel_ned: np.ndarray
    note: str
    warnings: list[str]
    span: tuple[float, float] | None = None  #: time span of the data used, s


#: course-over-ground heading: window lengths tried (s), and the slowest mean speed (m/s)
COURSE_WINDOWS_S = (10.0, 20.0, 40.0, 80.0, 120.0)
COURSE_MIN_SPEED = 0.1
#: how far a wheeled vehicle's track may point from its nose (slip, mounting), 1-sigma
COURSE_CRAB_SIGMA = 3.0 * DEG
#: ... and any other vehicle's whose nose followed its track through turns (a fixed wing
#: crabs into the wind, a multicopter may not face where it flies)
COURSE_CRAB_SIGMA_INFERRED = 10.0 * DEG
#: turning within a window that shows the nose follows the track (no vehicle profile given)
COURSE_EVIDENCE_TURN = 45.0 * DEG
COURSE_MAX_SIGMA = 20.0 * DEG
#: the track is searched this long after the start at most (a long log needs no more), s
COURSE_MAX_SEARCH_S = 600.0
#: correlation time of GNSS velocity errors: one independent velocity per this long, s
GNSS_VEL_CORRELATION_S = 1.0


def turn_at(imu: ImuData, times, rate) -> np.ndarray:
    """The integral since the first sample of a turn rate, interpolated at ``times`` (s):
    ``np.interp(times, imu.time_s, c)`` with ``c`` the trapezoidal integral (``c[0] = 0``)
    of ``rate(gyro)``, which maps the gyro rates (k, 3) of some samples to their turn rates
    (k,), rad/s.

    The same numbers as integrating the whole log first: the cumulative sums are taken a
    block at a time (:func:`.stationary.cumulative_sums_at`) and read at the two samples
    around each time only, so a long log's rates and integral are never held whole."""
    from .stationary import cumulative_sums_at

    t = imu.time_s
    n = len(t)
    times = np.asarray(times, dtype=float)
    j = np.clip(np.searchsorted(t, times, side="right") - 1, 0, n - 1)
    around = np.unique(np.concatenate([j, np.minimum(j + 1, n - 1)]))

    def trapezoids(a, b):  # the terms a..b-1 take samples a..b
        w = rate(imu.rates(slice(a, b + 1))[0])
        return (0.5 * (w[1:] + w[:-1]) * np.diff(t[a:b + 1]))[:, None]

    c = cumulative_sums_at(trapezoids, n - 1, around)[:, 0]
    return np.interp(times, t[around], c)


def _yaw_change_at(imu: ImuData, times, roll: float, pitch: float, gyro_bias: np.ndarray,
                   w_ie_down: float) -> np.ndarray:
    """Heading change (rad) since the first sample at ``times``, from the gyros: the ZYX yaw
    rate ``(sin(roll) w_y + cos(roll) w_z) / cos(pitch)`` at a constant tilt, Earth rate
    removed."""
    def yaw_rate(gyro):
        w = gyro - gyro_bias
        return (math.sin(roll) * w[:, 1] + math.cos(roll) * w[:, 2]) / math.cos(pitch) \
            + w_ie_down

    return turn_at(imu, times, yaw_rate)


def course_alignment(imu: ImuData, gnss: GnssData | None, odometry, t_start: float,
                     level, gyro_bias: np.ndarray, gyro_bias_sigma: float, lat: float,
                     ground_vehicle: bool) -> MotionResult:
    """Heading of a vehicle whose nose follows its GNSS track (forward, or backward when the
    odometer says it reverses), from ``t_start`` on.

    Each GNSS velocity (differenced positions when the receiver gives none) is turned back by
    the heading change the gyros measured since the middle of a window; on a vehicle that
    drives along its nose they then all point along the heading at the middle, straights and
    curves alike, so a slow vehicle can use a long window. The window (10 to 120 s) with the
    smallest heading sigma wins: velocity noise over the distance (one independent velocity per
    ``GNSS_VEL_CORRELATION_S``), the gyro bias over the window, and the crab of the track
    against the nose. Without ``ground_vehicle`` the window must turn by
    ``COURSE_EVIDENCE_TURN`` with the turned-back velocities still pointing one way (evidence
    that the nose follows the track) and the crab sigma is wider.

    ``level(t)`` gives (roll, pitch, tilt sigma) at time ``t``; ``gyro_bias`` (rad/s) and its
    sigma are removed from / added for the gyro heading change.
    """
    from .stationary import gnss_velocity

    if gnss is None:
        raise Unavailable("no GNSS for a course-over-ground heading")
    gv = gnss_velocity(gnss)
    if gv is None:
        raise Unavailable("no GNSS track for a course-over-ground heading")
    t_g, v_g, s_g = gv
    keep = (t_g >= t_start) & (t_g >= imu.time_s[0]) & (t_g <= imu.time_s[-1])
    keep &= t_g <= max(t_start, imu.time_s[0]) + COURSE_MAX_SEARCH_S
    t_g, v_g, s_g = t_g[keep], v_g[keep, :2], s_g[keep, :2]
    if len(t_g) < 5:
        raise Unavailable(f"too few GNSS fixes after t={t_start:.1f} s for a course heading")
    roll0, pitch0, _ = level(float(t_g[0]))
    w_ie_down = -earth.OMEGA_IE * math.sin(lat)
    turn = _yaw_change_at(imu, t_g, roll0, pitch0, gyro_bias, w_ie_down)
    dt_g = np.gradient(t_g) if len(t_g) > 1 else np.ones(1)
    differenced = gnss.vel_ned is None or not np.isfinite(gnss.vel_ned).all()
    crab = COURSE_CRAB_SIGMA if ground_vehicle else COURSE_CRAB_SIGMA_INFERRED
    best = None
    why = "the vehicle did not move"
    for length in COURSE_WINDOWS_S:
        step = max(length / 4.0, 2.0)
        for a in np.arange(t_g[0], t_g[-1] - 0.8 * length + 1e-9, step):
            sel = slice(int(np.searchsorted(t_g, a)), int(np.searchsorted(t_g, a + length,
                                                                          side="right")))
            if sel.stop - sel.start < 5:
                continue
            t, v, sg, dt = t_g[sel], v_g[sel], s_g[sel], dt_g[sel]
            span = float(t[-1] - t[0])
            mid = 0.5 * (t[0] + t[-1])
            d_psi = turn[sel] - float(np.interp(mid, t_g, turn))
            # velocities turned back to the middle of the window: u = R(-d_psi) v
            c, s = np.cos(d_psi), np.sin(d_psi)
            u = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)
            disp = (u * dt[:, None]).sum(axis=0)
            dist = float(np.hypot(*disp))
            if dist < COURSE_MIN_SPEED * span:
                continue
            heading = math.atan2(disp[1], disp[0])
            along = (u @ np.array([math.cos(heading), math.sin(heading)]))
            if np.median(along) <= 0.0:
                continue
            # noise of the summed displacement: telescoping positions, or independent
            # velocities once per correlation time
            sig_v = float(np.sqrt(np.mean(sg ** 2)))
            if differenced:
                p_sig = (float(np.nanmedian(gnss.pos_sigma_ned[:, :2]))
                         if gnss.pos_sigma_ned is not None else 1.5)
                noise = math.sqrt(2.0) * p_sig / dist
            else:
                noise = sig_v * math.sqrt(span * GNSS_VEL_CORRELATION_S) / dist
            gyro_part = gyro_bias_sigma * span / 4.0
            turned = float(np.ptp(d_psi))
            # do the turned-back velocities point one way? residual across the heading against
            # what the velocity noise explains (a loose chi-square, vibration and slip allowed)
            across = -u[:, 0] * math.sin(heading) + u[:, 1] * math.cos(heading)
            lateral = float(np.mean(across ** 2)) / max(sig_v ** 2, 1e-6)
            consistent = lateral < 4.0 + (crab * np.mean(np.hypot(u[:, 0], u[:, 1]))) ** 2 \
                / max(sig_v ** 2, 1e-6)
            if not ground_vehicle and (turned < COURSE_EVIDENCE_TURN or not consistent):
                why = ("the GNSS track never showed the nose following it through a turn of "
                       f"{math.degrees(COURSE_EVIDENCE_TURN):.0f} deg (pass --vehicle car|rover "
                       "for a wheeled vehicle)")
                continue
            sig = math.sqrt(noise ** 2 + gyro_part ** 2 + crab ** 2)
            if sig > COURSE_MAX_SIGMA:
                why = f"the GNSS track gives a course sigma of {math.degrees(sig):.0f} deg at best"
                continue
            if best is None or sig < best[0] - 1e-9:
                best = (sig, a, length, mid, heading, dist, t[0], t[-1])
    if best is None:
        raise Unavailable(f"no course over ground after t={t_start:.1f} s: {why}")
    sig, _, _, mid, heading, dist, t0, t1 = best
    reverse = False
    note_dir = "forward (assumed: no odometry)"
    if odometry is not None and len(odometry):
        m = (odometry.time_s >= t0) & (odometry.time_s <= t1)
        if m.any():
            reverse = float(np.median(odometry.vel_body[m, 0])) < 0.0
            note_dir = "backward (odometry)" if reverse else "forward (odometry)"
    yaw = float(wrap_angle(heading + (math.pi if reverse else 0.0)))
    roll, pitch, tilt = level(mid)
    vel = np.array([np.interp(mid, t_g, v_g[:, 0]), np.interp(mid, t_g, v_g[:, 1]), 0.0])
    if gnss.vel_ned is not None and np.isfinite(gnss.vel_ned).all():
        vel[2] = float(np.interp(mid, gnss.time_s, gnss.vel_ned[:, 2]))
    note = (f"course over ground: {dist:.0f} m of GNSS track {t0:.1f}-{t1:.1f} s turned back "
            f"by the gyro heading change to t={mid:.1f} s, driving {note_dir}")
    warns = [] if ground_vehicle else [
        "heading from the GNSS track, taken because the nose followed it through the turns "
        f"(crab sigma {math.degrees(crab):.0f} deg); pass --vehicle car|rover if it is a wheeled "
        "vehicle"]
    return MotionResult(time_s=float(mid), euler=np.array([roll, pitch, yaw]),
                        euler_sigma=np.array([tilt, tilt, sig]), vel_ned=vel, note=note,
                        warnings=warns, span=(float(t0), float(t1)))
