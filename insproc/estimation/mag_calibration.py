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
    """The magnetometer with an accepted calibration applied: ``k * (m - b)``."""
    b = np.asarray(report["offsets_uT"]) * 1e-6
    k = np.asarray(report["scale"])
    return dataclasses.replace(mag, field_t=(mag.field_t - b) * k, calibrated=True,
                               name=f"{mag.name} (calibrated by insproc)")


def calibrate_log(log: Log, warnings: list[str], ground_vehicle: bool = False):
    """Calibrate ``log.mag`` against the World Magnetic Model at the first GNSS fix: (report,
    calibrated MagData or None), with a warning saying what was done or why not. A
    ``ground_vehicle`` whose motion is too flat for the full fit gets the horizontal-only one
    (:func:`calibrate_horizontal`)."""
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
        warnings.append(f"magnetometer calibration from the log refused: {report['note']}")
        return report, None
    b, s = report["offsets_uT"], report["offsets_sigma_uT"]
    if report.get("horizontal_only"):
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
    return report, apply_calibration(log.mag, report)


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
    lines = [f"    magnetometer: hard iron x/y/z {b[0]:+.2f}/{b[1]:+.2f}/{b[2]:+.2f} +/- "
             f"{s[0]:.2f}/{s[1]:.2f}/{s[2]:.2f} uT, field {report['strength_uT']:.1f} uT "
             f"(World Magnetic Model {report['model_strength_uT']:.1f})"]
    if report.get("soft_iron"):
        k, ks = report["scale"], report["scale_sigma"]
        lines.append("                  soft-iron scale x/y/z " + "/".join(
            f"{a:.3f}" for a in k) + " +/- " + "/".join(f"{a:.3f}" for a in ks))
    return lines
