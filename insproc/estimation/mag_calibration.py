"""Magnetometer calibration from the log itself: hard-iron offsets and, where the motion shows
them, soft-iron scale factors, by fitting an ellipsoid to the field samples.

A magnetometer fixed to the vehicle measures ``m = S^-1 C^T F + b + noise``: the Earth's
field ``F`` (constant over a log) rotated into the body, plus the field of the vehicle's own
magnetised iron ``b`` (hard iron, tesla) and the distortion of soft iron, modelled here by an
axis-aligned scale ``S = diag(k)`` with ``prod(k) = 1`` (the overall scale is the field
strength). Whatever the attitude, ``|S (m - b)| = |F|``: the samples lie on an ellipsoid whose
centre is the hard iron. The fit is least squares on ``|k * (m - b)| - R``
(:func:`scipy.optimize.least_squares`), started from the linear sphere fit.

The centre is only defined where the samples spread over the ellipsoid in all three
directions: a car that only turns in yaw traces a circle, whose centre along the vertical
axis (and whose vertical scale) no fit can find. So the fit is accepted only when the sample
spread (:func:`coverage`) is wide enough, its offsets' 1-sigmas are small, and the fitted
field strength ``R`` agrees with the World Magnetic Model's at the log's position and date.

A ground vehicle never gives that spread: it turns in yaw at a nearly constant tilt. Levelled
by that tilt (from the accelerometer where the vehicle neither turns nor accelerates), its
samples trace a circle in the horizontal plane whose centre is the horizontal hard iron and
whose radius is the horizontal field; the vertical offset cannot be told from the vertical
field and is left as it is (:func:`calibrate_horizontal`). A tilted fit of this kind is
accepted when the headings cover the circle (no gap wider than :data:`MAX_HEADING_GAP`), its
offsets' 1-sigmas are small and the radius agrees with the model's horizontal field.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares

from ..log import Log, MagData

#: one sample per cube of this size (tesla) in field space is fitted
VOXEL_T = 1.0e-6
#: at most this many samples are fitted
MAX_FIT_SAMPLES = 4000
#: the smallest spread of the samples (1-sigma along the narrowest direction, relative to the
#: field strength; a full sphere gives 0.58, a yaw-only turn ~0) the fit needs for the
#: hard-iron offsets, and for soft-iron scale factors as well
MIN_COVERAGE_HARD_IRON = 0.2
MIN_COVERAGE_SOFT_IRON = 0.35
#: offsets whose 1-sigma exceeds this (tesla) are not accepted
MAX_OFFSET_SIGMA_T = 1.5e-6
#: the fitted field strength must lie this close (relative) to the World Magnetic Model's
STRENGTH_TOLERANCE = 0.15
#: samples whose fit residual exceeds this many robust sigmas are left out (disturbances)
OUTLIER_SIGMAS = 4.0
#: horizontal-only fit (ground vehicles): the widest gap between the headings of the samples
#: around the circle's centre must be below this (rad): the circle is then seen all round
MAX_HEADING_GAP = 90.0 * np.pi / 180.0
#: the IMU samples that level the magnetometer: turning slower than this (rad/s) with a
#: specific force this close to its median magnitude (relative)
LEVEL_MAX_RATE_RAD_S = 1.0 * np.pi / 180.0
LEVEL_FORCE_TOLERANCE = 0.02
#: the plane of the magnetometer samples levels them when its normal is this close to the
#: accelerometer's down (rad)
PLANE_AGREEMENT = 10.0 * np.pi / 180.0


def coverage(field_t: np.ndarray, strength_t: float) -> np.ndarray:
    """1-sigma spread of the samples along the principal directions, largest first, relative
    to the field strength: how much of the ellipsoid the motion showed."""
    cov = np.cov(np.asarray(field_t, float).T)
    return np.sqrt(np.clip(np.linalg.eigvalsh(cov)[::-1], 0.0, None)) / strength_t


def sphere_fit(field_t: np.ndarray):
    """Linear least-squares sphere ``|m - b| = R`` (a circle for 2-D samples): (b, R)."""
    m = np.asarray(field_t, float)
    d = m.shape[1]
    a = np.column_stack([2.0 * m, np.ones(len(m))])
    p, *_ = np.linalg.lstsq(a, np.einsum("ij,ij->i", m, m), rcond=None)
    b = p[:d]
    return b, float(np.sqrt(max(p[d] + b @ b, 0.0)))


def ellipsoid_fit(field_t: np.ndarray, soft_iron: bool):
    """Least-squares fit of ``|k * (m - b)| = R`` (``k`` ones unless ``soft_iron``; a circle,
    without soft iron, for 2-D samples), robust to a few disturbed samples. Returns a dict:
    offsets_t, scale, strength_t, their 1-sigmas (same keys + ``_sigma``), residual_rms_t,
    samples, outliers."""
    m = np.asarray(field_t, float)
    d = m.shape[1]
    soft_iron = soft_iron and d == 3
    b0, r0 = sphere_fit(m)
    n_a = 2 if soft_iron else 0

    def unpack(p):
        a = np.zeros(d)
        if soft_iron:
            a = np.array([p[4], p[5], -p[4] - p[5]])
        return p[:d], p[d], np.exp(a)

    def residual(p, pts):
        b, r, k = unpack(p)
        return np.linalg.norm((pts - b) * k, axis=1) - r

    p0 = np.concatenate([b0, [r0], np.zeros(n_a)])
    keep = np.ones(len(m), bool)
    for _ in range(2):
        sol = least_squares(residual, p0, args=(m[keep],), x_scale=np.full(len(p0), r0 * 0.01)
                            if r0 > 0 else 1.0)
        res = residual(sol.x, m)
        mad = 1.4826 * np.median(np.abs(res[keep]))
        new_keep = np.abs(res) <= OUTLIER_SIGMAS * max(mad, 1e-12)
        p0 = sol.x
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    sol = least_squares(residual, p0, args=(m[keep],))
    res = sol.fun
    dof = max(keep.sum() - len(p0), 1)
    rms = float(np.sqrt(res @ res / dof))
    jtj = sol.jac.T @ sol.jac
    try:
        cov = np.linalg.inv(jtj) * rms**2
    except np.linalg.LinAlgError:
        cov = np.full((len(p0), len(p0)), np.inf)
    sig = np.sqrt(np.clip(np.diagonal(cov), 0.0, None))
    sig = np.where(np.isfinite(sig), sig, np.inf)
    b, r, k = unpack(sol.x)
    out = {"offsets_t": b, "offsets_t_sigma": sig[:d], "strength_t": float(r),
           "strength_t_sigma": float(sig[d]), "scale": k, "scale_sigma": np.zeros(d),
           "residual_rms_t": rms, "samples": int(keep.sum()), "outliers": int((~keep).sum())}
    if soft_iron:
        # k = exp(a) with a3 = -a1 - a2: first-order sigmas of k from those of a1, a2
        ca = cov[4:6, 4:6]
        var_a = np.array([ca[0, 0], ca[1, 1], ca.sum()])
        out["scale_sigma"] = k * np.sqrt(np.clip(var_a, 0.0, None))
    return out


def fit_samples(field_t: np.ndarray) -> np.ndarray:
    """The finite samples, one per occupied :data:`VOXEL_T` cube of field space (at most
    :data:`MAX_FIT_SAMPLES`): an hour standing still is one orientation, not thousands, and
    must not outweigh the few seconds that turned the vehicle."""
    f = field_t[np.all(np.isfinite(field_t), axis=1)]
    if len(f) == 0:
        return f
    _, first = np.unique(np.floor(f / VOXEL_T).astype(np.int64), axis=0, return_index=True)
    first = np.sort(first)
    if len(first) > MAX_FIT_SAMPLES:
        first = first[np.linspace(0, len(first) - 1, MAX_FIT_SAMPLES).astype(int)]
    return f[first]


def calibrate(field_t, model_strength_t: float) -> dict:
    """Calibration of magnetometer samples (body, tesla) against the World Magnetic Model field
    strength ``model_strength_t`` (tesla): a report dict with ``accepted`` and, when not,
    ``note`` saying why; offsets, scale and strength with 1-sigmas in microtesla."""
    f = fit_samples(np.asarray(field_t, float))
    report: dict = {"accepted": False, "samples": int(len(f)),
                    "model_strength_uT": model_strength_t * 1e6}
    if len(f) < 50:
        report["note"] = (f"only {len(f)} distinct field samples: the motion does not turn "
                          "the magnetometer through enough orientations")
        return report
    spread = coverage(f, model_strength_t)
    report["coverage"] = [float(x) for x in spread]
    if spread[-1] < MIN_COVERAGE_HARD_IRON:
        report["note"] = (
            f"the motion does not turn the magnetometer through enough orientations (spread "
            f"{spread[-1]:.2f} of the field strength along the narrowest direction, need "
            f"{MIN_COVERAGE_HARD_IRON:g}; a full turn in yaw alone is not enough): rotate the "
            "vehicle through pitch and roll too, or calibrate the compass onboard")
        return report
    soft = bool(spread[-1] >= MIN_COVERAGE_SOFT_IRON)
    fit = ellipsoid_fit(f, soft)
    report.update({
        "soft_iron": soft,
        "offsets_uT": (fit["offsets_t"] * 1e6).tolist(),
        "offsets_sigma_uT": (fit["offsets_t_sigma"] * 1e6).tolist(),
        "scale": fit["scale"].tolist(), "scale_sigma": fit["scale_sigma"].tolist(),
        "strength_uT": fit["strength_t"] * 1e6,
        "strength_sigma_uT": fit["strength_t_sigma"] * 1e6,
        "residual_rms_uT": fit["residual_rms_t"] * 1e6,
        "outliers": fit["outliers"]})
    note = fit_refusal(fit, model_strength_t, "field strength")
    if note:
        report["note"] = note
    else:
        report["accepted"] = True
    return report


def fit_refusal(fit: dict, model_strength_t: float, what: str) -> str | None:
    """Why an :func:`ellipsoid_fit` is not accepted (offsets too uncertain, or its ``what``
    off the World Magnetic Model's ``model_strength_t``, tesla), None when it is."""
    worst = float(np.max(fit["offsets_t_sigma"]))
    off = fit["strength_t"] / model_strength_t - 1.0
    if not worst <= MAX_OFFSET_SIGMA_T:
        return (f"offsets not determined well enough (1-sigma up to {worst * 1e6:.1f} uT, "
                f"need {MAX_OFFSET_SIGMA_T * 1e6:g})")
    if abs(off) > STRENGTH_TOLERANCE:
        return (f"fitted {what} {fit['strength_t'] * 1e6:.1f} uT is {off:+.0%} off the World "
                f"Magnetic Model's {model_strength_t * 1e6:.1f} uT: disturbed or wrongly scaled")
    return None


def levelling_rotation(imu, field_t=None):
    """Rotation from the body frame to the levelled frame (roll and pitch undone, heading
    kept) at the vehicle's typical tilt, and what gave the down direction.

    The accelerometer (``imu``: :class:`insproc.log.ImuData`) gives it as the median specific
    force over the samples that neither turn nor accelerate much; but a car that circles one
    way feels a steady sideways acceleration that tilts that by degrees. A vehicle turning in
    yaw at a steady tilt moves the magnetometer samples ``field_t`` (body, tesla) in the plane
    normal to its down axis, so that normal, when it lies within :data:`PLANE_AGREEMENT` of
    the accelerometer's down, is taken instead."""
    from ..nav.attitude import rotation_from_euler

    gyro, accel = imu.rates()
    ok = np.all(np.isfinite(gyro), axis=1) & np.all(np.isfinite(accel), axis=1)
    norm = np.linalg.norm(accel, axis=1)
    quiet = ok & np.all(np.abs(gyro) < LEVEL_MAX_RATE_RAD_S, axis=1) \
        & (np.abs(norm - np.median(norm[ok])) < LEVEL_FORCE_TOLERANCE * np.median(norm[ok]))
    f = np.median(accel[quiet if quiet.sum() >= 10 else ok], axis=0)
    down, source = -f / np.linalg.norm(f), "accelerometer"
    if field_t is not None:
        pts = fit_samples(np.asarray(field_t, float))
        if len(pts) >= 50:
            normal = np.linalg.eigh(np.cov(pts.T))[1][:, 0]
            normal = normal if normal @ down > 0 else -normal
            if np.arccos(np.clip(normal @ down, -1.0, 1.0)) < PLANE_AGREEMENT:
                down, source = normal, "magnetometer plane"
    roll = np.arctan2(down[1], down[2])
    pitch = np.arctan2(-down[0], np.hypot(down[1], down[2]))
    return rotation_from_euler(np.array([roll, pitch, 0.0])), source


def calibrate_horizontal(field_t, level, model_field_ned_t) -> dict:
    """Horizontal-only calibration of a ground vehicle's magnetometer samples (body, tesla):
    a circle fit to the samples levelled by the rotation ``level`` (:func:`levelling_rotation`),
    against
    the World Magnetic Model field ``model_field_ned_t`` (NED, tesla). A report dict as
    :func:`calibrate`'s, with ``horizontal_only`` set, offsets in the body frame (their
    levelled vertical part zero: left as it is), ``vertical_offset_uT`` the levelled vertical
    field minus the model's (reported, not applied) and ``heading_gap_deg``."""
    f = fit_samples(np.asarray(field_t, float))
    model = np.asarray(model_field_ned_t, float)
    horizontal = float(np.hypot(model[0], model[1]))
    report: dict = {"accepted": False, "horizontal_only": True, "samples": int(len(f)),
                    "model_strength_uT": float(np.linalg.norm(model)) * 1e6,
                    "model_horizontal_uT": horizontal * 1e6, "soft_iron": False}
    if len(f) < 50:
        report["note"] = (f"only {len(f)} distinct field samples: the vehicle did not turn "
                          "enough")
        return report
    m_level = level.apply(f)
    fit = ellipsoid_fit(m_level[:, :2], soft_iron=False)
    centre = fit["offsets_t"]
    heading = np.sort(np.arctan2(m_level[:, 1] - centre[1], m_level[:, 0] - centre[0]))
    gap = float(np.max(np.diff(np.concatenate([heading, heading[:1] + 2 * np.pi]))))
    offsets = level.inv().apply(np.array([centre[0], centre[1], 0.0]))
    sig = level.inv().as_matrix() @ np.diag(np.append(fit["offsets_t_sigma"], 0.0) ** 2) \
        @ level.inv().as_matrix().T
    report.update({
        "offsets_uT": (offsets * 1e6).tolist(),
        "offsets_sigma_uT": (np.sqrt(np.clip(np.diagonal(sig), 0.0, None)) * 1e6).tolist(),
        "offsets_level_uT": (centre * 1e6).tolist(),
        "offsets_level_sigma_uT": (fit["offsets_t_sigma"] * 1e6).tolist(),
        "scale": [1.0, 1.0, 1.0], "scale_sigma": [0.0, 0.0, 0.0],
        "strength_uT": fit["strength_t"] * 1e6,
        "strength_sigma_uT": fit["strength_t_sigma"] * 1e6,
        "vertical_offset_uT": float(np.median(m_level[:, 2]) - model[2]) * 1e6,
        "heading_gap_deg": float(np.degrees(gap)),
        "residual_rms_uT": fit["residual_rms_t"] * 1e6, "outliers": fit["outliers"]})
    note = fit_refusal(fit, horizontal, "horizontal field")
    if gap > MAX_HEADING_GAP:
        report["note"] = (f"the headings leave a {np.degrees(gap):.0f} deg gap around the "
                          f"circle (need below {np.degrees(MAX_HEADING_GAP):.0f}): drive a full "
                          "turn, or calibrate the compass onboard")
    elif note:
        report["note"] = note
    else:
        report["accepted"] = True
    return report


def apply_calibration(mag: MagData, report: dict) -> MagData:
    """The magnetometer with an accepted calibration applied: ``k * (m - b)``, or
    ``A^-1 (m - b)`` with a full soft-iron matrix ``A`` (``soft_iron_correction``: A^-1)."""
    b = np.asarray(report["offsets_uT"]) * 1e-6
    if report.get("soft_iron_correction") is not None:
        field = (mag.field_t - b) @ np.asarray(report["soft_iron_correction"]).T
    else:
        field = (mag.field_t - b) * np.asarray(report["scale"])
    return dataclasses.replace(mag, field_t=field, calibrated=True,
                               name=f"{mag.name} (calibrated by insproc)")


def calibrate_log(log: Log, warnings: list[str], ground_vehicle: bool = False,
                  attitude_fit_follows: bool = False):
    """Calibrate ``log.mag`` against the World Magnetic Model at the first GNSS fix: (report,
    calibrated MagData or None), with a warning saying what was done or why not. A
    ``ground_vehicle`` whose motion is too flat for the full fit gets the horizontal-only one
    (:func:`calibrate_horizontal`). ``attitude_fit_follows``: a refusal is not warned about
    (the caller tries :func:`calibrate_from_attitude` next)."""
    from .align import log_date, magnetic_model

    if log.gnss is None or not log.gnss.usable().any():
        return {"accepted": False, "note": "no GNSS fix for the magnetic model"}, None
    lla0 = log.gnss.lla[np.flatnonzero(log.gnss.usable())[0]]
    field_ned, _, _, model = magnetic_model(lla0, log_date(log, warnings))
    report = calibrate(log.mag.field_t, float(np.linalg.norm(field_ned)))
    if (not report["accepted"] and ground_vehicle and log.imu is not None and len(log.imu)
            and report.get("coverage", [1.0])[-1] < MIN_COVERAGE_HARD_IRON):
        full = report
        level, levelled_by = levelling_rotation(log.imu, log.mag.field_t)
        report = calibrate_horizontal(log.mag.field_t, level, field_ned)
        report["levelled_by"] = levelled_by
        report["full_fit_note"] = full["note"]
    report["model"] = model
    if not report["accepted"]:
        if not attitude_fit_follows:
            warnings.append(f"magnetometer calibration from the log refused: {report['note']}")
        return report, None
    return report, accepted_calibration(log.mag, report, warnings)


def accepted_calibration(mag: MagData, report: dict, warnings: list[str]) -> MagData:
    """The magnetometer with the accepted calibration ``report`` applied, and the warning
    that says what was fitted."""
    b, s = report["offsets_uT"], report["offsets_sigma_uT"]
    if report.get("attitude_referenced"):
        what = (f"attitude-referenced fit (body field against the World Magnetic Model's "
                f"rotated by a first pass's attitude): hard iron ({b[0]:+.2f}, {b[1]:+.2f}, "
                f"{b[2]:+.2f}) +/- ({s[0]:.2f}, {s[1]:.2f}, {s[2]:.2f}) uT"
                + ("" if report["soft_iron"] == "none" else
                   f", soft iron ({report['soft_iron']}) up to "
                   f"{report['soft_iron_max']:.1%}")
                + f", field {report['strength_uT']:.1f} uT (model "
                f"{report['model_strength_uT']:.1f}), {report['samples']} samples over "
                f"{report['yaw_span_deg']:.0f} deg of yaw")
    elif report.get("horizontal_only"):
        what = (f"horizontal-only fit (a ground vehicle turns in yaw only): hard iron "
                f"({b[0]:+.2f}, {b[1]:+.2f}, {b[2]:+.2f}) +/- ({s[0]:.2f}, {s[1]:.2f}, "
                f"{s[2]:.2f}) uT in the body frame, vertical offset left as it is "
                f"({report['vertical_offset_uT']:+.1f} uT against the model), horizontal field "
                f"{report['strength_uT']:.1f} uT (model {report['model_horizontal_uT']:.1f})")
    else:
        what = (f"fitted hard iron ({b[0]:+.2f}, {b[1]:+.2f}, {b[2]:+.2f}) +/- ({s[0]:.2f}, "
                f"{s[1]:.2f}, {s[2]:.2f}) uT"
                + (", soft-iron scale " + "/".join(f"{k:.3f}" for k in report["scale"])
                   if report["soft_iron"] else "")
                + f", field {report['strength_uT']:.1f} uT (model "
                f"{report['model_strength_uT']:.1f})")
    warnings.append(f"magnetometer offsets not applied in the log: {what}; magnetic heading "
                    "aiding uses the calibrated field ([aiding] mag_calibration = \"off\" "
                    "disables)")
    return apply_calibration(mag, report)


def format_calibration(report: dict) -> list[str]:
    """Summary lines for a calibration report (see :func:`calibrate`)."""
    if not report:
        return []
    if not report.get("accepted"):
        return [f"    magnetometer: not calibrated ({report.get('note', '?')})"]
    b, s = report["offsets_uT"], report["offsets_sigma_uT"]
    if report.get("horizontal_only"):
        return [f"    magnetometer: horizontal-only hard iron x/y/z {b[0]:+.2f}/{b[1]:+.2f}/"
                f"{b[2]:+.2f} +/- {s[0]:.2f}/{s[1]:.2f}/{s[2]:.2f} uT (vertical left as it "
                f"is, {report['vertical_offset_uT']:+.1f} uT off the model), horizontal field "
                f"{report['strength_uT']:.1f} uT (World Magnetic Model "
                f"{report['model_horizontal_uT']:.1f}), headings seen all round but "
                f"{report['heading_gap_deg']:.0f} deg"]
    if report.get("attitude_referenced"):
        lines = [f"    magnetometer: attitude-referenced hard iron x/y/z {b[0]:+.2f}/{b[1]:+.2f}/"
                 f"{b[2]:+.2f} +/- {s[0]:.2f}/{s[1]:.2f}/{s[2]:.2f} uT (against a first pass's "
                 f"attitude over {report['yaw_span_deg']:.0f} deg of yaw, {report['samples']} "
                 f"samples), field {report['strength_uT']:.1f} uT at "
                 f"{report['inclination_deg']:.1f} deg (World Magnetic Model "
                 f"{report['model_strength_uT']:.1f} at {report['model_inclination_deg']:.1f}), "
                 f"residual {report['residual_rms_uT']:.2f} uT RMS"]
        if report["soft_iron"] != "none":
            lines.append(f"                  soft iron ({report['soft_iron']}): up to "
                         f"{report['soft_iron_max']:.1%} off the identity")
        return lines
    lines = [f"    magnetometer: hard iron x/y/z {b[0]:+.2f}/{b[1]:+.2f}/{b[2]:+.2f} +/- "
             f"{s[0]:.2f}/{s[1]:.2f}/{s[2]:.2f} uT, field {report['strength_uT']:.1f} uT "
             f"(World Magnetic Model {report['model_strength_uT']:.1f})"]
    if report.get("soft_iron"):
        k, ks = report["scale"], report["scale_sigma"]
        lines.append("                  soft-iron scale x/y/z " + "/".join(
            f"{a:.3f}" for a in k) + " +/- " + "/".join(f"{a:.3f}" for a in ks))
    return lines


# ------------------------------------------------------------ attitude-referenced calibration
#
# A multirotor that hovers, translates and turns in yaw at small tilts shows neither the
# sphere the ellipsoid fit needs nor the steady tilt of a ground vehicle. But a first
# GNSS-aided pass without the magnetometer knows its attitude: where that pass's yaw sigma is
# small, the body field is ``m = A C_bn F_n + b`` with ``F_n`` the Earth's field (the World
# Magnetic Model's, estimated about it), ``C_bn`` the pass's attitude, ``b`` the hard iron and
# ``A = I + E`` the soft iron (E trace-free: the overall scale is the field's strength). That
# is linear in ``b`` (and nearly in ``F_n`` and ``E``: a few Gauss-Newton steps). ``F_n`` being
# estimated absorbs a constant yaw error of the first pass (a rotated field) and the model's
# own error; it leaves ``b`` to be told from ``F_n`` by the turns in yaw (and in tilt).

#: first-pass epochs whose yaw 1-sigma exceeds this (rad) are not used
ATTITUDE_MAX_YAW_SIGMA = 3.0 * np.pi / 180.0
#: the prior 1-sigma of the north and east components of the Earth's field about the World
#: Magnetic Model's (tesla): loose, so that the turns in yaw decide; they take up a constant
#: yaw error of the first pass (which rotates the field) and the model's declination error
ATTITUDE_FIELD_PRIOR_T = 5.0e-6
#: the down component is the model's (held there in the fit), with this 1-sigma (tesla: the
#: model's own uncertainty and local anomalies) in the offsets' sigmas. Only the tilts could
#: tell it from the vertical hard iron, and a vehicle that tilts little (a multirotor tilts
#: by a few degrees) tilts by not much more than the first pass's tilt errors: fitted against
#: those (a regressor that is mostly error) the down field was pulled towards zero, and the
#: vertical hard iron with it by 6-60 uT on a simulated multirotor
FIELD_DOWN_SIGMA_T = 0.5e-6
#: the first pass's attitude errors are taken as constant over blocks this long (s) and
#: independent from one block to the next (the offsets' sigmas)
ATTITUDE_ERROR_CORRELATION_S = 30.0
#: the turns in yaw of the used samples must cover at least this (rad): with less, the hard
#: iron cannot be told from the field (and the first pass's yaw error)
MIN_YAW_SPAN = 90.0 * np.pi / 180.0
#: the used samples must span at least this long (s) and number at least this many
MIN_ATTITUDE_SPAN_S = 30.0
MIN_ATTITUDE_SAMPLES = 100
#: at most this many samples are fitted (evenly thinned)
MAX_ATTITUDE_SAMPLES = 20000
#: the fitted field's inclination must lie this close to the model's (rad)
INCLINATION_TOLERANCE = 5.0 * np.pi / 180.0
#: residual RMS (per axis) above this share of the field strength: the field is disturbed or
#: the magnetometer not described by hard and soft iron
MAX_RESIDUAL_SHARE = 0.05
#: ... or above this many times what the sensor's noise and the attitude's sigmas explain
MAX_RESIDUAL_FACTOR = 3.0
#: the hard iron fitted on each half of the samples (in time) must agree to within this many
#: sigmas of their difference, or this (tesla), whichever is larger: else it varies in time
SPLIT_SIGMAS = 4.0
SPLIT_FLOOR_T = 1.0e-6
#: soft-iron terms are kept when each is determined to this 1-sigma and one is significant
SOFT_IRON_MAX_SIGMA = 0.01
SOFT_IRON_SIGNIFICANCE = 4.0
#: soft-iron terms beyond this are not a magnetometer's distortion but a failed fit; below
#: this one, not worth fitting (0.5 %: 0.3 deg of heading at most)
MAX_SOFT_IRON = 0.2
MIN_SOFT_IRON = 0.005
#: the full (symmetric) soft-iron matrix is fitted only where roll and pitch spread (1-sigma
#: over the used samples, deg) at least this much
MIN_TILT_SPREAD_FULL_DEG = 10.0


_HELD_T = 1e-11  #: the prior 1-sigma that holds the down field at the model's in the fit


def _soft_iron_basis(kind: str) -> np.ndarray:
    """(k, 3, 3) trace-free symmetric basis of the soft-iron term ``E``: "none";
    "horizontal" (the anisotropy in the body's x-y plane: what turns in yaw at small tilts
    show; its isotropic part is the horizontal field's strength, and its action on the
    vertical field a constant the vertical offset takes up); "full" (five terms)."""
    def sym(i, j):
        e = np.zeros((3, 3))
        e[i, j] = e[j, i] = 1.0
        return e
    if kind == "none":
        return np.zeros((0, 3, 3))
    if kind == "horizontal":
        return np.array([np.diag([1.0, -1.0, 0.0]), sym(0, 1)])
    return np.array([np.diag([1.0, -1.0, 0.0]), np.diag([1.0, 1.0, -2.0]) / 3.0, sym(0, 1),
                     sym(0, 2), sym(1, 2)])


def _attitude_lsq(m, c_bn, sigma, field0, basis):
    """Weighted least-squares fit (:func:`scipy.optimize.least_squares`) of
    ``m_k = (I + E) C_k F + b`` (``m`` (N, 3) tesla body, ``c_bn`` (N, 3, 3), ``sigma`` (N,)
    per-axis 1-sigma of each sample) with the prior ``F ~ field0`` (north and east 1-sigma
    :data:`ATTITUDE_FIELD_PRIOR_T`; down held). Returns (x, cov, residuals, design): ``x`` =
    b (3), F (3), soft-iron coefficients; ``cov`` its covariance from the weights; residuals
    (N, 3) at the solution; ``design`` (3N, p) the weighted Jacobian of the samples."""
    n, k = len(m), len(basis)
    w = 1.0 / sigma
    prior_sigma = np.array([ATTITUDE_FIELD_PRIOR_T, ATTITUDE_FIELD_PRIOR_T, _HELD_T])

    def unpack(x):
        return x[:3], x[3:6], np.eye(3) + np.einsum("i,ijk->jk", x[6:], basis)

    def residual(x):
        # weighted sample residuals, then the prior on the field as pseudo-observations
        b, f, e = unpack(x)
        r = (c_bn @ f) @ e.T + b - m
        return np.concatenate([(r * w[:, None]).reshape(-1), (f - field0) / prior_sigma])

    def jacobian(x):
        _, f, e = unpack(x)
        jac = np.zeros((n, 3, 6 + k))
        jac[:, :, :3] = np.eye(3)
        jac[:, :, 3:6] = np.einsum("ij,njk->nik", e, c_bn)
        if k:
            jac[:, :, 6:] = np.einsum("pij,nj->nip", basis, c_bn @ f)
        prior = np.zeros((3, 6 + k))
        prior[:, 3:6] = np.diag(1.0 / prior_sigma)
        return np.vstack([(jac * w[:, None, None]).reshape(3 * n, -1), prior])

    x = least_squares(residual, np.concatenate([np.zeros(3), field0, np.zeros(k)]),
                      jac=jacobian, method="lm", xtol=1e-12, ftol=1e-12).x
    b, f, e = unpack(x)
    r = m - ((c_bn @ f) @ e.T + b)
    a = jacobian(x)
    info = a.T @ a
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        cov = np.full(info.shape, np.inf)
    return x, cov, r, a[:-3]


def _residual_inflation(r: np.ndarray) -> float:
    """Variance inflation for time-correlated residuals (an AR(1) reading of their lag-1
    autocorrelation, pooled over the axes): ``(1 + rho) / (1 - rho)``, at least 1."""
    r = r - r.mean(axis=0)
    den = float(np.sum(r[:-1] ** 2))
    rho = float(np.sum(r[1:] * r[:-1]) / den) if den > 0 else 0.0
    rho = min(max(rho, 0.0), 0.98)
    return (1.0 + rho) / (1.0 - rho)


def calibrate_from_attitude(time_s, field_t, attitude, model_field_ned_t,
                            noise_t: float | None = None) -> dict:
    """Attitude-referenced calibration of magnetometer samples (``time_s`` s, ``field_t``
    (N, 3) body, tesla) against a first pass's attitude ``attitude`` (a
    :class:`insproc.solution.NavSolution`: ``time_s``, ``euler``, ``euler_sigma``) and the
    World Magnetic Model field ``model_field_ned_t`` (NED, tesla). A report dict as
    :func:`calibrate`'s with ``attitude_referenced`` set: offsets with 1-sigmas (from the
    time-correlation-inflated residuals and from the first pass's attitude sigmas), the soft
    iron ("none", "horizontal" or "full", see :func:`_soft_iron_basis`) where the motion
    determines it, the fitted field's
    strength and inclination against the model's, the yaw span, the halves' offsets; accepted
    on the checks in the module's constants, else ``note`` says why."""
    from scipy.spatial.transform import Rotation, Slerp

    from ..nav.attitude import rotation_from_euler

    model = np.asarray(model_field_ned_t, float)
    strength0 = float(np.linalg.norm(model))
    horizontal0 = float(np.hypot(model[0], model[1]))
    dip0 = float(np.arctan2(model[2], horizontal0))
    report: dict = {"accepted": False, "attitude_referenced": True, "soft_iron": "none",
                    "model_strength_uT": strength0 * 1e6,
                    "model_inclination_deg": float(np.degrees(dip0))}
    t = np.asarray(time_s, float)
    m = np.asarray(field_t, float)
    st, eu, es = (np.asarray(attitude.time_s, float), np.asarray(attitude.euler, float),
                  np.asarray(attitude.euler_sigma, float))
    good_epoch = np.all(np.isfinite(eu), axis=1) & np.all(np.isfinite(es), axis=1)
    st, eu, es = st[good_epoch], eu[good_epoch], es[good_epoch]
    if len(st) < 2:
        report.update(samples=0, note="the first pass gave no attitude")
        return report
    inside = (t >= st[0]) & (t <= st[-1]) & np.all(np.isfinite(m), axis=1)
    t, m = t[inside], m[inside]
    k = np.clip(np.searchsorted(st, t), 1, len(st) - 1)
    # the sigmas of the nearer epoch; a sample whose neighbours straddle a gap is not used
    near = np.where(t - st[k - 1] < st[k] - t, k - 1, k)
    sig = es[near]
    use = (sig[:, 2] <= ATTITUDE_MAX_YAW_SIGMA) & (st[k] - st[k - 1] < 1.0)
    if use.sum() > MAX_ATTITUDE_SAMPLES:
        keep = np.flatnonzero(use)[np.linspace(0, use.sum() - 1, MAX_ATTITUDE_SAMPLES)
                                   .astype(int)]
        use = np.zeros(len(t), bool)
        use[keep] = True
    t, m, sig, yaw_sig_all = t[use], m[use], sig[use], es[:, 2]
    report["samples"] = int(len(t))
    report["max_yaw_sigma_deg"] = float(np.degrees(ATTITUDE_MAX_YAW_SIGMA))
    report["first_pass_yaw_sigma_median_deg"] = float(np.degrees(np.median(yaw_sig_all)))
    if len(t) < MIN_ATTITUDE_SAMPLES or t[-1] - t[0] < MIN_ATTITUDE_SPAN_S:
        span = float(t[-1] - t[0]) if len(t) else 0.0
        report["note"] = (f"only {len(t)} magnetometer samples over {span:.0f} s where the "
                          f"first pass (GNSS, no magnetometer) held the yaw to "
                          f"{np.degrees(ATTITUDE_MAX_YAW_SIGMA):g} deg (need "
                          f"{MIN_ATTITUDE_SAMPLES} over {MIN_ATTITUDE_SPAN_S:g} s): the motion "
                          "does not show the heading; calibrate the compass onboard")
        return report
    rot = Slerp(st, Rotation.from_quat(rotation_from_euler(eu).as_quat()))(t)
    c_bn = rot.inv().as_matrix()
    yaw = np.sort(np.mod(rot.as_euler("ZYX")[:, 0], 2.0 * np.pi))
    gap = float(np.max(np.diff(np.concatenate([yaw, yaw[:1] + 2.0 * np.pi]))))
    yaw_span = 2.0 * np.pi - gap
    report["yaw_span_deg"] = float(np.degrees(yaw_span))
    report["time_span_s"] = float(t[-1] - t[0])
    # per-sample 1-sigma per axis: the sensor's noise (from the residuals of a first fit
    # unless given) and the attitude's: a yaw error moves the body field by F_h * dyaw, a
    # tilt error by about |F| * dtilt
    att_var = horizontal0 ** 2 * sig[:, 2] ** 2 + strength0 ** 2 * 0.5 * (
        sig[:, 0] ** 2 + sig[:, 1] ** 2)
    if noise_t is None:
        # the sensor's white noise from the second differences of consecutive samples (robust
        # to the steps of a disturbance), not from the fit's residuals, which a disturbance
        # would inflate: the residuals are checked against it
        d2 = np.diff(np.asarray(field_t, float)[np.all(np.isfinite(field_t), axis=1)], 2,
                     axis=0)
        noise = float(1.4826 * np.median(np.abs(d2)) / np.sqrt(6.0)) if len(d2) else 0.3e-6
        noise = max(noise, 0.05e-6)
    else:
        noise = noise_t
    keep = np.ones(len(t), bool)
    fits = {}
    for _ in range(3):
        s = np.sqrt(noise ** 2 + att_var)
        x, cov, r, _ = _attitude_lsq(m[keep], c_bn[keep], s[keep], model, _soft_iron_basis(
            "none"))
        # outliers (disturbed samples): residual norms beyond OUTLIER_SIGMAS robust sigmas
        e = np.eye(3)
        full_r = m - ((c_bn @ x[3:6]) @ e.T + x[:3])
        norm = np.linalg.norm(full_r, axis=1)
        mad = 1.4826 * np.median(norm[keep])
        new_keep = norm <= OUTLIER_SIGMAS * max(mad, 1e-12)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    s = np.sqrt(noise ** 2 + att_var)
    # the full matrix only where the tilts spread widely: its third column acts on the
    # vertical field, which a vehicle that stays level never turns into the horizontal
    tilt_spread = float(np.degrees(np.min(np.std(rot.as_euler("ZYX")[keep, 1:], axis=0))))
    report["tilt_spread_deg"] = tilt_spread
    kinds = ("none", "horizontal", "full") if tilt_spread >= MIN_TILT_SPREAD_FULL_DEG \
        else ("none", "horizontal")
    ck, w = c_bn[keep], 1.0 / s[keep]
    block = np.floor((t[keep] - t[keep][0]) / ATTITUDE_ERROR_CORRELATION_S).astype(int)

    def covariances(fit, basis):
        """(total, attitude part, inflation) of a fit's parameters: the weighted fit's
        covariance scaled by the residuals' reduced chi-square and their time correlation,
        plus what the first pass's attitude errors (independent from one block of
        ATTITUDE_ERROR_CORRELATION_S to the next, constant within one: a constant error over
        the whole log is only a rotated field, which the fit takes up) and the model's down
        field (held in the fit) move them by."""
        x, cov, r, design = fit
        dof = max(3 * int(keep.sum()) - len(x), 1)
        chi2 = float(np.sum((r / s[keep, None]) ** 2) / dof)
        inflation = _residual_inflation(r)
        f = x[3:6]
        e_mat = np.eye(3) + np.einsum("i,ijk->jk", x[6:], basis)
        # d m_k / d phi (a small NED rotation error of the first pass's attitude): C_k [F x]
        fx = np.array([[0.0, -f[2], f[1]], [f[2], 0.0, -f[0]], [-f[1], f[0], 0.0]])
        dm_dphi = np.einsum("ij,njk,kl->nil", e_mat, ck, fx)
        gain = cov @ design.T  # (p, 3N): parameter change per weighted residual
        per_sample = np.einsum("pnj,njk->npk", gain.reshape(len(x), -1, 3),
                               dm_dphi * w[:, None, None])  # (N, p, 3)
        sens = np.zeros((block[-1] + 1, len(x), 3))
        np.add.at(sens, block, per_sample * sig[keep][:, None, :])
        cov_att = np.einsum("bpk,bqk->pq", sens, sens)
        sens_down = gain @ design[:, 5]
        total = cov * max(chi2, 1.0) * inflation + cov_att \
            + FIELD_DOWN_SIGMA_T ** 2 * np.outer(sens_down, sens_down)
        return total, cov_att, inflation

    for kind in kinds:
        fits[kind] = _attitude_lsq(m[keep], c_bn[keep], s[keep], model, _soft_iron_basis(kind))
    chosen = "none"
    for kind in kinds[1:]:
        x, _, r, _ = fits[kind]
        p = x[6:]
        ps = np.sqrt(np.clip(np.diagonal(covariances(fits[kind], _soft_iron_basis(kind))[0])
                             [6:], 0.0, None))
        if (np.all(ps <= SOFT_IRON_MAX_SIGMA) and np.all(np.abs(p) <= MAX_SOFT_IRON)
                and np.max(np.abs(p)) >= MIN_SOFT_IRON
                and np.any(np.abs(p) > SOFT_IRON_SIGNIFICANCE * ps)
                and np.sqrt(np.mean(r ** 2)) < np.sqrt(np.mean(fits[chosen][2] ** 2))):
            chosen = kind
    x, cov, r, design = fits[chosen]
    basis = _soft_iron_basis(chosen)
    cov_total, cov_att, inflation = covariances(fits[chosen], basis)
    f_fit = x[3:6]
    e_mat = np.eye(3) + np.einsum("i,ijk->jk", x[6:], basis)
    sigma = np.sqrt(np.clip(np.diagonal(cov_total), 0.0, None))
    b, b_sig = x[:3], sigma[:3]
    strength = float(np.linalg.norm(f_fit))
    dip = float(np.arctan2(f_fit[2], np.hypot(f_fit[0], f_fit[1])))
    decl_offset = float(np.arctan2(f_fit[1], f_fit[0]) - np.arctan2(model[1], model[0]))
    # the strength's sigma along the field's direction
    u = f_fit / strength
    strength_sig = float(np.sqrt(max(u @ cov_total[3:6, 3:6] @ u, 0.0)))
    rms = float(np.sqrt(np.mean(r ** 2)))
    # the halves (in time) fitted on their own: a hard iron that varies in time disagrees
    idx = np.flatnonzero(keep)
    halves = []
    for part in (idx[: len(idx) // 2], idx[len(idx) // 2:]):
        xh, covh, rh, _ = _attitude_lsq(m[part], c_bn[part], s[part], model, basis)
        dofh = max(3 * len(part) - len(xh), 1)
        scale = max(float(np.sum((rh / s[part, None]) ** 2) / dofh), 1.0) \
            * _residual_inflation(rh)
        halves.append((xh[:3], np.diagonal(covh)[:3] * scale + 2.0 * np.diagonal(cov_att)[:3]))
    split = halves[0][0] - halves[1][0]
    split_sig = np.sqrt(halves[0][1] + halves[1][1])
    scale_k, scale_sig = np.ones(3), np.zeros(3)
    correction = None
    if chosen != "none":
        cov_e = cov_total[6:, 6:]
        e_sig = np.sqrt(np.clip([np.einsum("i,ij,j->", bb, cov_e, bb) for bb in
                                 basis.reshape(len(basis), 9).T], 0.0, None)).reshape(3, 3)
        correction = np.linalg.inv(e_mat)
        report["soft_iron_sigma"] = e_sig.tolist()
    report.update({
        "soft_iron": chosen,
        "soft_iron_matrix": e_mat.tolist(),
        "soft_iron_max": float(np.max(np.abs(e_mat - np.eye(3)))),
        "soft_iron_correction": None if correction is None else correction.tolist(),
        "offsets_uT": (b * 1e6).tolist(), "offsets_sigma_uT": (b_sig * 1e6).tolist(),
        "scale": scale_k.tolist(), "scale_sigma": scale_sig.tolist(),
        "field_ned_uT": (f_fit * 1e6).tolist(),
        "field_ned_sigma_uT": (sigma[3:6] * 1e6).tolist(),
        "strength_uT": strength * 1e6, "strength_sigma_uT": strength_sig * 1e6,
        "inclination_deg": float(np.degrees(dip)),
        "declination_offset_deg": float(np.degrees(np.angle(np.exp(1j * decl_offset)))),
        "residual_rms_uT": rms * 1e6, "noise_uT": noise * 1e6,
        "attitude_sigma_median_deg": np.degrees(np.median(sig[keep], axis=0)).tolist(),
        "residual_inflation": inflation,
        "halves_offsets_uT": [(h[0] * 1e6).tolist() for h in halves],
        "halves_difference_sigma_uT": (split_sig * 1e6).tolist(),
        "outliers": int((~keep).sum()), "samples": int(keep.sum())})
    expected = float(np.sqrt(noise ** 2 + np.mean(att_var[keep])))
    report["expected_residual_uT"] = expected * 1e6
    worst = float(np.max(b_sig))
    off = strength / strength0 - 1.0
    bad_split = np.abs(split) > np.maximum(SPLIT_SIGMAS * split_sig, SPLIT_FLOOR_T)
    if yaw_span < MIN_YAW_SPAN:
        report["note"] = (f"the vehicle turned through only {np.degrees(yaw_span):.0f} deg of "
                          f"yaw where the first pass held its heading (need "
                          f"{np.degrees(MIN_YAW_SPAN):.0f}): the hard iron cannot be told from "
                          "the Earth's field; turn the vehicle round, or calibrate the compass "
                          "onboard")
    elif rms > min(MAX_RESIDUAL_SHARE * strength0, MAX_RESIDUAL_FACTOR * expected):
        report["note"] = (f"the field does not follow the attitude (residual {rms * 1e6:.1f} uT "
                          f"RMS against {expected * 1e6:.2f} uT from the sensor's noise and "
                          "the first pass's attitude): disturbed "
                          "(motor currents, metal nearby) or a magnetometer that hard and soft "
                          "iron do not describe")
    elif np.any(bad_split):
        i = int(np.argmax(np.abs(split) / np.maximum(split_sig, 1e-15)))
        report["note"] = (f"the hard iron changes during the log (the halves differ by "
                          f"{split[i] * 1e6:+.1f} +/- {split_sig[i] * 1e6:.1f} uT on "
                          f"{'xyz'[i]}): a time-varying disturbance (motor currents, a "
                          "payload); not calibrated")
    elif not worst <= MAX_OFFSET_SIGMA_T:
        report["note"] = (f"offsets not determined well enough (1-sigma up to "
                          f"{worst * 1e6:.1f} uT, need {MAX_OFFSET_SIGMA_T * 1e6:g})")
    elif abs(off) > STRENGTH_TOLERANCE:
        report["note"] = (f"fitted field strength {strength * 1e6:.1f} uT is {off:+.0%} off "
                          f"the World Magnetic Model's {strength0 * 1e6:.1f} uT: disturbed or "
                          "wrongly scaled")
    elif abs(dip - dip0) > INCLINATION_TOLERANCE:
        report["note"] = (f"fitted field inclination {np.degrees(dip):.1f} deg is "
                          f"{np.degrees(dip - dip0):+.1f} deg off the World Magnetic Model's "
                          f"{np.degrees(dip0):.1f}: disturbed, or the magnetometer is not "
                          "aligned with the IMU")
    else:
        report["accepted"] = True
    return report


def calibrate_log_from_attitude(log: Log, attitude_pass, warnings: list[str],
                                earlier: dict | None = None):
    """:func:`calibrate_from_attitude` on ``log.mag`` against the World Magnetic Model at the
    first GNSS fix: (report, calibrated MagData or None), with a warning. ``earlier``: the
    refused report of :func:`calibrate_log` (its note is kept as ``sample_fit_note``).

    ``attitude_pass(mag)``: the attitude (a :class:`insproc.solution.NavSolution`) of a
    GNSS-aided pass with ``mag`` aiding the heading, or without magnetic heading aiding for
    None (an :class:`insproc.errors.InsprocError` it raises refuses the calibration). The
    fit against the pass without it is refined once against a pass with the fitted
    calibration: in hover the GNSS alone holds the yaw poorly, most of all just after the
    turns in yaw, and those errors follow the heading into the offsets (on a simulated
    multirotor 0.09-0.24 uT of horizontal offset error, 0.04-0.13 after the refinement). The
    refined fit is kept when it is accepted too."""
    from .align import log_date, magnetic_model

    lla0 = log.gnss.lla[np.flatnonzero(log.gnss.usable())[0]]
    said: list[str] = []  # calibrate_log has said what the date is
    field_ned, _, _, model = magnetic_model(lla0, log_date(log, said))
    warnings += [w for w in said if w not in warnings]
    from ..errors import InsprocError

    try:
        first = attitude_pass(None)
    except InsprocError as exc:
        first, failed = None, str(exc)
    if first is None:
        report = {"accepted": False, "attitude_referenced": True, "samples": 0,
                  "note": f"the first pass (GNSS, no magnetometer) failed: {failed}"}
    else:
        report = calibrate_from_attitude(log.mag.time_s, log.mag.field_t, first, field_ned)
    report["passes"] = 1
    if report["accepted"]:
        try:
            second = attitude_pass(apply_calibration(log.mag, report))
            refined = calibrate_from_attitude(log.mag.time_s, log.mag.field_t, second,
                                              field_ned)
        except InsprocError as exc:
            refined = {"accepted": False, "note": f"the second pass failed: {exc}"}
        if refined["accepted"]:
            refined.update(passes=2, first_pass_offsets_uT=report["offsets_uT"])
            report = refined
        else:
            report["refinement_note"] = refined["note"]
    report["model"] = model
    if earlier is not None:
        report["sample_fit_note"] = earlier.get("note")
    if not report["accepted"]:
        warnings.append(f"magnetometer calibration from the log refused: {report['note']}"
                        + (f" (and the fit to the samples alone: {earlier['note']})"
                           if earlier and earlier.get("note") else ""))
        return report, None
    return report, accepted_calibration(log.mag, report, warnings)


def needs_attitude_fit(report: dict | None) -> bool:
    """Whether a refused :func:`calibrate_log` report leaves the attitude-referenced fit to
    try: the log has GNSS (for the first pass and the model)."""
    return bool(report) and not report.get("accepted") \
        and "no GNSS" not in report.get("note", "")
