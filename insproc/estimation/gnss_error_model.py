"""The GNSS receiver's position error model, identified from the log itself; the ZUPT/ZARU
noise identified from the rest periods; and the receiver episodes behind what remains.

**Position error: white plus first-order Gauss-Markov.** A receiver's position error is a
white part (tracking noise) plus a slowly varying part (multipath, atmosphere, orbits) with a
correlation time of tens of seconds to minutes. Treated as white, the slow part is averaged
down as if independent from fix to fix, and the filter becomes overconfident: NIS and
whiteness fail on real logs.

The receiver's velocity (Doppler) does not share the slow position error, so the position
minus the integrated velocity, per NED axis and within each stretch of fixes without a gap,

    q_k = p_k - sum_{j<k} (v_j + v_{j+1}) / 2 (t_{j+1} - t_j)

is the position error plus a slow random walk of the integrated velocity noise, whatever the
vehicle did and independent of the IMU. Its structure function (variogram) over a time lag L
(the mean of the squared differences; a twin from their median must show the correlated
share too, so that a multipath episode in a minority of the pairs does not pass for one),

    D(L) = E[(q_{k+L} - q_k)^2] = 2 s_w^2 + 2 s_c^2 (1 - exp(-L / tau)) + r L,

separates the white share ``s_w`` (the jump at zero lag), the correlated share ``s_c`` with its
correlation time ``tau`` (the saturating part) and the velocity noise's random walk ``r``
(m^2/s, the part that grows without bound). It is fitted by Cressie's weighted least squares
(residuals relative to the model) over log-spaced lags: ``s_w`` and ``s_c`` per axis, one
``tau``, and ``r`` from the velocity's own fix-to-fix scatter (fitted freely it trades against
a correlated share seen over few correlation times). A time offset between the receiver's
position and velocity (``q`` then carries ``offset * v``) is regressed out first.
Uncertainties are delete-one-block jackknife over contiguous blocks of the log, so they hold
with correlated data. The correlated share is taken as significant (and the filter's
correlated-error states switched on with the identified sigmas and time) when its horizontal
sigma is at least SIGNIFICANT_Z jackknife sigmas and SIGNIFICANT_FRACTION of the white share,
and its correlation time at least MIN_TAU_FIXES fix intervals (faster than that it is white
noise to a filter), when the median-based twin of the structure function shows the share too,
and when a white share is left at all (a receiver that smooths its fixes has errors correlated
at every lag, which one Gauss-Markov process does not describe: then the model is reported,
not applied). A correlation time at its bound (half the longest stretch of
fixes: the log cannot show a slower error) is a slow error or one episode, which a log that
short cannot tell apart by the mean structure function; the share is then applied, with the
time at the bound, only when the median-based twin shows at least AT_BOUND_ROBUST_SHARE of
it (an error spread over the log; an episode in a minority of the fixes moves the median far
less). Left out, a slow error is averaged down as white noise: 1.5 m / 60 s Gauss-Markov
errors in a drive whose 60 s GNSS outages cut the fixes into 120 s stretches put the
correlation time at the bound on 9 of 20 seeds, and the smoothed position NEES was 15-30.

**ZUPT/ZARU noise** (:func:`identify_rest_noise`). The configured ZUPT/ZARU sigmas are set for
vehicles whose engine runs while they stand. A log's own rest periods show its noise: the
white scatter of the ZARU's window-mean gyro from the differences of successive windows
(angle random walk plus vibration; the bias drift over a rest is the filter's bias states'
business, not the ZARU's noise), and the IMU's velocity wobble inside each ZUPT window from
the de-meaned accelerometer beyond what its white noise and its bias drift explain (sway). The
identified sigma replaces the configured one only downwards (a larger scatter than configured
is reported, never used: that would hide a detector that took slow motion for rest), and never
below a floor.

**Receiver episodes** (:func:`receiver_episodes`): stretches of the final filter's GNSS
position innovations with a high NIS, and whether they coincide with changes in satellite count
or HDOP, so that ``diagnose`` can say when what remains is the receiver, not the tuning.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from ..chisquare import chi2
from ..nav.earth import lla_difference_ned

#: stretches of fixes are split where the interval exceeds this many median intervals
GAP_FACTOR = 3.0
#: the longest lag fitted: this fraction of the longest stretch, and at most MAX_LAG_S
MAX_LAG_FRACTION, MAX_LAG_S = 0.3, 600.0
#: log-spaced lags in the fit
N_LAGS = 32
#: contiguous blocks of the jackknife
N_BLOCKS = 10
#: at least this many fixes and this long a span for an identification
MIN_FIXES, MIN_SPAN_S = 100, 60.0
#: the correlated share is significant at this many jackknife sigmas, this share of the white
#: sigma (horizontal RMS), and a correlation time of this many fix intervals. Two sigmas, not
#: three: a slow error left out is averaged down as white (position NEES 15-30), one taken in
#: wrongly costs a little caution, and the share-of-white test is what keeps a white receiver
#: out (0 of 40 simulated white receivers taken at 2 sigmas; 1.5 m / 60 s and 120 s Gauss-Markov
#: errors in 120 s stretches taken on 18 and 17 of 20 seeds instead of 16 and 11 at 3 sigmas)
SIGNIFICANT_Z, SIGNIFICANT_FRACTION, MIN_TAU_FIXES = 2.0, 0.3, 5.0
#: a correlated share whose correlation time is at its bound is applied when the robust
#: (median-based) structure function shows at least this share of it: 1.5 m Gauss-Markov
#: errors of 60 or 120 s cut into 120 s stretches show 0.91-1.06 on 16 of 20 seeds at the bound
#: (0.53-0.71 on the others), a 14 m, 26 s multipath episode in a 200 s log 0.52-0.57 (10 seeds,
#: tests/test_gnss_multipath.py)
AT_BOUND_ROBUST_SHARE = 0.8
#: lag (s) of the regression that finds a position/velocity time offset, and the velocity
#: change (m/s RMS) it needs
OFFSET_LAG_S, OFFSET_MIN_DV = 5.0, 0.5
#: floor under the white sigma of a fix the filter uses: this many metres, and this share of
#: the receiver's (median) sigma. Receivers that smooth their positions with Doppler leave
#: almost no fix-to-fix noise but errors correlated over seconds, which one Gauss-Markov
#: process of a minute does not describe: the filter must not take consecutive fixes as exact
#: (on the copter log a white share at 0.001 m had the gate reject a fifth of the fixes)
MIN_WHITE_SIGMA_M, MIN_WHITE_SHARE = 0.05, 0.3


def _ned(lla: np.ndarray) -> np.ndarray:
    return lla_difference_ned(lla, np.broadcast_to(lla[0], lla.shape))


def _stretches(t: np.ndarray) -> np.ndarray:
    """Stretch number of each fix: a new one after every gap in the fixes."""
    dt = np.diff(t)
    med = float(np.median(dt)) if len(dt) else 1.0
    return np.concatenate([[0], np.cumsum(dt > GAP_FACTOR * med)])


def position_minus_velocity(t, pos_ned, vel_ned, stretch):
    """``q`` of the module docstring: position (NED m) minus the trapezoid integral of the
    velocity (m/s); differences of ``q`` are meaningful within one stretch only."""
    inc = 0.5 * (vel_ned[1:] + vel_ned[:-1]) * np.diff(t)[:, None]
    inc[np.diff(stretch) != 0] = 0.0
    return pos_ned - np.vstack([np.zeros(3), np.cumsum(inc, axis=0)])


def _lags(n_max: int) -> np.ndarray:
    return np.unique(np.round(np.geomspace(1, max(n_max, 1), N_LAGS)).astype(int))


#: median of a chi-square variable of one degree of freedom: median(d^2) / this is the
#: variance of a Gaussian difference d, robust to the minority of pairs an episode spoils
MEDIAN_CHI2_1 = 0.45493642311957


def structure_function(t, q, stretch, lags, n_blocks=N_BLOCKS):
    """Per lag (in fixes), over pairs within one stretch: the structure function of ``q``
    (lags, 3) m^2 (mean of the squared differences), its robust twin (their median, scaled to a
    variance: one multipath episode barely moves it), the mean without each block's pairs
    (n_blocks, lags, 3; NaN where a block holds all of a lag's pairs), the pair counts (lags,)
    and the mean time lag (lags,) s. The block is the one of the pair's first fix."""
    block = np.minimum(((t - t[0]) / max(t[-1] - t[0], 1e-9) * n_blocks).astype(int),
                       n_blocks - 1)
    d_all = np.full((len(lags), 3), np.nan)
    d_med = np.full((len(lags), 3), np.nan)
    d_jack = np.full((n_blocks, len(lags), 3), np.nan)
    counts = np.zeros(len(lags))
    tau = np.full(len(lags), np.nan)
    for i, lag in enumerate(lags):
        ok = stretch[lag:] == stretch[:-lag]
        if not ok.any():
            continue
        d2 = (q[lag:] - q[:-lag])[ok] ** 2
        b = block[:-lag][ok]
        counts[i] = len(d2)
        d_all[i] = np.mean(d2, axis=0)
        d_med[i] = np.median(d2, axis=0) / MEDIAN_CHI2_1
        for k in range(n_blocks):
            rest = b != k
            if rest.any():
                d_jack[k, i] = np.mean(d2[rest], axis=0)
        tau[i] = float(np.mean((t[lag:] - t[:-lag])[ok]))
    return d_all, d_med, d_jack, counts, tau


def velocity_random_walk(t, vel, stretch) -> np.ndarray:
    """Growth rate (m^2/s, per NED axis) of the variance of the integrated velocity noise:
    sigma_v^2 times the fix interval, with sigma_v from the second differences of the velocity
    (``v_k - (v_{k-1} + v_{k+1}) / 2`` has variance 1.5 sigma_v^2 for white noise)."""
    same = (stretch[2:] == stretch[:-2])
    d2 = (vel[1:-1] - 0.5 * (vel[:-2] + vel[2:]))[same]
    if len(d2) < 10:
        return np.full(3, 1e-9)
    # a robust scale: a few manoeuvres must not set it
    sv2 = (1.4826 * np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)) ** 2 / 1.5
    return sv2 * float(np.median(np.diff(t)))


