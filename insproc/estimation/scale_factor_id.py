"""IMU scale-factor sigma identification, where the log's motion shows the scale factors.

A gyro scale-factor error ``s`` turns a rotation by ``theta`` into an attitude error ``s theta``:
a car that keeps turning one way (a racetrack, a roundabout) gains 0.3 deg of heading per
half lap from 3000 ppm, which no bias explains, and it grows through a GNSS outage. A log
whose vehicle hardly rotates about an axis says nothing about that axis's scale factor.

So the gyro scale-factor states (:attr:`insproc.config.ImuModel.estimate_scale_factors`) are
tried only when the motion is large enough (:func:`excitation`, :func:`shown_by_motion`): their
1-sigma (one value for the triad, log space) is searched by the innovation likelihood of the
same quick passes as the rest of the noise model (:mod:`.tuning`), and the states are kept
only when the best likelihood beats the model without them by more than the chi-square
threshold of the likelihood-ratio test (:data:`LR_PROBABILITY`, one degree of freedom per
sigma searched) and the likelihood's curvature pins the sigma (which gives its uncertainty as
a factor, as for the other parameters). The filter estimates the accelerometer's scale
factors together with the gyro's or neither: when kept, the accelerometer's get a small sigma
(:data:`HELD_PPM`), so that they neither help nor hurt. (Accelerometer scale factors are not
identified: on a level vehicle the vertical one is indistinguishable from the bias, and on
the sample copter a likelihood gain from them, with a sigma it did not pin, was the noise of
one flip.)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..chisquare import chi2
from ..config import Config
from .state_index import N_CORE, N_SCALE, SA, SG, StateLayout

#: the motion is summed over blocks this long before its size is taken, s: vibration and
#: noise average out inside a block, turns do not
EXCITATION_BLOCK_S = 1.0
#: a gyro's scale factor is tried when the vehicle rotates at least this much about one body
#: axis within the passes' stretch (the sum of the blocks' absolute angles): two full turns,
#: e.g. four 180-degree turns of a racetrack; 3000 ppm then leaves 2.2 deg unexplained
MIN_ROTATION_RAD = 4.0 * math.pi
#: likelihood-ratio test: the states are kept when 2 (L_with - L_without) exceeds the
#: chi-square quantile at this probability (degrees of freedom: the sigmas searched)
LR_PROBABILITY = 0.99
#: search range of the sigmas, ppm (10 ppm is a navigation-grade IMU, 30000 ppm a 3 % error)
BOUNDS_PPM = (10.0, 30000.0)
#: sigma of the accelerometer scale factors when the gyro's are kept, ppm
HELD_PPM = 100.0
#: forward passes at most for the search (the starting point and the model without included)
MAX_EVALUATIONS = 12
#: the triads identified: name, ImuModel sigma attribute, report name
TRIADS = (("gyro", "gyro_scale_sigma", "gyro_scale_sigma_ppm"),)
#: the ImuModel sigma attributes of every scale-factor triad the filter estimates
SCALE_SIGMAS = ("accel_scale_sigma", "gyro_scale_sigma")


def excitation(dt, dtheta) -> dict:
    """How much the motion shows the gyro scale factors: per body axis (x, y, z), the rotation
    (sum over :data:`EXCITATION_BLOCK_S` blocks of the absolute net angle, rad). ``dt`` (N,) s
    and the angle increments ``dtheta`` (N, 3) rad of the stretch the passes use."""
    dt = np.asarray(dt, float)
    k = max(1, int(round(EXCITATION_BLOCK_S / float(np.median(dt))))) if len(dt) else 1
    m = len(dt) // k
    angle = np.asarray(dtheta, float)[:m * k].reshape(m, k, 3).sum(axis=1)
    return {"rotation_rad": [float(x) for x in np.abs(angle).sum(axis=0)],
            "duration_s": float(dt.sum())}


def shown_by_motion(exc: dict) -> dict:
    """Per triad identified ("gyro"), whether the motion (:func:`excitation`) shows its scale
    factors on at least one axis, and which axes."""
    axes = [a for a, r in zip("xyz", exc["rotation_rad"]) if r >= MIN_ROTATION_RAD]
    return {"gyro": {"shown": bool(axes), "axes": axes}}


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
                          f"{math.degrees(MIN_ROTATION_RAD):.0f} needed)")
        return config, report
    report["tried"] = True
    lo = math.log(BOUNDS_PPM[0] * 1e-6)
    hi = math.log(BOUNDS_PPM[1] * 1e-6)
    x0 = np.array([min(max(math.log(max(getattr(config.imu, attr), 1e-300)), lo), hi)
                   for _, attr, _ in triads])
    count = {"n": 0, "failed": 0}
    cache: dict = {}

    def config_at(x) -> Config:
        values = {attr: HELD_PPM * 1e-6 for attr in SCALE_SIGMAS}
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
    pinned = np.isfinite(curvature) & (curvature > MIN_CURVATURE)
    if not (gain > threshold and pinned.all()):
        why = (f"log-likelihood gain {gain:.2f}, {threshold:.2f} needed" if not gain > threshold
               else f"log-likelihood gain {gain:.2f} ({threshold:.2f} needed) but the likelihood "
                    "does not pin their sigma")
        report["note"] = f"{names} scale factors tried (the motion shows them) and not kept: {why}"
        return config, report
    report["kept"] = True
    for i, (name, attr, pname) in enumerate(triads):
        value = math.exp(x[i]) * 1e6
        factor = math.exp(1.0 / math.sqrt(curvature[i]))
        report["parameters"][pname] = {
            "value": value, "start": math.exp(x0[i]) * 1e6, "bounds": list(BOUNDS_PPM),
            "at_bound": bool(abs(x[i] - lo) < 1e-6 or abs(x[i] - hi) < 1e-6),
            "preset": getattr(config.imu, attr) * 1e6,
            "source_of_start": "preset / configuration (shown by the rotation about "
                               + ", ".join(shown[name]["axes"]) + ")",
            "sigma_factor": factor, "range_1sigma": [value / factor, value * factor],
            "identified": True}
    report["note"] = (f"{names} scale factors estimated: log-likelihood gain {gain:.2f} over "
                      f"the model without them ({threshold:.2f} needed); accelerometer scale "
                      f"factors held at {HELD_PPM:g} ppm (not identified)")
    return config_at(x), report
