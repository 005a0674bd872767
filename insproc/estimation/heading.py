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

from ..log import GnssData, ImuData, Log, MagData
from ..nav import earth
from ..nav.attitude import wrap_angle
from .levelling import level_matrix

DEG = math.pi / 180.0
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
    time_s: float
    euler: np.ndarray
    euler_sigma: np.ndarray
    vel_ned: np.ndarray
    note: str
    warnings: list[str]


#: course-over-ground heading: track fitted over this long, at least this far, this straight
COURSE_WINDOW_S = 10.0
COURSE_MIN_DISTANCE_M = 8.0
COURSE_MAX_TURN = 5.0 * DEG
COURSE_MIN_SPEED = 0.5
#: how far a wheeled vehicle's track may point from its nose (slip, mounting), 1-sigma
COURSE_CRAB_SIGMA = 3.0 * DEG
COURSE_MAX_SIGMA = 10.0 * DEG


def course_alignment(imu: ImuData, gnss: GnssData | None, odometry, t_start: float,
                      roll: float, pitch: float, tilt_sigma: float) -> MotionResult:
    """Heading of a wheeled vehicle from its GNSS track: on a straight stretch the nose points
    along the course over ground (forward, or backward when the odometer says it reverses).

    The track direction is a least-squares line through the fixes of a window of
    ``COURSE_WINDOW_S``; the window must cover ``COURSE_MIN_DISTANCE_M`` and the gyro must show
    less than ``COURSE_MAX_TURN`` of turning in it. Works without GNSS velocity and at walking
    speed, where the Gaussian-sum bank sees too little acceleration.
    """
    if gnss is None:
        raise Unavailable("no GNSS for a course-over-ground heading")
    ok = gnss.usable()
    t = gnss.time_s[ok]
    t = t[(t >= t_start) & (t <= imu.time_s[-1])]
    if len(t) < 5:
        raise Unavailable("too few GNSS fixes after the rest period")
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
        return MotionResult(time_s=float(t[i]), euler=np.array([roll, pitch, yaw]),
                             euler_sigma=np.array([tilt_sigma, tilt_sigma, sig]),
                             vel_ned=vel, note=note, warnings=[])
    raise Unavailable(f"no straight GNSS track of {COURSE_MIN_DISTANCE_M:.0f} m within "
                       f"{COURSE_WINDOW_S:.0f} s after t={t_start:.1f} s")