def _model(theta, lag_s):
    """log D (lags, 3) for theta = [log s_w (3), log s_c (3), log r (3), log tau]."""
    sw2, sc2, r = np.exp(2 * theta[0:3]), np.exp(2 * theta[3:6]), np.exp(theta[6:9])
    tau = math.exp(theta[9])
    d = (2 * sw2[None, :] + 2 * sc2[None, :] * (1 - np.exp(-lag_s[:, None] / tau))
         + r[None, :] * lag_s[:, None])
    return np.log(d)


def _fit(d_hat, weight, lag_s, theta0, lo, hi):
    good = np.isfinite(d_hat) & (d_hat > 0)
    w = np.sqrt(weight)[:, None] * np.ones((1, 3))

    def res(th):
        # Cressie's weighted least squares (relative to the model, not to the estimate: the
        # log of a noisy estimate is biased low where few independent pairs are left)
        return ((np.where(good, d_hat, 0.0) / np.exp(_model(th, lag_s)) - 1.0) * w)[good]

    sol = least_squares(res, np.clip(theta0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                        x_scale=1.0)
    return sol.x, float(np.sum(sol.fun**2))


def identify(time_s, lla, vel_ned, reported_sigma_ned=None) -> dict:
    """The receiver's position error model from its fixes (time s, lla rad/rad/m, NED velocity
    m/s, reported 1-sigma NED m or None), as a JSON-ready report (see the module docstring):
    ``white_sigma_m``, ``correlated_sigma_m`` (NED), ``correlation_time_s``, each with a
    ``*_sigma_factor`` (1-sigma, multiplicative: the jackknife sigma of the log), the velocity
    random walk, the time offset, ``significant`` and, when not identified, ``note``."""
    t = np.asarray(time_s, float)
    ok = np.all(np.isfinite(lla), axis=1) & np.isfinite(t)
    if vel_ned is None:
        return {"identified": False, "note": "the log has no GNSS velocity to separate the "
                "slowly varying position error from the motion"}
    ok &= np.all(np.isfinite(vel_ned), axis=1)
    t, lla, vel = t[ok], np.asarray(lla, float)[ok], np.asarray(vel_ned, float)[ok]
    if len(t) < MIN_FIXES or t[-1] - t[0] < MIN_SPAN_S:
        return {"identified": False, "note": f"{len(t)} fixes over "
                f"{(t[-1] - t[0]) if len(t) else 0:.0f} s: too few for the error model (needs "
                f"{MIN_FIXES} over {MIN_SPAN_S:g} s)"}
    stretch = _stretches(t)
    q = position_minus_velocity(t, _ned(lla), vel, stretch)
    fix_dt = float(np.median(np.diff(t)))
    # a time offset between the receiver's position and velocity leaves offset * v in q
    lag0 = max(1, int(round(OFFSET_LAG_S / fix_dt)))
    offset = 0.0
    if len(t) > 2 * lag0:
        same = stretch[lag0:] == stretch[:-lag0]
        dq, dv = (q[lag0:] - q[:-lag0])[same], (vel[lag0:] - vel[:-lag0])[same]
        if len(dv) and math.sqrt(float(np.mean(dv[:, :2] ** 2))) > OFFSET_MIN_DV:
            offset = float(np.sum(dq * dv) / np.sum(dv * dv))
            q = q - offset * vel
    longest = float(max(np.ptp(t[stretch == s]) for s in np.unique(stretch)))
    max_lag_s = min(MAX_LAG_FRACTION * longest, MAX_LAG_S)
    lags = _lags(int(max_lag_s / fix_dt))
    d_all, d_med, d_jack, counts, lag_s = structure_function(t, q, stretch, lags)
    keep = np.isfinite(lag_s) & (counts > 10)
    lags, d_all, d_med, d_jack, counts, lag_s = (lags[keep], d_all[keep], d_med[keep],
                                                 d_jack[:, keep], counts[keep], lag_s[keep])
    if len(lags) < 6:
        return {"identified": False, "note": "the fixes have too few gap-free stretches long "
                "enough for the error model"}
    # about the number of independent pairs at each lag
    weight = counts / (lags + 1.0)
    lo = np.array([math.log(1e-3)] * 6 + [math.log(1e-9)] * 3 + [math.log(2 * fix_dt)])
    hi = np.array([math.log(1e3)] * 6 + [math.log(100.0)] * 3
                  + [math.log(max(0.5 * longest, 4 * fix_dt))])
    d0 = d_all[0]
    theta0 = np.concatenate([0.5 * np.log(0.5 * d0) - 0.3, 0.5 * np.log(0.5 * d0) - 0.3,
                             np.log(np.maximum(d0 * 1e-3, 1e-8)),
                             [math.log(min(max(0.2 * max_lag_s, 3 * fix_dt), hi[9] - 1e-6))]])
    # the velocity noise's random walk from the velocity's own fix-to-fix scatter (the motion is
    # smooth at the fix rate): fitted freely it would trade against a correlated share seen over
    # only a few correlation times
    r_vel = velocity_random_walk(t, vel, stretch)
    lo[6:9] = np.log(np.maximum(r_vel, 1e-9)) - 1e-6
    hi[6:9] = lo[6:9] + 2e-6
    theta0[6:9] = lo[6:9] + 1e-6
    theta, cost = _fit(d_all, weight, lag_s, theta0, lo, hi)
    # the white-only model, for the likelihood-like comparison
    lo_w, hi_w = lo.copy(), hi.copy()
    lo_w[3:6], hi_w[3:6] = math.log(1e-3), math.log(1e-3) + 1e-6
    theta_w, cost_w = _fit(d_all, weight, lag_s,
                           np.concatenate([theta[0:3], lo_w[3:6], theta[6:10]]), lo_w, hi_w)
    # delete-one-block jackknife
    jack = []
    for k in range(d_jack.shape[0]):
        if np.all(np.isfinite(d_jack[k])):
            jack.append(_fit(d_jack[k], weight, lag_s, theta, lo, hi)[0])
    jack = np.array(jack)
    m = len(jack)
    sig = (np.sqrt((m - 1) / m * np.sum((jack - jack.mean(axis=0)) ** 2, axis=0))
           if m > 2 else np.full(10, np.nan))
    sw, sc, r, tau = np.exp(theta[0:3]), np.exp(theta[3:6]), np.exp(theta[6:9]), \
        math.exp(theta[9])
    # blocks shorter than the correlation time make the jackknife optimistic: at least the
    # spread a record of T / tau correlation times leaves (an AR(1) process: the log of its
    # time constant has sigma sqrt(2 tau / T), the log of its sigma sqrt(tau / (2 T))). That
    # spread is taken at the upper one-sigma end of tau, not at the estimate: a record whose
    # slow error happened to vary fast gives a short tau and, evaluated there, an interval too
    # narrow to reach the truth (over seeds 1-30 of a 1.5 m / 60 s error over 600 s, the
    # 2-sigma interval of tau missed 60 s on 3 taken at the estimate, on 1 taken so)
    span = float(t[-1] - t[0])
    sig = np.where(np.isfinite(sig), sig, 0.0)
    tau_up = tau
    for _ in range(20):  # sigma = sqrt(2 tau e^sigma / T): converges while tau < 0.27 T
        s_tau = max(sig[9], math.sqrt(2 * min(tau_up, span) / span))
        tau_up = tau * math.exp(s_tau)
    sig[3:6] = np.maximum(sig[3:6], math.sqrt(min(tau_up, span) / (2 * span)))
    sig[9] = s_tau
    # the horizontal correlated sigma and its jackknife sigma
    sc_h = float(np.sqrt(np.mean(sc[:2] ** 2)))
    sw_h = float(np.sqrt(np.mean(sw[:2] ** 2)))
    sc_h_jack = (float(np.std(np.sqrt(np.mean(np.exp(2 * jack[:, 3:5]), axis=1)))
                 * math.sqrt(m - 1)) if m > 2 else float("nan"))
    at_bound = theta[9] >= hi[9] - 1e-3
    # the same share in the robust structure function: an episode of a minority of the fixes
    # (multipath) inflates the mean one only
    theta_r, _ = _fit(d_med, weight, lag_s, theta, lo, hi)
    sc_h_robust = float(np.sqrt(np.mean(np.exp(2 * theta_r[3:5]))))
    sw_h_robust = float(np.sqrt(np.mean(np.exp(2 * theta_r[0:2]))))
    # a white share at its lower bound: the receiver smooths its fixes, its errors are
    # correlated at every lag, and white + one Gauss-Markov process does not describe them
    white_at_bound = bool(np.any(theta[0:2] <= lo[0:2] + 1e-3))
    significant = bool(sc_h >= SIGNIFICANT_Z * sc_h_jack and sc_h >= SIGNIFICANT_FRACTION * sw_h
                       and tau >= MIN_TAU_FIXES * fix_dt and not white_at_bound
                       and sc_h_robust >= SIGNIFICANT_FRACTION * sw_h_robust
                       and (not at_bound or sc_h_robust >= AT_BOUND_ROBUST_SHARE * sc_h))
    rep = {"identified": True, "method": "structure function of position minus integrated "
           "velocity, jackknife uncertainties",
           "fixes": int(len(t)), "span_s": float(t[-1] - t[0]),
           "stretches": int(stretch[-1] + 1), "fix_interval_s": fix_dt,
           "max_lag_s": float(lag_s[-1]),
           "white_sigma_m": sw.tolist(), "white_sigma_factor": np.exp(sig[0:3]).tolist(),
           "correlated_sigma_m": sc.tolist(), "correlated_sigma_factor": np.exp(sig[3:6]).tolist(),
           "correlated_horizontal_m": sc_h, "correlated_horizontal_sigma_m": sc_h_jack,
           "correlation_time_s": tau, "correlation_time_sigma_factor": float(math.exp(sig[9])),
           "correlation_time_at_bound": bool(at_bound),
           "white_at_bound": white_at_bound,
           "correlated_horizontal_robust_m": sc_h_robust,
           "velocity_random_walk_m2_s": r.tolist(),
           "position_velocity_offset_s": offset,
           "fit_cost": cost, "white_only_fit_cost": cost_w,
           "significant": significant,
           "lags_s": lag_s.tolist(), "structure_function_m2": d_all.tolist()}
    if reported_sigma_ned is not None:
        rs = np.asarray(reported_sigma_ned, float)[ok]
        med = np.nanmedian(rs, axis=0)
        if np.all(np.isfinite(med) & (med > 0)):
            rep["reported_sigma_median_m"] = med.tolist()
            rep["total_over_reported"] = (np.hypot(sw, sc) / med).tolist()
    return rep


def significance_text(rep: dict) -> str:
    """Why the correlated share was (not) taken, in one clause."""
    if not rep.get("identified"):
        return rep.get("note", "not identified")
    sc, sj, sw = rep["correlated_horizontal_m"], rep["correlated_horizontal_sigma_m"], \
        float(np.sqrt(np.mean(np.square(rep["white_sigma_m"][:2]))))
    if rep.get("correlation_time_at_bound") and not rep.get("white_at_bound"):
        share = rep["correlated_horizontal_robust_m"] / max(sc, 1e-9)
        head = (f"correlation time at the longest this log can show "
                f"({rep['correlation_time_s']:.0f} s, half its longest stretch), horizontal "
                f"correlated sigma {sc:.2f} m (jackknife +/- {sj:.2f} m), {share:.2f} of it in "
                "the median-based structure function")
        if rep["significant"]:
            return head + ": a slow error spread over the log, applied at that time"
        return (head + f": a slow error cannot be told from one episode or a drift here (needs "
                f">= {SIGNIFICANT_Z:g} jackknife sigmas and >= {AT_BOUND_ROBUST_SHARE:g} of it "
                "in the median); not applied")
    if rep.get("white_at_bound"):
        return (f"no fix-to-fix noise left (white sigma {sw:.3f} m) but errors correlated at "
                "every lag: the receiver smooths its positions, and white noise plus one "
                "Gauss-Markov process does not describe them; not applied")
    return (f"horizontal correlated sigma {sc:.2f} m (jackknife +/- {sj:.2f} m) against a white "
            f"sigma of {sw:.2f} m, correlation time {rep['correlation_time_s']:.0f} s: "
            + ("significant" if rep["significant"] else "not significant")
            + f" (needs >= {SIGNIFICANT_Z:g} jackknife sigmas, >= {SIGNIFICANT_FRACTION:g} of the "
            f"white sigma and >= {MIN_TAU_FIXES:g} fix intervals)")


def format_report(rep: dict) -> list[str]:
    """Summary lines of an identification report (the ``gnss_error_model`` stats)."""
    if not rep:
        return []
    if not rep.get("identified"):
        return [f"GNSS error model: not identified ({rep.get('note')})"]

    def axes(v, f):
        return "/".join(f"{x:.2f}" for x in v) + " m (x/ " + "/".join(f"{x:.2f}" for x in f) + ")"

    lines = ["GNSS error model (from position minus integrated velocity): white N/E/D "
             + axes(rep["white_sigma_m"], rep["white_sigma_factor"]) + ", correlated "
             + axes(rep["correlated_sigma_m"], rep["correlated_sigma_factor"])
             + f", correlation time {rep['correlation_time_s']:.0f} s (x/ "
             f"{rep['correlation_time_sigma_factor']:.2f})"
             + (" at the longest the log can show" if rep["correlation_time_at_bound"] else "")]
    lines.append("  " + significance_text(rep) + (
        f"; correlated-error states {rep['applied']}" if rep.get("applied") else ""))
    if rep.get("white_sigma_used_m"):
        lines.append("  white share used per fix N/E/D (median) "
                     + "/".join(f"{x:.2f}" for x in rep["white_sigma_used_m"])
                     + f" m (at least {MIN_WHITE_SHARE:g} of the receiver's sigma)")
    return lines


# ---- the filter's configuration from the identified model -----------------------------------

def filter_model(rep: dict, reported_median_ned) -> dict | None:
    """The correlated-error states' sigma (NED m), correlation time (s) and the factor on the
    receiver's sigmas that leaves their white share, from a significant identification; None
    otherwise."""
    if not rep.get("identified") or not rep.get("significant"):
        return None
    med = np.asarray(reported_median_ned, float)
    sw = np.maximum(np.asarray(rep["white_sigma_m"], float),
                    np.maximum(MIN_WHITE_SIGMA_M, MIN_WHITE_SHARE * med))
    # the slow error at the upper one-sigma end of what the log shows: a filter given a slow
    # error that varies too fast or too little averages it down, and from ten correlation
    # times tau and sigma come out low together (the record's own mean is absorbed). Over
    # seeds 1-30 of a 1.5 m / 60 s error over 600 s, the pooled 2-sigma fraction of the
    # smoothed position was 0.887 with the estimates, 0.935 so, 0.920 with the true model
    return {"correlated_sigma_m": np.asarray(rep["correlated_sigma_m"], float)
            * np.asarray(rep["correlated_sigma_factor"], float),
            "correlation_time_s": float(rep["correlation_time_s"])
            * float(rep["correlation_time_sigma_factor"]),
            "white_sigma_factor": sw / np.maximum(med, 1e-6)}


#: keys that, set in the configuration file, leave the correlated-error model to the user
USER_KEYS = ("gnss.correlated_errors", "gnss.correlated_fraction", "gnss.correlation_time_s")


def configure(gnss, config, outages=()):
    """The configuration with the identified GNSS error model applied (correlated-error states
    on, their sigma and time, the white share of the receiver's sigmas) when its correlated
    share is significant, and the identification report (None when ``[gnss] identify_errors``
    is off). ``gnss``: the log's GnssData; fixes that fail the quality screen or lie in the
    ``outages`` windows ((start_s, duration_s)) are not used."""
    import dataclasses

    from .gnss_quality import assess as assess_gnss_quality

    g = config.gnss
    if not g.identify_errors:
        return config, None
    quality = assess_gnss_quality(gnss, g)
    ok = quality.usable.copy()
    for start, duration in outages:
        ok &= ~((gnss.time_s >= start) & (gnss.time_s < start + duration))
    reported = quality.pos_sigma_ned * g.pos_sigma_scale
    vel = gnss.vel_ned[ok] if (gnss.vel_ned is not None and g.use_velocity) else None
    rep = identify(gnss.time_s[ok], gnss.lla[ok], vel, reported[ok])
    user = [k for k in USER_KEYS if k in config.fixed_noise]
    model = filter_model(rep, np.nanmedian(reported[ok], axis=0)) if ok.any() else None
    if user:
        rep["applied"] = f"left to the configuration file ({', '.join(user)} set there)"
        return config, rep
    if model is None:
        rep["applied"] = "off" if not g.correlated_errors else "on (configured)"
        return config, rep
    rep["applied"] = "on"
    rep["white_sigma_used_m"] = (model["white_sigma_factor"]
                                 * np.nanmedian(reported[ok], axis=0)).tolist()
    new = dataclasses.replace(g, correlated_errors=True,
                              correlation_time_s=model["correlation_time_s"],
                              correlated_sigma_m=model["correlated_sigma_m"],
                              white_sigma_factor=model["white_sigma_factor"])
    return dataclasses.replace(config, gnss=new), rep


# ---- ZUPT / ZARU noise from the rest periods -------------------------------------------------

#: floors under the identified rest noise: the ZUPT in m/s, the ZARU in rad/s (a resting
#: vehicle is never quite still, and a sigma far below the filter's own velocity or bias
#: uncertainty makes the updates harsh: with a ZUPT floor of 0.0005 or 0.001 m/s a filter given
#: too optimistic an IMU preset ended a baro outage 3.5-4.4 m off in height instead of 0.9-1.1 m,
#: tests/test_baro_reacquire.py; so a sway-free log's ZUPT NIS stays below its band)
MIN_ZUPT_SIGMA_M_S = 2e-4
MIN_ZARU_SIGMA_RAD_S = 2e-5
#: the ZARU's sigma is raised to the scatter of its window means at most this many times the
#: configured one (beyond, the "rest" is likely not one)
ZARU_MAX_RAISE = 10.0
#: ... and the ZUPT's never below this share of the accelerometer's own white-noise velocity
#: scatter over one update interval, as the log measures it (not the preset's): the filter's
#: process noise is the preset's, and the measured noise is what stands between updates. Half
#: of it (ratio R/Q = 0.25) leaves the innovations of a sway-free rest nearly white
#: (lag-one autocorrelation about 0.17, NIS about 0.83 of its dimension); the former fixed 2
#: mm/s, ten times the scatter of a quiet IMU, gave a ZUPT NIS of 0.28 and correlations of
#: 0.7 on the simulated drives. Where the measured noise exceeds the process noise the filter
#: runs with (a preset quieter than the IMU: the copter's accelerometer is 6 times noisier than
#: the consumer preset at rest), the excess is velocity process noise over the rest periods
#: (``ZeroVelocity.rest_accel_psd``, see :mod:`.rest_updates`), not ZUPT noise: as ZUPT noise
#: (the floor once was) the wander is carried from update to update and the innovations are
#: correlated (the copter's at 0.38, its ZUPT whiteness failed).
ZUPT_FLOOR_NOISE_SHARE = 0.5
#: the window increments replace the sample differences' white noise below this share of it
INCREMENT_SHARE = 0.5
#: the ZUPT's sway estimate ignores accelerometer content slower than this, s
SWAY_HIGH_PASS_S = 2.0
#: updates at least, in one rest period, for it to count, and in all, for an identification
#: (a few seconds of "rest" around a take-off or landing are not enough to lower a sigma on)
MIN_REST_UPDATES, MIN_REST_TOTAL = 5, 50


def _rest_groups(t: np.ndarray, step: float) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(np.diff(t) > 2.5 * step)]) if len(t) else \
        np.zeros(0, int)


