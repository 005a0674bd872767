"""Noise identification: the IMU and GNSS error model that best explains the log's innovations.

A preset is a guess at the IMU grade; the log itself says more. Each candidate noise model is
scored by the innovation log-likelihood of a quick forward pass (IMU increments summed down to a
lower rate, a coarser covariance step, a stretch of the log after the alignment epoch):

    L = sum over updates of -0.5 (log det S + rho(nu^T S^-1 nu) + d log 2 pi)

where ``rho`` is the squared Mahalanobis distance up to the chi-square gate and grows only
linearly in the distance beyond it (a Huber loss on the distance). Updates the gate rejected are
kept in the sum: a model that is too confident cannot win by rejecting what it cannot explain,
and a few real outliers (multipath) cannot drag the whole model towards large noise either;
the worst-fitting 5 % of the terms are left out (``[tuning] trim_fraction``), whatever the
model, so that an episode no noise model describes does not decide it.

The parameters are searched in log space, one at a time (a coordinate search with steps of a
factor 4, then 2, and a parabola through the best three points), under a broad log-normal prior
around the starting values: the rest-period noise figures of the alignment where it measured
them, else the preset or the TOML file. Values the user set in the TOML file stay fixed. The
Every move off the start must then pass a likelihood-ratio test, and the Hessian of L in log
space over the parameters that moved or show curvature (with the prior) gives each one's
marginal uncertainty, as a factor; a parameter that the log pins down less than the prior does
is reported as not identified, at its start, with the prior's range. The innovations of real
receivers are correlated in time, which makes L too sharp, so on real logs that uncertainty is
a lower bound.

The bias sigmas and correlation times start, unless the user named a preset, from the grade the
rest period's white noise shows (:func:`grade_prior`): over minutes the likelihood sees the
bias instability of a consumer or industrial IMU but not that of a navigation-grade one, and it
never sees a correlation time of an hour.

The white noise is per body axis: the rest period's per-axis scatter gives its shape (axis
factors of root mean square 1, :func:`axis_factors`), the likelihood its level; both are
reported (``rest_per_axis``, ``axis_factors``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from ..chisquare import chi2
from ..config import DEG, G0, IMU_PRESETS, SQRT_HOUR, Config, ImuModel
from . import motion_noise

#: search steps in log space: a factor 8, then 2
STEPS = (math.log(8.0), math.log(2.0))
#: moves in one direction along one parameter at most per sweep (a factor 8^4 = 4096)
MAX_MOVES = 4
#: a first sweep that changes the log-likelihood less than this leaves a parameter alone
FLAT_LOGLIK = 0.5
#: a parameter whose likelihood curvature is below this (per unit log) is not identified
MIN_CURVATURE = 0.5
#: log-likelihood gain per parameter that a move of an unidentified parameter must bring to
#: stay (the likelihood-ratio test at 95 %: chi-square(1) 3.84 / 2)
LR_MIN = 1.92
#: smallest step (in log) of the Hessian's differences; a parameter closer than this to its
#: bound (a white noise at its rest floor) is held there and left out of the Hessian
MIN_HESSIAN_STEP = 0.05
#: fractions of the Newton step tried in turn after the search (see :func:`identify`)
NEWTON_SHRINK = (1.0, 0.5, 0.25)
#: white-noise densities the rest period measured are their floor (see :func:`identify`)
REST_FLOORED = ("gyro_arw", "accel_vrw")
#: per-axis rest noise that differs less than this (max/min) is taken as isotropic
ANISOTROPY_MIN = 1.25


@dataclass
class NoiseParameter:
    """One identified parameter: where it lives in the configuration, its unit for the report."""

    name: str  #: report name, with unit
    section: str  #: "imu" or "gnss"
    attr: str  #: attribute of that config section (SI)
    unit_factor: float  #: SI value * factor = value in the report unit
    #: the physically plausible range, in the report unit (the search stays inside)
    bounds: tuple = (0.0, math.inf)

    def get(self, config: Config) -> float:
        return float(getattr(getattr(config, self.section), self.attr))

    def set(self, config: Config, value: float) -> Config:
        sec = dataclasses.replace(getattr(config, self.section), **{self.attr: value})
        return dataclasses.replace(config, **{self.section: sec})


def parameters(config: Config) -> list[NoiseParameter]:
    """The parameters identified for ``config``'s IMU model (bias sigma with its correlation
    time kept, or the random-walk density when the time is infinite) and GNSS sigmas."""
    imu = config.imu
    # upper bounds: about three times the consumer preset (a flight-controller MEMS on a
    # vibrating frame); beyond them the INS would be no help and a misfit of the GNSS model is
    # the likelier explanation
    gyro_bias = (NoiseParameter("gyro_bias_rw_deg_h_sqrt_h", "imu", "gyro_bias_rw",
                                3600.0 * SQRT_HOUR / DEG, (1e-5, 3000.0))
                 if math.isinf(imu.gyro_bias_tau_s) else
                 NoiseParameter("gyro_bias_sigma_deg_h", "imu", "gyro_bias_sigma", 3600.0 / DEG,
                                (1e-3, 1000.0)))
    accel_bias = (NoiseParameter("accel_bias_rw_mg_sqrt_h", "imu", "accel_bias_rw",
                                 SQRT_HOUR / (1e-3 * G0), (1e-5, 300.0))
                  if math.isinf(imu.accel_bias_tau_s) else
                  NoiseParameter("accel_bias_sigma_mg", "imu", "accel_bias_sigma",
                                 1.0 / (1e-3 * G0), (1e-3, 60.0)))
    # The receiver's position sigma is never made smaller: its errors are correlated over
    # minutes (multipath, atmosphere), which a white-noise likelihood cannot see, and it would
    # buy a small fix-to-fix scatter with an INS let loose to follow every fix. Reported
    # sigmas describe the total error; where they are too small, the scale goes up.
    # The same holds for the velocity sigma (its errors are correlated too): on the PX4 SITL
    # log a scale of 0.5 left a quarter of the GNSS velocities to the gate.
    out = [NoiseParameter("gnss_pos_sigma_scale", "gnss", "pos_sigma_scale", 1.0, (1.0, 10.0))]
    if config.gnss.use_velocity:
        out.append(NoiseParameter("gnss_vel_sigma_scale", "gnss", "vel_sigma_scale", 1.0,
                                  (1.0, 10.0)))
    # the biases first: a preset is furthest off there (its grade), white noise is measured
    # at rest already
    out += [gyro_bias, accel_bias,
            NoiseParameter("gyro_arw_deg_sqrt_h", "imu", "gyro_arw", SQRT_HOUR / DEG,
                           (1e-4, 10.0)),
            NoiseParameter("accel_vrw_m_s_sqrt_h", "imu", "accel_vrw", SQRT_HOUR, (1e-4, 2.0))]
    return out


#: TOML settings that fix a parameter (any of them set by the user)
_FIXED_BY = {"pos_sigma_scale": ("gnss.pos_sigma_scale", "gnss.pos_sigma_m", "gnss.uere_m"),
             "vel_sigma_scale": ("gnss.vel_sigma_scale", "gnss.vel_sigma_m_s")}


def _is_fixed(p: NoiseParameter, config: Config) -> bool:
    keys = _FIXED_BY.get(p.attr, (f"{p.section}.{p.attr}",))
    return any(k in config.fixed_noise for k in keys)


#: the innovation records the likelihood scores: the GNSS updates, the independent reference
#: whose noise (and through it the IMU's) is identified. The vehicle constraints and other
#: aiding (ZUPT, ZARU, NHC, odometry, baro, magnetometer) still run in the passes, but their
#: noise is configured, not identified: scoring them lets a wrong constraint decide the IMU
#: model (a 0.3 m/s rover's false rest periods, scored, were "explained" by an 8x gyro noise
#: and large GNSS sigmas, and the filter then held a yaw 15 deg off at a 3 deg sigma)
SCORED_RECORDS = ("gnss_pos", "gnss_vel")


def innovation_loglik(innovations: dict, gate_probability: float,
                      trim_fraction: float = 0.0,
                      scored=SCORED_RECORDS) -> tuple[float, int, int]:
    """Robust innovation log-likelihood of a forward pass (see the module docstring), the
    number of updates attempted and the number the gate rejected. ``trim_fraction``: the
    worst-fitting share of the updates is left out of the sum (whatever the model), so that
    one episode no model describes (a flip a 50 Hz IMU cannot follow, a multipath burst)
    cannot decide the noise of the whole log."""
    terms, rejected = [], 0
    for name, rec in innovations.items():
        if len(rec) == 0 or (scored is not None and name not in scored):
            continue
        d = rec.dim
        sign, logdet = np.linalg.slogdet(np.asarray(rec.innovation_cov, float))
        nis = np.asarray(rec.nis, float)
        good = (sign > 0) & np.isfinite(logdet) & np.isfinite(nis)
        k2 = float(chi2.ppf(gate_probability, d))
        rho = np.where(nis <= k2, nis, 2.0 * math.sqrt(k2) * np.sqrt(np.maximum(nis, 0.0)) - k2)
        terms.append(-0.5 * (logdet[good] + rho[good] + d * math.log(2.0 * math.pi)))
        rejected += int(np.sum(~np.asarray(rec.accepted, bool)))
    if not terms:
        return 0.0, 0, rejected
    t = np.sort(np.concatenate(terms))
    return float(t[int(trim_fraction * len(t)):].sum()), len(t), rejected


def rest_noise_per_axis(imu, window) -> dict | None:
    """Per-axis white-noise densities of the gyros (deg/sqrt(h)) and accelerometers
    (m/s/sqrt(h)) over the rest period ``window`` (start_s, end_s), from the sample standard
    deviation of the rates; None without a window of at least 50 samples."""
    if window is None:
        return None
    # the window's rows only (the times are increasing): a long log's whole-log rates are two
    # (N, 3) arrays, GB at 10 h
    rows = slice(int(np.searchsorted(imu.time_s, window[0], "left")),
                 int(np.searchsorted(imu.time_s, window[1], "right")))
    if rows.stop - rows.start < 50:
        return None
    gyro, accel = imu.rates(rows)
    dt = float(np.median(np.diff(imu.time_s[rows])))
    g = gyro.std(axis=0) * math.sqrt(dt) * SQRT_HOUR / DEG
    a = accel.std(axis=0) * math.sqrt(dt) * SQRT_HOUR
    return {"gyro_arw_deg_sqrt_h": [float(x) for x in g],
            "accel_vrw_m_s_sqrt_h": [float(x) for x in a]}


def axis_factors(per_axis) -> tuple | None:
    """Per-axis factors (root mean square 1) of three white-noise densities, or None when they
    differ by less than ANISOTROPY_MIN (max/min): then the sample scatter of a rest period is
    as large as the difference, and the isotropic model is kept."""
    d = np.asarray(per_axis, float)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or np.any(d <= 0):
        return None
    if d.max() / d.min() < ANISOTROPY_MIN:
        return None
    return tuple(float(x) for x in d / math.sqrt(np.mean(d ** 2)))


def grade_prior(imu: ImuModel) -> dict:
    """Bias sigma and correlation time (SI, ``ImuModel`` attribute -> value) typical of the
    grade that ``imu``'s white noise shows: the presets' values interpolated in log-log against
    their white noise (the gyro's against the angle random walk, the accelerometer's against
    the velocity random walk), held at the presets' ends. Better sensors drift less and more
    slowly; a log of minutes cannot show a bias that wanders over an hour (a navigation-grade
    gyro's 0.01 deg/h is invisible to 600 s of 1.5 m fixes), so that prior is all there is
    for it, where the consumer preset is off by a factor of 36000."""
    out = {}
    for white, attrs in (("gyro_arw", ("gyro_bias_sigma", "gyro_bias_tau_s")),
                         ("accel_vrw", ("accel_bias_sigma", "accel_bias_tau_s"))):
        grades = sorted(IMU_PRESETS.values(), key=lambda m: getattr(m, white))
        x = np.log([getattr(m, white) for m in grades])
        for attr in attrs:
            y = np.log([getattr(m, attr) for m in grades])
            out[attr] = float(np.exp(np.interp(math.log(getattr(imu, white)), x, y)))
    return out


def starting_model(config: Config, alignment, imu_data=None,
                   per_axis: dict | None = None) -> tuple[Config, dict]:
    """The configuration to start the search from and where each value came from: the
    alignment's rest-period white-noise densities and Allan bias instabilities where it
    measured them (and the user did not fix them); the bias sigmas and correlation times the
    grade of that white noise shows (:func:`grade_prior`) where the user named no preset;
    else the preset's or the file's. With the IMU samples (``imu_data``), the rest period's
    per-axis noise (``per_axis``, else :func:`rest_noise_per_axis` of ``imu_data``) gives the
    white noise's axis factors (:attr:`insproc.config.ImuModel.gyro_arw_axis_factors`) where
    it is anisotropic."""
    sources = {}
    imu = config.imu
    measured = {
        "gyro_arw": getattr(alignment, "gyro_arw_rad_sqrt_s", None),
        "accel_vrw": getattr(alignment, "accel_vrw_m_s_sqrt_s", None),
    }
    if not math.isinf(imu.gyro_bias_tau_s):
        measured["gyro_bias_sigma"] = getattr(alignment, "gyro_bias_instability_rad_s", None)
    if not math.isinf(imu.accel_bias_tau_s):
        measured["accel_bias_sigma"] = getattr(alignment, "accel_bias_instability_m_s2", None)
    changes = {}
    for attr, value in measured.items():
        configured = getattr(imu, attr)
        if f"imu.{attr}" in config.fixed_noise:
            sources[attr] = "fixed (configuration file)"
        elif value is not None and math.isfinite(value) and value > 1e-3 * configured:
            # (far below the preset: a noise-free simulation or quantised data, not a real IMU)
            changes[attr] = float(value)
            sources[attr] = "rest period"
        else:
            sources[attr] = f"preset {config.preset} / configuration"
    if not config.preset_given:
        prior = grade_prior(dataclasses.replace(imu, **changes))
        for kind in ("gyro", "accel"):
            sigma, tau = f"{kind}_bias_sigma", f"{kind}_bias_tau_s"
            if math.isinf(getattr(imu, tau)) or any(
                    f"imu.{a}" in config.fixed_noise for a in (sigma, tau)):
                continue  # a random walk, or the user's bias model: kept
            changes[tau] = prior[tau]
            sources[tau] = "grade of the white noise"
            if sources[sigma] != "rest period":
                changes[sigma] = prior[sigma]
                sources[sigma] = "grade of the white noise"
    if per_axis is None and imu_data is not None:
        per_axis = rest_noise_per_axis(imu_data, getattr(alignment, "window", None))
    for attr, key in (("gyro_arw", "gyro_arw_deg_sqrt_h"), ("accel_vrw", "accel_vrw_m_s_sqrt_h")):
        factors = axis_factors(per_axis[key]) if per_axis and sources[attr] == "rest period" \
            else None
        if f"imu.{attr}_axis_factors" in config.fixed_noise:
            sources[f"{attr}_axis_factors"] = "fixed (configuration file)"
        elif factors is not None:
            changes[f"{attr}_axis_factors"] = factors
            sources[f"{attr}_axis_factors"] = "rest period"
    return dataclasses.replace(config, imu=dataclasses.replace(imu, **changes)), sources


def identify(evaluate, config: Config, alignment=None, imu=None,
             stretch=None) -> tuple[Config, dict]:
    """Search the noise model that maximizes the innovation likelihood.

    ``evaluate(config) -> innovations`` runs a quick forward pass with a candidate configuration
    (its ``imu`` model and ``gnss`` sigma scales) and returns its innovation records by name.
    Returns the configuration with the identified values and a plain-JSON report. ``imu``
    (the samples) and ``stretch`` (start_s, end_s: the passes' part of the log) give the white
    noise in operation (:mod:`insproc.estimation.motion_noise`), the white noise's ceiling.
    """
    wall0 = time.perf_counter()
    tcfg = config.tuning
    gate = config.filter.gate_probability
    per_axis = rest_noise_per_axis(imu, getattr(alignment, "window", None)) if imu is not None \
        else None
    start_cfg, sources = starting_model(config, alignment, imu, per_axis)
    params = [p for p in parameters(start_cfg) if not _is_fixed(p, start_cfg)]
    fixed = [p for p in parameters(start_cfg) if _is_fixed(p, start_cfg)]
    # the bias correlation times stay at their start (the search does not move them), but the
    # Hessian counts them (see :func:`correlation_times`); after the searched ones in x
    n_search = len(params)
    held_tau = correlation_times(params, start_cfg)
    params = params + [t for _, t in held_tau]
    lo = np.array([math.log(p.bounds[0] / p.unit_factor) if p.bounds[0] > 0 else -np.inf
                   for p in params])
    hi = np.array([math.log(p.bounds[1] / p.unit_factor) for p in params])
    x0 = np.array([math.log(max(p.get(start_cfg), 1e-300)) for p in params])
    # the range always holds the start: a value measured at rest or set by the user is never
    # ruled out as implausible (the Husky's 30 Hz IMU shows 11 deg/sqrt(h) at rest)
    lo, hi = np.minimum(lo, x0), np.maximum(hi, x0)
    # physics floor: the white noise the sensors showed at rest is the least they have in
    # motion (vibration only adds to it); a quick pass on a short or poorly exciting stretch
    # would otherwise buy a slightly better fit with a model the sensors cannot have
    for i, p in enumerate(params):
        if p.attr in REST_FLOORED and sources.get(p.attr) == "rest period":
            lo[i] = x0[i]
    # and its ceiling: the noise the sensors show in operation (motion_noise), well above it a
    # likelihood absorbs what the white noise is not (correlated GNSS error, a latency)
    in_motion = motion_noise.in_motion_noise_per_axis(
        imu, *stretch, getattr(alignment, "window", None)) if imu is not None and stretch \
        else None
    ceilings = motion_noise.ceilings(in_motion, params, lambda p: p.unit_factor)
    for i, c in ceilings.items():
        hi[i] = max(min(hi[i], math.log(c)), lo[i], x0[i])
    prior_sigma = math.log(max(tcfg.prior_factor, 1.0 + 1e-6))
    cache: dict = {}
    # the search's budget; the likelihood-ratio test and the Hessian after it get their own
    # (at most n + 1 and n (n + 3) / 2 passes for n parameters)
    count = {"n": 0, "failed": 0, "limit": tcfg.max_evaluations}

    def config_at(x):
        cfg = start_cfg
        for p, xi in zip(params, x):
            cfg = p.set(cfg, float(math.exp(xi)))
        return cfg

    def score(x) -> float:
        key = tuple(np.round(x, 6))
        if key in cache:
            return cache[key][0]
        if np.any(x < lo - 1e-9) or np.any(x > hi + 1e-9):
            return -math.inf  # outside the plausible range: not tried
        if count["n"] >= count["limit"]:
            return -math.inf
        count["n"] += 1
        try:
            ll, n, rej = innovation_loglik(evaluate(config_at(x)), gate, tcfg.trim_fraction)
        except Exception:  # noqa: BLE001 - a diverging candidate is a bad candidate
            count["failed"] += 1
            ll, n, rej = -math.inf, 0, 0
        prior = -0.5 * float(np.sum(((x - x0) / prior_sigma) ** 2))
        cache[key] = (ll + prior, ll, n, rej)
        return ll + prior

    def loglik(x) -> float:
        # the likelihood alone (no prior) at x, -inf where it cannot be had
        score(x)
        hit = cache.get(tuple(np.round(x, 6)))
        return hit[1] if hit is not None else -math.inf

    x = x0.copy()
    score(x)  # fills the cache with the starting point
    first = cache[tuple(np.round(x0, 6))]
    curvature = np.full(len(params), np.nan)
    flat = np.zeros(len(params), bool)
    for sweep, step in enumerate(STEPS):
        for i in range(n_search):
            if count["n"] >= tcfg.max_evaluations or flat[i]:
                continue
            x, curvature[i], spread = _line_search(score, x, i, step, score(x))
            # the likelihood hardly changes over a factor 8 either way: the log cannot show
            # this parameter (e.g. a white noise far below what the GNSS can see); no refining
            flat[i] = sweep == 0 and spread < FLAT_LOGLIK
    # every move must pass a likelihood-ratio test (LR_MIN per parameter moved off its start):
    # a move bought with a unit or two is this log's noise, not evidence (on the copter the
    # accelerometer and gyro bias sigmas doubled that way, and the tilt the filter no longer
    # held told after the flip; on the navigation-grade simulation the accelerometer's white
    # noise went 11x up its rest figure for 0.2 units of likelihood). Each moved parameter is
    # tried back at its start; those that cost less than LR_MIN go back, together, and the
    # test is run again on the moves left: a move that stood only beside one that went back
    # must stand on its own (in-between grade, seed 3: the gyro bias sigma's move to 38 deg/h
    # from 63 gained 3.1 with the gyro white noise moved to twice its floor, which went back;
    # beside the floor it gains 1.5)
    searched = count["n"]
    count["limit"] = searched + (len(params) + 1) * (len(params) + 2)
    x = likelihood_ratio_test(loglik, x, x0)
    # uncertainty: the marginal spread in log space from the Hessian of the likelihood over
    # the parameters that moved or show curvature (their trade-offs included: on the
    # in-between grade the gyro's white noise and bias instability explain the same
    # innovations, and the curvature along each alone made both look tight), with the prior;
    # a parameter the data pins down less than the prior does is reported as not identified
    inside = np.minimum(x - lo, hi - x)
    free = [i for i in range(n_search)
            if inside[i] > MIN_HESSIAN_STEP
            and (abs(x[i] - x0[i]) > 1e-9 or (np.isfinite(curvature[i])
                                               and curvature[i] > MIN_CURVATURE))]
    # with the correlation time of each bias sigma in it: over a window of a few correlation
    # times the innovations show the bias's driving noise 2 sigma^2 / tau, hardly sigma and tau
    # apart (in-between grade, seed 3: the likelihood moves less than 0.3 along that ridge
    # over a factor 8 in tau), so a sigma's range with its tau held at the grade prior's
    # claimed a factor 1.2 where the prior's factor on tau leaves about 3; and a tau prior off
    # the truth moves the sigma along the ridge (mid grade: tau 424 s for 600 s, sigma
    # identified at 0.83 of the truth over 8 seeds, sqrt(424 / 600) = 0.84)
    n_held = len(free)
    for k, (i, _) in enumerate(held_tau):
        if i in free:
            free.append(n_search + k)
            # its Hessian step: along tau the curvature of sigma^2 / tau is a quarter of
            # sigma's (the default factor 2 crossed that ridge and made tau look pinned)
            curvature[n_search + k] = curvature[i] / 4.0
    cov, grad = _marginal_covariance(loglik, x, free, curvature, inside, prior_sigma)
    # the range with the correlation times held (as before they were counted) and the bias
    # driving noise's, reported beside the marginal one
    cov_held = np.linalg.inv(np.linalg.inv(cov)[:n_held, :n_held]) if cov is not None \
        else None
    kept = np.array([abs(x[i] - x0[i]) > 1e-9 for i in free], bool)
    if cov is not None and kept.any():
        # one Newton step (likelihood and prior) for the parameters whose moves stood: the
        # coordinate search stops short of a peak along a ridge by up to a fraction of its
        # last step (in-between grade: gyro bias 38 deg/h, the joint peak at about 45)
        f = np.array(free)
        g = grad - (x[f] - x0[f]) / prior_sigma ** 2
        info = np.linalg.inv(cov)
        dx = np.zeros(len(f))
        dx[kept] = np.linalg.solve(info[np.ix_(kept, kept)], g[kept])
        # halved while it does not gain: the likelihood is not quadratic in log space, a full
        # step from a point short of the peak can overshoot it (a synthetic ridge: a step of
        # 1.0 for a peak 0.32 away, clipped to the factor 2 and refused, left the search there)
        for shrink in NEWTON_SHRINK:
            y = x.copy()
            y[f] = x[f] + shrink * np.clip(dx, -STEPS[-1], STEPS[-1])
            # not to or past a bound: there a misfit of the model is the likelier explanation
            # (on the sample copter the step took both bias sigmas to their upper bounds, and
            # the forward drift over its 60 s outages from 345 to 481 m)
            if np.all((y > lo + 1e-6) & (y < hi - 1e-6) | (y == x)) and score(y) > score(x):
                x = y
                break
    log_sigma = {i: math.sqrt(cov[a, a]) for a, i in enumerate(free)} if cov is not None \
        else {}
    identified = np.array([i in log_sigma and log_sigma[i] ** 2 < 0.5 * prior_sigma ** 2
                           for i in range(len(params))], bool)
    slot = {i: a for a, i in enumerate(free)}
    best = cache[tuple(np.round(x, 6))]
    tuned = config_at(x)
    report = {
        "method": "innovation likelihood of quick forward passes, coordinate search in log space",
        "parameters": {},
        "fixed": {p.name: p.get(start_cfg) * p.unit_factor for p in fixed},
        "loglik_start": first[1], "loglik_final": best[1],
        "loglik_gain": best[1] - first[1],
        "updates": best[2], "rejected_start": first[3], "rejected_final": best[3],
        "evaluations": searched, "check_evaluations": count["n"] - searched,
        "failed_evaluations": count["failed"],
        "wall_s": time.perf_counter() - wall0,
    }
    for i, (p, xi, ok) in enumerate(zip(params[:n_search], x, identified)):
        start_value = p.get(start_cfg) * p.unit_factor
        entry = {"value": math.exp(xi) * p.unit_factor, "start": start_value,
                 "bounds": list(p.bounds),
                 "at_bound": bool(abs(xi - lo[params.index(p)]) < 1e-6
                                  or abs(xi - hi[params.index(p)]) < 1e-6),
                 "preset": p.get(config) * p.unit_factor,
                 "source_of_start": sources.get(p.attr, "receiver sigmas")}
        floored = p.attr in REST_FLOORED and sources.get(p.attr) == "rest period"
        if floored:
            entry["floor"] = start_value  # (the rest period's)
        if i in ceilings:
            entry["ceiling"] = ceilings[i] * p.unit_factor  # (from the operating noise)
        if p.attr.endswith("_bias_sigma"):  # its correlation time, kept through the search
            tau = p.attr.replace("_sigma", "_tau_s")
            entry["tau_s"] = float(getattr(tuned.imu, tau))
            entry["source_of_tau"] = sources.get(tau, f"preset {config.preset} / configuration")
        if ok:
            factor = math.exp(log_sigma[i])
            entry["sigma_factor"] = factor
            entry["range_1sigma"] = [entry["value"] / factor, entry["value"] * factor]
            entry["identified"] = True
            k = next((n_search + k for k, (j, _) in enumerate(held_tau) if j == i), None)
            if k in slot:
                entry.update(_with_held_tau(entry, p, slot[i], slot[k], cov, cov_held,
                                            math.exp(x[k])))
        else:
            # not identified by this log: the value is the start's (the rest period's floor,
            # the grade of the white noise, the preset or the receiver's sigmas), and its range
            # is the prior's, not a measurement
            entry["sigma_factor"] = None
            entry["identified"] = False
            if floored and entry["at_bound"]:
                entry["at_rest_floor"] = True  # a measurement (the rest period's), not a prior
            else:
                entry["prior_range_1sigma"] = [entry["value"] / tcfg.prior_factor,
                                               entry["value"] * tcfg.prior_factor]
        report["parameters"][p.name] = entry
    if per_axis is not None:
        report["rest_per_axis"] = per_axis
    if in_motion is not None:
        report["in_motion_per_axis"] = in_motion
    kinds = ("gyro_arw", "accel_vrw", "gyro_bias", "accel_bias")
    report["axis_factors"] = {k: [float(x) for x in getattr(tuned.imu, f"{k}_axis_factors")]
                              for k in kinds}
    report["axis_factors"]["source"] = {
        k: sources.get(f"{k}_axis_factors") or (
            "fixed (configuration file)" if f"imu.{k}_axis_factors" in config.fixed_noise
            else "isotropic")
        for k in kinds}
    return tuned, report


def likelihood_ratio_test(loglik, x, x0) -> np.ndarray:
    """The moves of ``x`` off ``x0`` (log space) that stand by the likelihood-ratio test of
    :func:`identify`: each moved parameter is tried back at its start, the ones that cost less
    than LR_MIN go back together (unless together they cost more than LR_MIN each), and the
    test is run again on the moves left, until none is weak. ``loglik(x)``: the likelihood
    without the prior, -inf where it cannot be had (then all go back)."""
    x = np.array(x, float)
    while (moved := np.abs(x - x0) > 1e-9).any():
        ll_x = loglik(x)
        weak = np.zeros(len(x), bool)
        for i in np.flatnonzero(moved):
            back = x.copy()
            back[i] = x0[i]
            weak[i] = not ll_x - loglik(back) > LR_MIN
        if not weak.any():
            break
        back = np.where(weak, x0, x)
        ll_back = loglik(back)
        if ll_x - ll_back > LR_MIN * int(weak.sum()):
            break  # together they matter: all stay
        x = back if np.isfinite(ll_back) else np.array(x0, float)
    return x


def correlation_times(params: list, config: Config) -> list:
    """``(index in params, NoiseParameter)`` of the correlation time of each bias sigma among
    ``params`` whose time is finite and not fixed by the user: held at its start by the search
    (a log of minutes cannot place it, see :func:`grade_prior`), counted in the Hessian."""
    out = []
    for i, p in enumerate(params):
        if not p.attr.endswith("_bias_sigma"):
            continue
        tau = p.attr.replace("_sigma", "_tau_s")
        if math.isfinite(getattr(config.imu, tau)) and f"imu.{tau}" not in config.fixed_noise:
            out.append((i, NoiseParameter(tau, "imu", tau, 1.0, (1.0, 1e6))))
    return out


def _with_held_tau(entry: dict, p: NoiseParameter, a: int, b: int, cov, cov_held,
                   tau_s: float) -> dict:
    """Report fields of a bias sigma (``entry``, its slot ``a`` in the covariance ``cov``, its
    correlation time's ``b``): its 1-sigma range with the time held (``cov_held``, the slots
    before the times'), the time's own factor, and the bias's driving noise, the random-walk
    density ``sigma sqrt(2 / tau)`` (per sqrt(h)) that the log pins down."""
    held = math.exp(math.sqrt(cov_held[a, a]))
    v = np.array([1.0, -0.5])
    walk_factor = math.exp(math.sqrt(float(v @ cov[np.ix_([a, b], [a, b])] @ v)))
    walk = entry["value"] * math.sqrt(2.0 / tau_s) * SQRT_HOUR
    return {"range_1sigma_tau_held": [entry["value"] / held, entry["value"] * held],
            "tau_sigma_factor": math.exp(math.sqrt(cov[b, b])),
            "driving_walk": {"name": p.name.replace("_sigma_", "_walk_") + "_sqrt_h",
                             "value": walk, "sigma_factor": walk_factor,
                             "range_1sigma": [walk / walk_factor, walk * walk_factor]}}


def _marginal_covariance(loglik, x, free, curvature, inside, prior_sigma):
    """Covariance in log space of the parameters ``free`` at ``x``: the inverse of the
    likelihood's information (minus its Hessian, by central differences; off-diagonal terms
    from one corner point per pair) plus the prior's, the information clipped at zero where
    the differences make it indefinite; and the likelihood's gradient there. Steps per
    parameter of about one likelihood unit (from the line search's ``curvature``), at most a
    factor 2 and inside the search range (``inside``: distance to the nearer bound).
    ``(None, None)`` when a point cannot be evaluated."""
    n = len(free)
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0)
    h = np.array([min(math.log(2.0), max(MIN_HESSIAN_STEP, 1.0 / math.sqrt(c))
                      if np.isfinite(c) and c > 0 else math.log(2.0), 0.999 * inside[i])
                  for i, c in zip(free, curvature[free])])
    f0 = loglik(x)

    def at(steps):
        y = x.copy()
        for i, d in steps:
            y[i] += d
        return loglik(y)

    fp = np.array([at([(i, h[a])]) for a, i in enumerate(free)])
    fm = np.array([at([(i, -h[a])]) for a, i in enumerate(free)])
    info = np.diag(-(fp - 2.0 * f0 + fm) / h ** 2)
    for a in range(n):
        for b in range(a + 1, n):
            corner = at([(free[a], h[a]), (free[b], h[b])])
            info[a, b] = info[b, a] = -(corner - fp[a] - fp[b] + f0) / (h[a] * h[b])
    if not np.all(np.isfinite(info)):
        return None, None
    w, v = np.linalg.eigh(info)
    info = (v * np.maximum(w, 0.0)) @ v.T
    return np.linalg.inv(info + np.eye(n) / prior_sigma ** 2), (fp - fm) / (2.0 * h)


def _line_search(score, x, i, step, f):
    """Best point along coordinate ``i`` from ``x`` (value ``f``) by steps of ``step``, refined
    by a parabola through the best point and its neighbours; also the likelihood curvature
    (minus the second derivative, per unit log) there, NaN if not bracketed, and the spread of
    the likelihood over the points tried."""
    def moved(k, extra=0.0):
        y = x.copy()
        y[i] += k * step + extra
        return y

    pts = {0: f}  # multiples of the step -> score
    pts[1] = score(moved(1))
    direction = 1 if pts[1] > f else 0
    if not direction:
        pts[-1] = score(moved(-1))
        direction = -1 if pts[-1] > f else 0
    best = max(pts, key=pts.get)
    if direction:
        for _ in range(MAX_MOVES):
            nxt = best + direction
            pts[nxt] = score(moved(nxt))
            if not pts[nxt] > pts[best]:
                break
            best = nxt
    fc = pts[best]
    finite = [v for v in pts.values() if np.isfinite(v)]
    spread = max(finite) - min(finite) if len(finite) > 1 else np.inf
    fl, fr = pts.get(best - 1, np.nan), pts.get(best + 1, np.nan)
    if not np.isfinite([fl, fc, fr]).all():
        return moved(best), np.nan, spread  # not bracketed (edge of the moves, or no budget)
    curv = (2.0 * fc - fl - fr) / step ** 2  # minus the second derivative, >= 0 at a maximum
    shift = 0.5 * step * (fr - fl) / (2.0 * fc - fl - fr) if curv > 0 else 0.0
    if abs(shift) > 0.15 * step:
        z = moved(best, shift)
        if score(z) > fc:
            return z, curv, spread
    return moved(best), curv, spread


def uncertainty_text(p: dict) -> str:
    """What the log says of the value of one parameter entry ``p`` of :func:`identify`'s
    report, as it follows the value in the reports: its 1-sigma factor when identified;
    otherwise whether it stayed at its start or moved (a move of a parameter the likelihood
    does not pin down stays only when it passes the likelihood-ratio test, and has no sigma)."""
    if p.get("sigma_factor"):
        return f" x/ {p['sigma_factor']:.2f}"
    if math.isclose(p["value"], p["start"], rel_tol=1e-6):
        return " (not identified by this log: kept at the start)"
    return " (not pinned down by this log: moved by the likelihood-ratio test, no sigma)"


def format_report(report: dict) -> list[str]:
    """Summary lines for the terminal: each identified value with its start and uncertainty."""
    if not report:
        return []
    checks = report.get("check_evaluations")
    lines = [f"noise model identified from the log ({report['evaluations']} quick passes"
             + (f" + {checks} for the uncertainties" if checks else "") + ", "
             f"{report['wall_s']:.1f} s): log-likelihood {report['loglik_start']:.1f} -> "
             f"{report['loglik_final']:.1f} over {report['updates']} updates"]
    for name, p in report.get("parameters", {}).items():
        lines.append(f"  {name:>26}: {p['value']:.4g}{uncertainty_text(p)}  "
                     f"(start {p['start']:.4g}, "
                     f"{p['source_of_start']})")
    for name, value in report.get("fixed", {}).items():
        lines.append(f"  {name:>26}: {value:.4g} (fixed in the configuration file)")
    im = report.get("in_motion_per_axis")
    if im:  # (see motion_noise)
        lines.append(f"  {'white noise in operation':>26}: " + motion_noise.describe(im))
    if report.get("scale_factors"):  # (see scale_factor_id)
        lines.append(f"  {'scale factors':>26}: {report['scale_factors']['note']}")
    st = report.get("self_test")
    if st:
        lines.append(f"  self-test ({st['passes']} passes, GNSS withheld {st['window_s'] or 0:.0f} s "
                     f"at a time, {st['wall_s']:.1f} s): " + st["verdict"])
    return lines


# -- held-out self-test -------------------------------------------------------------------------
#
# The likelihood of the quick passes scores one-step GNSS predictions over part of the log; what
# a user of the solution cares about is how far the INS carries without GNSS, and the bias sigmas
# that decide it are the parameters that likelihood pins down least (on the sample copter the
# search doubled both bias sigmas, and the outage over the flip drifted further). So before the
# identified model replaces the preset, both predict GNSS fixes withheld in turn over windows
# across the whole log (as the outage tests do), with every aid of the final run, and the
# identified model must do no worse there: a check any log can run on its own data.

#: interleaved passes of the self-test: in pass k, windows of W from (k + 1) W every PHASES W,
#: so that every stretch of the log after the first W is withheld in exactly one pass
SELF_TEST_PHASES = 3
#: at least this many scored windows, else the log is too short to check and the preset stays
SELF_TEST_MIN_WINDOWS = 2
#: shortest self-test window, s (shorter logs get shorter windows, down to this)
SELF_TEST_MIN_WINDOW_S = 5.0


def self_test_windows(t_start: float, t_end: float, window_s: float,
                      busy=()) -> list[list[tuple[float, float]]]:
    """Per pass, the windows ``(start_s, duration_s)`` over which GNSS is withheld (see
    :data:`SELF_TEST_PHASES`); windows that overlap an outage the user asked for (``busy``,
    ``(start_s, duration_s)`` pairs) are left out. ``window_s`` is shortened, down to
    :data:`SELF_TEST_MIN_WINDOW_S`, until the log holds two windows per pass."""
    span = t_end - t_start
    w = min(window_s, span / (2 * SELF_TEST_PHASES + 1))
    if not w >= SELF_TEST_MIN_WINDOW_S:
        return []
    passes = []
    for k in range(SELF_TEST_PHASES):
        wins, s = [], t_start + w * (k + 1)
        while s + w <= t_end:
            if not any(s < b0 + bd and b0 < s + w for b0, bd in busy):
                wins.append((float(s), float(w)))
            s += SELF_TEST_PHASES * w
        passes.append(wins)
    return passes


def self_test_score(rows: list[dict]) -> dict:
    """Summary of the forward solution's error against the withheld fixes (rows of
    :func:`insproc.outage_drift.outage_drift`): the mean over the windows of the maximum
    horizontal error (m, as the outage tests report it), and the mean of the negative Gaussian
    log-likelihood of the error at each window's end, ``2 log sigma_h + (h / sigma_h)^2`` (a
    model that is too confident or too loose pays; sigma_h is the horizontal 1-sigma radius,
    the solution's and, against withheld fixes, the fix's, ``reference_sigma_h_end_m``),
    with the root mean square of ``h / sigma_h`` (about 1 when the sigma is honest)."""
    rows = [r for r in rows if r.get("samples") and "forward" in r]
    if not rows:
        return {"windows": 0}
    h_max = np.array([r["forward"]["horizontal_max_m"] for r in rows])
    h_end = np.array([r["forward"]["horizontal_end_m"] for r in rows])
    # against withheld fixes the error holds the fix's own error too: the predicted spread is
    # the solution's sigma and the fix's (as the run's model scales it) together; without the
    # fix's part a model whose solution is better than the fixes was scored as overconfident
    fix = np.array([r["forward"].get("reference_sigma_h_end_m", 0.0) for r in rows])
    sig = np.maximum(np.hypot(np.array([r["forward"]["sigma_h_end_m"] for r in rows]), fix),
                     1e-3)
    z = h_end / sig
    return {"windows": len(rows), "drift_m": float(h_max.mean()),
            "window_drift_m": [float(x) for x in h_max],
            "window_nll": [float(x) for x in 2.0 * np.log(sig) + z ** 2],
            "nll": float(np.mean(2.0 * np.log(sig) + z ** 2)),
            "z_rms": float(np.sqrt(np.mean(z ** 2)))}


def self_test(withheld, candidates: dict, windows) -> dict:
    """The self-test score (:func:`self_test_score`) of each candidate run (name -> what
    ``withheld`` takes); ``withheld(run, windows) -> outage rows`` runs one forward pass with
    GNSS withheld over ``windows``."""
    out = {}
    for name, cfg in candidates.items():
        rows = []
        for wins in windows:
            if wins:
                rows += withheld(cfg, wins)
        out[name] = self_test_score(rows)
    return out


def _paired_gain(a, b) -> float:
    """Mean of the paired differences ``a - b`` plus one standard error: below zero when ``a``
    is lower window by window beyond the scatter of the differences."""
    d = np.asarray(a, float) - np.asarray(b, float)
    return float(d.mean() + d.std(ddof=1) / math.sqrt(len(d)))


def self_test_verdict(scores: dict) -> tuple[bool, str]:
    """Whether the identified model ("identified") may replace the preset ("preset") by the
    self-test scores, and why. Neither its mean drift nor its mean error/sigma score may be
    worse, and one of them must be better window by window, by more than one standard error of
    the paired differences (of the log drift ratio, or of the score): on a short log the drift
    of a few windows is mostly the chance attitude error at their start. (On the sample copter
    the identified model drifted 6 % less over four windows, with the ratio changing sign from
    window to window; over the outage test's own window it drifted 17 % more.)"""
    p, t = scores.get("preset", {}), scores.get("identified", {})
    if min(p.get("windows", 0), t.get("windows", 0)) < SELF_TEST_MIN_WINDOWS:
        return False, "log too short for the self-test: the preset is kept"
    drift_gain = _paired_gain(np.log(np.maximum(t["window_drift_m"], 1e-3)),
                              np.log(np.maximum(p["window_drift_m"], 1e-3)))
    nll_gain = _paired_gain(t["window_nll"], p["window_nll"])
    worse = []
    if t["drift_m"] > p["drift_m"]:
        worse.append(f"drift {t['drift_m']:.3g} m vs {p['drift_m']:.3g} m")
    if t["nll"] > p["nll"]:
        worse.append(f"error/sigma score {t['nll']:.3g} vs {p['nll']:.3g}")
    if not worse and not (drift_gain < 0.0 or nll_gain < 0.0):
        worse.append(f"drift {t['drift_m']:.3g} m vs {p['drift_m']:.3g} m and error/sigma "
                     f"score {t['nll']:.3g} vs {p['nll']:.3g}, neither better window by window "
                     "beyond the scatter")
    if worse:
        return False, ("the identified model does not predict withheld GNSS better than the "
                       "preset (" + ", ".join(worse) + "): the preset is kept")
    return True, (f"the identified model predicts withheld GNSS better than the preset "
                  f"(drift {t['drift_m']:.3g} m vs {p['drift_m']:.3g} m, error/sigma score "
                  f"{t['nll']:.3g} vs {p['nll']:.3g}, over {t['windows']} windows)")


def checked(withheld, preset_run, identified_run, t_end: float, window_s: float,
            busy=()) -> dict:
    """The self-test of the identified model: its report, ``accepted`` when the identified run
    may replace the preset's (:func:`self_test_verdict`). Each run is ``(config, layout,
    start)``; ``withheld(run, windows) -> outage rows`` (see :func:`self_test`) runs one quick
    forward pass from the run's start to ``t_end`` (s) with GNSS withheld over ``windows``."""
    wall0 = time.perf_counter()
    t_start = max(float(preset_run[2].time_s), float(identified_run[2].time_s))
    windows = self_test_windows(t_start, t_end, window_s, busy)
    scores = self_test(withheld, {"preset": preset_run, "identified": identified_run},
                       windows) if windows else {}
    accepted, reason = self_test_verdict(scores)
    return {"accepted": accepted, "verdict": reason, "scores": scores,
            "window_s": windows[0][0][1] if windows and windows[0] else None,
            "passes": len(windows), "wall_s": time.perf_counter() - wall0}
