"""IMU scale-factor sigma identification, where the log's motion shows the scale factors.

A gyro scale-factor error ``s`` turns a rotation by ``theta`` into an attitude error ``s theta``:
a car that keeps turning one way (a racetrack, a roundabout) gains 0.3 deg of heading per
half lap from 3000 ppm, which no bias explains, and it grows through a GNSS outage. A log
whose vehicle hardly rotates about an axis says nothing about that axis's scale factor, and an
accelerometer scale factor only shows where the specific force on an axis changes by a large
share of g (on a level vehicle the vertical one is indistinguishable from the bias).

So the scale-factor states (:attr:`insproc.config.ImuModel.estimate_scale_factors`) are tried
only for the sensors whose motion is large enough (:func:`excitation`, :func:`shown_by_motion`):
their 1-sigma (one value per triad, log space) is searched by the innovation likelihood of the
same quick passes as the rest of the noise model (:mod:`.tuning`), and the states are kept
only when the best likelihood beats the model without them by more than the chi-square
threshold of the likelihood-ratio test (:data:`LR_PROBABILITY`, one degree of freedom per
sigma searched). The curvature of the likelihood at the optimum gives the sigma's uncertainty
as a factor, as for the other parameters. When kept, the triad the motion does not show gets
its states too (the filter estimates both triads or neither) with a small sigma
(:data:`HELD_PPM`), so that they neither help nor hurt.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..chisquare import chi2
from ..config import G0, Config
from .state_index import N_CORE, N_SCALE, SA, SG, StateLayout

#: the motion is summed over blocks this long before its size is taken, s: vibration and
#: noise average out inside a block, turns do not
EXCITATION_BLOCK_S = 1.0
#: a gyro's scale factor is tried when the vehicle rotates at least this much about one body
#: axis within the passes' stretch (the sum of the blocks' absolute angles): two full turns,
#: e.g. four 180-degree turns of a racetrack; 3000 ppm then leaves 2.2 deg unexplained
MIN_ROTATION_RAD = 4.0 * math.pi
#: an accelerometer's scale factor is tried when the specific force on one body axis spans at
#: least this (5th to 95th percentile of the block means): half a g of manoeuvring
MIN_FORCE_SPAN_M_S2 = 0.5 * G0
#: likelihood-ratio test: the states are kept when 2 (L_with - L_without) exceeds the
#: chi-square quantile at this probability (degrees of freedom: the sigmas searched)
LR_PROBABILITY = 0.99
#: search range of the sigmas, ppm (10 ppm is a navigation-grade IMU, 30000 ppm a 3 % error)
BOUNDS_PPM = (10.0, 30000.0)
#: sigma of the triad the motion does not show when the other triad's states are kept, ppm
HELD_PPM = 100.0
#: forward passes at most for the search (the starting point and the model without included)
MAX_EVALUATIONS = 12
#: the triads: name, ImuModel sigma attribute, report name
TRIADS = (("gyro", "gyro_scale_sigma", "gyro_scale_sigma_ppm"),
          ("accel", "accel_scale_sigma", "accel_scale_sigma_ppm"))


def excitation(dt, dtheta, dvel) -> dict:
    """How much the motion shows the scale factors: per body axis (x, y, z), the rotation (sum
    over :data:`EXCITATION_BLOCK_S` blocks of the absolute net angle, rad) and the span of the
    blocks' mean specific force (5th to 95th percentile, m/s^2). ``dt`` (N,) s and the
    increments ``dtheta`` (N, 3) rad and ``dvel`` (N, 3) m/s of the stretch the passes use."""
    dt = np.asarray(dt, float)
    n = len(dt)
    if n < 2:
        return {"rotation_rad": [0.0] * 3, "force_span_m_s2": [0.0] * 3, "duration_s": 0.0}
    k = max(1, int(round(EXCITATION_BLOCK_S / float(np.median(dt)))))
    m = n // k
    if m < 1:
        return {"rotation_rad": [0.0] * 3, "force_span_m_s2": [0.0] * 3,
                "duration_s": float(dt.sum())}
    blocks = slice(0, m * k)
    angle = np.asarray(dtheta, float)[blocks].reshape(m, k, 3).sum(axis=1)
    block_dt = dt[blocks].reshape(m, k).sum(axis=1)
    force = np.asarray(dvel, float)[blocks].reshape(m, k, 3).sum(axis=1) / block_dt[:, None]
    span = np.percentile(force, 95, axis=0) - np.percentile(force, 5, axis=0)
    return {"rotation_rad": [float(x) for x in np.abs(angle).sum(axis=0)],
            "force_span_m_s2": [float(x) for x in span], "duration_s": float(dt.sum())}


def shown_by_motion(exc: dict) -> dict:
    """Per triad ("gyro", "accel"), whether the motion (:func:`excitation`) shows its scale
    factors on at least one axis, and which axes."""
    rot = np.asarray(exc["rotation_rad"], float)
    span = np.asarray(exc["force_span_m_s2"], float)
    axes = {"gyro": [a for a, r in zip("xyz", rot) if r >= MIN_ROTATION_RAD],
            "accel": [a for a, s in zip("xyz", span) if s >= MIN_FORCE_SPAN_M_S2]}
    return {name: {"shown": bool(ax), "axes": ax} for name, ax in axes.items()}


def with_scale_states(layout: StateLayout, init, imu, indices=()):
    """``layout`` with the scale-factor states (the aux states move :data:`N_SCALE` along),
    ``init`` with their prior (``imu.accel_scale_sigma``, ``imu.gyro_scale_sigma``) inserted
    in its covariance, and the error-state ``indices`` (e.g. the GNSS lever-arm, delay and
    error states; -1: off) moved with the aux states."""
    if layout.scale_factors:
        return layout, init, tuple(indices)
    new = StateLayout(scale_factors=True, aux=list(layout.aux))
    old = np.r_[0:N_CORE, N_CORE + N_SCALE:new.size]
    P0 = np.zeros((new.size, new.size))
    P0[np.ix_(old, old)] = init.P0
    P0[SA, SA] = np.eye(3) * imu.accel_scale_sigma ** 2
    P0[SG, SG] = np.eye(3) * imu.gyro_scale_sigma ** 2
    moved = tuple(int(i) + N_SCALE if i >= N_CORE else int(i) for i in indices)
    return new, dataclasses.replace(init, P0=P0), moved


def _fixed_by_user(config: Config) -> str | None:
    keys = ("imu.estimate_scale_factors", "imu.gyro_scale_sigma", "imu.accel_scale_sigma")
    given = [k for k in keys if k in config.fixed_noise]
    if config.imu.estimate_scale_factors or given:
        return ("the configuration estimates the scale factors already"
                if config.imu.estimate_scale_factors else
                "set in the configuration file (" + ", ".join(given) + ")")
    return None


def identify(evaluate, loglik, config: Config, exc: dict) -> tuple[Config, dict]:
    """The configuration with the scale-factor states switched on and their sigmas identified,
    when the motion shows them and the likelihood-ratio test takes them; else ``config``.

    ``evaluate(config) -> innovations`` runs a quick pass (the layout with the scale-factor
    states when ``config.imu.estimate_scale_factors``); ``loglik(innovations) -> float`` is the
    likelihood :func:`insproc.estimation.tuning.identify` maximizes; ``exc``:
    :func:`excitation` of the passes' stretch. Returns the report (plain JSON): ``tried``,
    ``kept``, the note, the excitation, the log-likelihoods, and the triads' parameter entries
    in the form of :func:`insproc.estimation.tuning.identify`'s (``parameters``).
    """
    from .tuning import MIN_CURVATURE, STEPS, _line_search

    shown = shown_by_motion(exc)
    report = {"tried": False, "kept": False, "excitation": exc, "shown_by_motion": shown,
              "parameters": {}}
    fixed = _fixed_by_user(config)
    if fixed:
        report["note"] = f"not identified: {fixed}"
        return config, report
    triads = [t for t in TRIADS if shown[t[0]]["shown"]]
    if not triads:
        rot = max(exc["rotation_rad"])
        report["note"] = (f"not identified: the motion does not show them (at most "
                          f"{math.degrees(rot):.0f} deg of rotation about a body axis, "
                          f"{math.degrees(MIN_ROTATION_RAD):.0f} needed; specific force spans "
                          f"at most {max(exc['force_span_m_s2']):.2f} m/s^2, "
                          f"{MIN_FORCE_SPAN_M_S2:.2f} needed)")
        return config, report
    report["tried"] = True
    lo = math.log(BOUNDS_PPM[0] * 1e-6)
    hi = math.log(BOUNDS_PPM[1] * 1e-6)
    x0 = np.array([min(max(math.log(max(getattr(config.imu, attr), 1e-300)), lo), hi)
                   for _, attr, _ in triads])
    count = {"n": 0, "failed": 0}
    cache: dict = {}

    def config_at(x) -> Config:
        values = {attr: HELD_PPM * 1e-6 for _, attr, _ in TRIADS}
        values.update({attr: float(math.exp(xi)) for (_, attr, _), xi in zip(triads, x)})
        return dataclasses.replace(config, imu=dataclasses.replace(
            config.imu, estimate_scale_factors=True, **values))

    def run(cfg) -> float:
        count["n"] += 1
        try:
            return float(loglik(evaluate(cfg)))
        except Exception:  # noqa: BLE001 - a diverging candidate is a bad candidate
            count["failed"] += 1
            return -math.inf

    def score(x) -> float:
        key = tuple(np.round(x, 6))
        if key not in cache:
            if np.any(x < lo - 1e-9) or np.any(x > hi + 1e-9) or count["n"] >= MAX_EVALUATIONS:
                return -math.inf
            cache[key] = run(config_at(x))
        return cache[key]

    without = run(config)
    x = x0.copy()
    curvature = np.full(len(triads), np.nan)
    for step in STEPS:
        for i in range(len(triads)):
            x, curvature[i], _ = _line_search(score, x, i, step, score(x))
    best = score(x)
    gain = best - without
    threshold = 0.5 * float(chi2.ppf(LR_PROBABILITY, len(triads)))
    report.update(loglik_without=without, loglik_with=best, loglik_gain=gain,
                  loglik_threshold=threshold, evaluations=count["n"],
                  failed_evaluations=count["failed"])
    names = ", ".join(t[0] for t in triads)
    if not (gain > threshold):
        report["note"] = (f"{names} scale factors tried (the motion shows them) and not kept: "
                          f"log-likelihood gain {gain:.2f}, {threshold:.2f} needed")
        return config, report
    report["kept"] = True
    tuned = config_at(x)
    for i, (name, attr, pname) in enumerate(triads):
        value = math.exp(x[i]) * 1e6
        shows = ("rotation about" if name == "gyro" else "specific force on")
        entry = {"value": value, "start": math.exp(x0[i]) * 1e6, "bounds": list(BOUNDS_PPM),
                 "at_bound": bool(abs(x[i] - lo) < 1e-6 or abs(x[i] - hi) < 1e-6),
                 "preset": getattr(config.imu, attr) * 1e6,
                 "source_of_start": f"preset / configuration (shown by the {shows} "
                                    f"{', '.join(shown[name]['axes'])})"}
        ci = curvature[i]
        if np.isfinite(ci) and ci > MIN_CURVATURE:
            factor = math.exp(1.0 / math.sqrt(ci))
            entry.update(sigma_factor=factor, range_1sigma=[value / factor, value * factor],
                         identified=True)
        else:
            entry.update(sigma_factor=None, identified=False)
        report["parameters"][pname] = entry
    held = [t[0] for t in TRIADS if t not in triads]
    report["note"] = (f"{names} scale factors estimated: log-likelihood gain {gain:.2f} over "
                      f"the model without them ({threshold:.2f} needed)"
                      + (f"; {', '.join(held)} scale factors held at {HELD_PPM:g} ppm (the "
                         "motion does not show them)" if held else ""))
    return tuned, report


def format_report(report: dict | None) -> list[str]:
    """Summary line of the scale-factor identification (the parameters are printed with the
    other identified ones)."""
    if not report:
        return []
    return [f"  scale factors: {report.get('note', '')}"]