def _wobble_ss(ti, a, dti, win, cnt, ok, h, n_upd):
    """Sum over the samples of ``ok`` of the squared deviation (per axis) of the integrated
    high-passed acceleration ``a`` from its mean in each update window (``win``: each sample's
    window, ``cnt``: samples per window, ``h``: half-width of the running mean, samples)."""
    c = np.vstack([np.zeros(a.shape[1]), np.cumsum(a, axis=0)])
    lo = np.maximum(np.arange(len(a)) - h, 0)
    hi = np.minimum(np.arange(len(a)) + h + 1, len(a))
    v = np.cumsum((a - (c[hi] - c[lo]) / (hi - lo)[:, None]) * dti[:, None], axis=0)
    out = np.zeros(a.shape[1])
    for j in range(a.shape[1]):
        mean = np.bincount(win, weights=v[:, j], minlength=n_upd) / np.maximum(cnt, 1)
        out[j] = np.sum(((v[:, j] - mean[win]) ** 2)[ok])
    return out


def velocity_wobble(imu_time, accel, t_upd, step, group, drift_psd=None):
    """RMS (m/s, body x/y/z) of the IMU's velocity about its mean inside each ZUPT window
    (width ``step`` s around ``t_upd``), from the accelerometer (``accel``, m/s^2, body) minus
    its mean in each window (``group``: the rest period of each update); the part of it that the
    accelerometer's white noise alone would give (its sample-to-sample scatter integrated: a
    random walk, whose variance about its mean over a window of n samples of dt is
    sigma_a^2 dt^2 n / 6); the part that a bias drifting with driving PSD ``drift_psd``
    ((m/s^2)^2/s per body axis; None: none) leaves after the high-pass (the same computation on
    a simulated drift of that PSD, fixed seed); the white noise's velocity scatter over one
    update interval (m/s, sigma_a dt sqrt(n)); and the velocity the accelerometer adds over
    one update interval as successive windows show it (m/s, :func:`_increment_variance`).
    The accelerometer is high-passed (its running mean over SWAY_HIGH_PASS_S removed), so
    that its slow part (bias drift, tilt) does not
    count as motion; what is left of a consumer bias drift (a quiet simulated IMU at rest
    showed 3.3e-4 m/s of wobble for 1.8e-4 of white noise, all of the excess drift) is the
    filter's bias process noise too. The excess over both is what the point really moves at
    rest (sway, rocking)."""
    out_ss = np.zeros(3)
    white_ss = np.zeros(3)
    drift_ss = np.zeros(3)
    step_var = np.zeros(3)
    incr_var = np.zeros(3)
    n = n_incr = 0
    rng = np.random.default_rng(20261217)
    for g in np.unique(group):
        ts = t_upd[group == g]
        if len(ts) < MIN_REST_UPDATES:
            continue
        i0 = int(np.searchsorted(imu_time, ts[0] - 0.5 * step))
        i1 = int(np.searchsorted(imu_time, ts[-1] + 0.5 * step))
        if i1 - i0 < 4:
            continue
        ti, a = imu_time[i0:i1], accel[i0:i1]
        dti = np.diff(ti, prepend=ti[0] - (ti[1] - ti[0]))
        win = np.clip(np.searchsorted(ts + 0.5 * step, ti), 0, len(ts) - 1)
        cnt = np.bincount(win, minlength=len(ts)).astype(float)
        ok = cnt[win] >= 2
        dt_med = float(np.median(dti))
        # the accelerometer minus its running mean over SWAY_HIGH_PASS_S: the slow part (bias
        # drift, a tilt error) is the filter's business, not motion
        h = max(1, int(round(0.5 * SWAY_HIGH_PASS_S / dt_med)))
        out_ss += _wobble_ss(ti, a, dti, win, cnt, ok, h, len(ts))
        # white-noise variance per sample from first differences (var(diff) = 2 sigma^2)
        sa2 = np.var(np.diff(a, axis=0), axis=0) / 2.0
        n_w = float(np.mean(cnt[cnt > 0]))
        white_ss += sa2 * dt_med ** 2 * n_w / 6.0 * int(ok.sum())
        step_var += sa2 * dt_med ** 2 * (step / dt_med) * int(ok.sum())
        iv = _increment_variance(a, dti, win, cnt, len(ts))
        if np.all(np.isfinite(iv)):
            incr_var += iv * int(ok.sum())
            n_incr += int(ok.sum())
        if drift_psd is not None:
            walk = np.cumsum(rng.normal(0.0, 1.0, a.shape) * np.sqrt(
                np.asarray(drift_psd, float) * dti[:, None]), axis=0)
            drift_ss += _wobble_ss(ti, walk, dti, win, cnt, ok, h, len(ts))
        n += int(ok.sum())
    if not n:
        nan = np.full(3, np.nan)
        return nan, nan, nan, nan, nan
    return (np.sqrt(out_ss / n), np.sqrt(white_ss / n), np.sqrt(drift_ss / n),
            np.sqrt(step_var / n), np.sqrt(incr_var / n_incr) if n_incr else np.full(3, np.nan))


