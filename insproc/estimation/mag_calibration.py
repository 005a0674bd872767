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


def coverage(field_t: np.ndarray, strength_t: float) -> np.ndarray:
    """1-sigma spread of the samples along the principal directions, largest first, relative
    to the field strength: how much of the ellipsoid the motion showed."""
    cov = np.cov(np.asarray(field_t, float).T)
    return np.sqrt(np.clip(np.linalg.eigvalsh(cov)[::-1], 0.0, None)) / strength_t


def sphere_fit(field_t: np.ndarray):
    """Linear least-squares sphere ``|m - b| = R``: (b (3,), R)."""
    m = np.asarray(field_t, float)
    a = np.column_stack([2.0 * m, np.ones(len(m))])
    p, *_ = np.linalg.lstsq(a, np.einsum("ij,ij->i", m, m), rcond=None)
    b = p[:3]
    return b, float(np.sqrt(max(p[3] + b @ b, 0.0)))


def ellipsoid_fit(field_t: np.ndarray, soft_iron: bool):
    """Least-squares fit of ``|k * (m - b)| = R`` (``k`` ones unless ``soft_iron``), robust to
    a few disturbed samples. Returns a dict: offsets_t, scale, strength_t, their 1-sigmas
    (same keys + ``_sigma``), residual_rms_t, samples, outliers."""
    m = np.asarray(field_t, float)
    b0, r0 = sphere_fit(m)
    n_a = 2 if soft_iron else 0

    def unpack(p):
        a = np.zeros(3)
        if soft_iron:
            a = np.array([p[4], p[5], -p[4] - p[5]])
        return p[:3], p[3], np.exp(a)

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
    out = {"offsets_t": b, "offsets_t_sigma": sig[:3], "strength_t": float(r),
           "strength_t_sigma": float(sig[3]), "scale": k, "scale_sigma": np.zeros(3),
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
    worst = float(np.max(fit["offsets_t_sigma"]))
    off = fit["strength_t"] / model_strength_t - 1.0
    if not worst <= MAX_OFFSET_SIGMA_T:
        report["note"] = (f"offsets not determined well enough (1-sigma up to "
                          f"{worst * 1e6:.1f} uT, need {MAX_OFFSET_SIGMA_T * 1e6:g})")
    elif abs(off) > STRENGTH_TOLERANCE:
        report["note"] = (f"fitted field strength {fit['strength_t'] * 1e6:.1f} uT is "
                          f"{off:+.0%} off the World Magnetic Model's "
                          f"{model_strength_t * 1e6:.1f} uT: disturbed or wrongly scaled")
    else:
        report["accepted"] = True
    return report


def apply_calibration(mag: MagData, report: dict) -> MagData:
    """The magnetometer with an accepted calibration applied: ``k * (m - b)``."""
    b = np.asarray(report["offsets_uT"]) * 1e-6
    k = np.asarray(report["scale"])
    return dataclasses.replace(mag, field_t=(mag.field_t - b) * k, calibrated=True,
                               name=f"{mag.name} (calibrated by insproc)")


def calibrate_log(log: Log, warnings: list[str]):
    """Calibrate ``log.mag`` against the World Magnetic Model at the first GNSS fix: (report,
    calibrated MagData or None), with a warning saying what was done or why not."""
    from .align import log_date, magnetic_model

    if log.gnss is None or not log.gnss.usable().any():
        return {"accepted": False, "note": "no GNSS fix for the magnetic model"}, None
    lla0 = log.gnss.lla[np.flatnonzero(log.gnss.usable())[0]]
    field_ned, _, _, model = magnetic_model(lla0, log_date(log, warnings))
    report = calibrate(log.mag.field_t, float(np.linalg.norm(field_ned)))
    report["model"] = model
    if not report["accepted"]:
        warnings.append(f"magnetometer calibration from the log refused: {report['note']}")
        return report, None
    b, s = report["offsets_uT"], report["offsets_sigma_uT"]
    warnings.append(
        "magnetometer offsets not applied in the log: fitted hard iron "
        f"({b[0]:+.2f}, {b[1]:+.2f}, {b[2]:+.2f}) +/- ({s[0]:.2f}, {s[1]:.2f}, {s[2]:.2f}) uT"
        + (", soft-iron scale " + "/".join(f"{k:.3f}" for k in report["scale"])
           if report["soft_iron"] else "")
        + f", field {report['strength_uT']:.1f} uT (model {report['model_strength_uT']:.1f}); "
        "magnetic heading aiding uses the calibrated field ([aiding] mag_calibration = \"off\" "
        "disables)")
    return report, apply_calibration(log.mag, report)


def format_calibration(report: dict) -> list[str]:
    """Summary lines for a calibration report (see :func:`calibrate`)."""
    if not report:
        return []
    if not report.get("accepted"):
        return [f"    magnetometer: not calibrated ({report.get('note', '?')})"]
    b, s = report["offsets_uT"], report["offsets_sigma_uT"]
    lines = [f"    magnetometer: hard iron x/y/z {b[0]:+.2f}/{b[1]:+.2f}/{b[2]:+.2f} +/- "
             f"{s[0]:.2f}/{s[1]:.2f}/{s[2]:.2f} uT, field {report['strength_uT']:.1f} uT "
             f"(World Magnetic Model {report['model_strength_uT']:.1f})"]
    if report.get("soft_iron"):
        k, ks = report["scale"], report["scale_sigma"]
        lines.append("                  soft-iron scale x/y/z " + "/".join(
            f"{a:.3f}" for a in k) + " +/- " + "/".join(f"{a:.3f}" for a in ks))
    return lines