def _increment_variance(a, dti, win, cnt, n_upd):
    """Per-axis variance of the velocity the accelerometer ``a`` (m/s^2) adds over one update
    window (``win``: each sample's window), from the differences of successive full windows'
    increments (half their mean square: a constant bias or gravity cancels, a slow drift
    nearly): the velocity random walk per update as the log shows it. For white noise it is
    ``sigma_a^2 dt^2 n``; vibration that the sample-to-sample differences would count as white
    (high-frequency, anti-correlated from sample to sample) integrates to less (the Husky's
    lateral accelerometer: 0.018 m/s per update from its sample differences, 0.004 here, and
    its ZUPT innovations about 0.004)."""
    full = cnt >= 0.75 * np.max(cnt) if len(cnt) else cnt > 0
    span = np.bincount(win, weights=dti, minlength=n_upd)
    step = float(np.median(span[full])) if full.any() else 0.0
    out = np.zeros(a.shape[1])
    for j in range(a.shape[1]):
        # each window's mean acceleration times the update interval: windows of 9 and of 10
        # samples (clock jitter) then differ by noise, not by a sample of gravity
        dv = step * np.bincount(win, weights=a[:, j] * dti, minlength=n_upd) / np.maximum(
            span, 1e-12)
        pair = full[1:] & full[:-1]
        d = np.diff(dv)[pair]
        # robust (1.4826 median |d|): the first or last windows of a rest may hold the start
        # of the motion, whose acceleration is no noise
        out[j] = 0.5 * (1.4826 * float(np.median(np.abs(d)))) ** 2 if len(d) else np.nan
    return out


def _difference_scatter(values: np.ndarray, group: np.ndarray) -> tuple[np.ndarray, int]:
    """Per-axis white scatter of ``values`` from the differences of successive values inside
    each group (groups of at least MIN_REST_UPDATES): ``var(diff) = 2 sigma^2`` for white
    noise, while a slow drift (a bias wandering over the rest) adds only its change over one
    interval; and the number of values used. Scatter about a period's mean would count the
    drift, which the filter's bias states already carry."""
    ss = np.zeros(values.shape[1])
    n_diff = 0
    used = 0
    for g in np.unique(group):
        sel = group == g
        if sel.sum() < MIN_REST_UPDATES:
            continue
        d = np.diff(values[sel], axis=0)
        ss += np.sum(d * d, axis=0)
        n_diff += len(d)
        used += int(sel.sum())
    return (np.sqrt(ss / (2.0 * n_diff)) if n_diff else np.full(values.shape[1], np.nan)), used


def identify_rest_noise(measurements, imu, step_s: float, fixed=(),
                        imu_model=None) -> tuple[list, dict]:
    """The measurements with the ZUPT and ZARU sigmas identified from the rest periods (see the
    module docstring: only ever lowered, floored), and the report. ``imu``: the log's
    :class:`insproc.log.ImuData`; ``step_s``: the ZUPT/ZARU update interval; ``fixed``: the
    configuration keys the user set ("aiding.zupt_sigma_m_s", "aiding.zaru_sigma_rad_s" keep
    theirs); ``imu_model``: the run's :class:`insproc.config.ImuModel`, whose accelerometer
    bias drift is not counted as sway (None: all of the excess is)."""
    from .aiding_residuals import ZeroAngularRate, ZeroVelocity

    report: dict = {}
    out = []
    for m in measurements:
        if not isinstance(m, (ZeroVelocity, ZeroAngularRate)) or len(m) < MIN_REST_TOTAL:
            out.append(m)
            continue
        key = "zaru" if isinstance(m, ZeroAngularRate) else "zupt"
        if f"aiding.{key}_sigma_{'rad_s' if key == 'zaru' else 'm_s'}" in fixed:
            report[key] = {"identified": False, "unit": "rad/s" if key == "zaru" else "m/s",
                           "configured_sigma": np.asarray(m.sigma[0], float).tolist(),
                           "note": "set in the configuration file"}
            out.append(m)
            continue
        group = _rest_groups(m.time_s, step_s)
        configured = np.asarray(m.sigma[0], float)
        extra = {}
        if isinstance(m, ZeroAngularRate):
            scatter, used = _difference_scatter(m.values, group)
            floor, unit, key = MIN_ZARU_SIGMA_RAD_S, "rad/s", "zaru"
        else:
            accel = imu.rate_rows("accel")  # its windows' rates only (a long log's: 0.7 GB)
            drift_psd = None if imu_model is None else imu_model.accel_bias_driving_psd()
            wob, white, drift, step_noise, increments = velocity_wobble(
                imu.time_s, accel, m.time_s, step_s, group, drift_psd)
            sway = np.sqrt(np.maximum(wob**2 - white**2 - drift**2, 0.0))
            h = float(np.sqrt(np.mean(sway[:2] ** 2)))
            scatter, used = np.array([h, h, sway[2]]), int(len(m))
            floor, unit, key = MIN_ZUPT_SIGMA_M_S, "m/s", "zupt"
            if np.all(np.isfinite(step_noise)) and np.all(np.isfinite(increments)):
                # the white part per update, from the sample differences; but they count
                # vibration faster than the samples as white (the Husky's lateral axis: 0.018
                # m/s per update, its ZUPT innovations about 0.004), so where the window
                # increments show less than half of it, theirs. The increments hold the bias
                # drift the model carries too (a random walk of PSD q moves successive window
                # means by q step 2/3: q step^3 / 3 in this statistic) and are noisier (one
                # value per update, not per sample: not used where the two agree)
                drift2 = (0.0 if drift_psd is None
                          else np.asarray(drift_psd, float) * step_s ** 3 / 3.0)
                seen2 = np.maximum(increments ** 2 - drift2, 0.0)
                white2 = np.where(seen2 < INCREMENT_SHARE ** 2 * step_noise ** 2, seen2,
                                  step_noise ** 2)
                step_noise = np.sqrt(white2)
                floor = max(floor, ZUPT_FLOOR_NOISE_SHARE * math.sqrt(float(np.mean(white2))))
                extra = {"wobble": wob.tolist(), "white_part": white.tolist(),
                         "bias_drift_part": drift.tolist(),
                         "white_noise_per_update": step_noise.tolist()}
                if imu_model is not None:
                    # what of it the filter's process noise does not carry (an IMU noisier
                    # than its preset) is velocity process noise at rest (rest_updates)
                    modelled2 = (imu_model.accel_vrw * np.asarray(
                        imu_model.accel_vrw_axis_factors, float)) ** 2 * step_s
                    excess = np.maximum(white2 - modelled2, 0.0) / step_s
                    if np.any(excess > 0.0):
                        m.rest_accel_psd = excess
                        extra["rest_process_noise_m_s_sqrt_s"] = np.sqrt(excess).tolist()
        if used < MIN_REST_TOTAL or not np.all(np.isfinite(scatter)):
            report[key] = {"identified": False, "configured_sigma": configured.tolist(),
                           "unit": unit, "note": "too few updates in rest periods"}
            out.append(m)
            continue
        top = configured
        if key == "zaru":
            # the gyro's own noise over the window is the ZARU's measurement noise: a gyro
            # noisier at rest than its model (the copter's and the Husky's, 1.4-5.8x) gets
            # its scatter, not the model's (the NIS mean was 1.8-3 of its dimension)
            top = np.maximum(configured, np.minimum(scatter, ZARU_MAX_RAISE * configured))
        new = np.clip(scatter, floor, top)
        report[key] = {"identified": True, "unit": unit, "updates": used,
                       "scatter": scatter.tolist(), "configured_sigma": configured.tolist(),
                       "sigma": new.tolist(), "floor": floor,
                       "above_configured": bool(np.any(scatter > configured)),
                       "lowered": bool(np.any(new < configured)),
                       "raised": bool(np.any(new > configured)), **extra}
        m.sigma = np.tile(new, (len(m), 1))
        out.append(m)
    return out, report


def format_rest_noise(rep: dict) -> list[str]:
    lines = []
    for key, r in (rep or {}).items():
        if not r.get("identified"):
            continue
        lines.append(f"{key.upper()} noise from the rest periods: scatter "
                     + "/".join(f"{x:.3g}" for x in r["scatter"]) + f" {r['unit']}, sigma used "
                     + "/".join(f"{x:.3g}" for x in r["sigma"]) + " (configured "
                     + "/".join(f"{x:.3g}" for x in r["configured_sigma"]) + ")"
                     + ("; the gyro at rest is noisier than its model: raised to the scatter"
                        if r.get("raised") else
                        "; the scatter exceeds the configured sigma: kept the configured one"
                        if r["above_configured"] else ""))
        if r.get("rest_process_noise_m_s_sqrt_s"):
            lines.append("  the accelerometer at rest is noisier than the IMU model: "
                         + "/".join(f"{x:.3g}" for x in r["rest_process_noise_m_s_sqrt_s"])
                         + " m/s/sqrt(s) (body x/y/z) added as velocity process noise over "
                         "the rests")
    return lines


# ---- what remains: the receiver's episodes ---------------------------------------------------

#: a burst: a run of GNSS position updates whose NIS, averaged over BURST_WINDOW updates,
#: exceeds the upper BURST_P point of its chi-square band
BURST_WINDOW, BURST_P = 10, 0.999
#: a change in satellite count of at least this many, or in HDOP of this factor, within
#: EVENT_WINDOW_S of a burst's start or inside it, makes it a receiver episode
SAT_CHANGE, HDOP_FACTOR, EVENT_WINDOW_S = 2, 1.3, 10.0


def receiver_episodes(rec, gnss) -> dict | None:
    """Bursts of the GNSS position innovations (``rec``: its InnovationRecord) and their
    coincidence with satellite count and HDOP changes in ``gnss``; None without the record."""
    if rec is None or len(rec) < 5 * BURST_WINDOW:
        return None
    acc = np.asarray(rec.accepted, bool)
    t = rec.time_s
    nis = np.asarray(rec.nis, float)
    w = BURST_WINDOW
    kern = np.ones(w) / w
    mean = np.convolve(np.where(np.isfinite(nis), nis, 0.0), kern, mode="same")
    thr = chi2.ppf(BURST_P, w * rec.dim) / w
    hot = (mean > thr) | ~acc
    # runs of hot updates
    edges = np.flatnonzero(np.diff(np.concatenate([[0], hot.astype(int), [0]])))
    runs = list(zip(edges[::2], edges[1::2]))
    sats = gnss.num_sats if gnss.num_sats is not None else None
    hdop = gnss.hdop if gnss.hdop is not None else None
    episodes = []
    for a, b in runs:
        t0, t1 = float(t[a]), float(t[b - 1])
        sel = (gnss.time_s >= t0 - EVENT_WINDOW_S) & (gnss.time_s <= t1 + 1e-9)
        ev = []
        if sats is not None and np.isfinite(sats[sel]).sum() > 1:
            s = sats[sel][np.isfinite(sats[sel])]
            if s.max() - s.min() >= SAT_CHANGE:
                ev.append(f"satellites {int(s.max())} -> {int(s.min())}")
        if hdop is not None and np.isfinite(hdop[sel]).sum() > 1:
            h = hdop[sel][np.isfinite(hdop[sel])]
            if h.min() > 0 and h.max() / h.min() >= HDOP_FACTOR:
                ev.append(f"HDOP {h.min():.2f} -> {h.max():.2f}")
        episodes.append({"start_s": t0, "end_s": t1, "updates": int(b - a),
                         "peak_window_nis": float(mean[a:b].max()) / rec.dim,
                         "receiver_events": ev})
    n_hot = int(hot.sum())
    with_events = [e for e in episodes if e["receiver_events"]]
    hot_with = sum(e["updates"] for e in with_events)
    return {"updates": int(len(rec)), "burst_updates": n_hot,
            "burst_fraction": n_hot / len(rec), "episodes": len(episodes),
            "episodes_with_receiver_events": len(with_events),
            "burst_updates_with_receiver_events": hot_with,
            "window_updates": w, "threshold_mean_nis": float(thr),
            "listed": sorted(episodes, key=lambda e: -e["updates"])[:20],
            "has_quality_fields": sats is not None or hdop is not None}
