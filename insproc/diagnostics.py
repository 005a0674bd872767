"""``insproc diagnose``: can this trajectory be trusted?

Reads only a :class:`~insproc.solution.RunResult` (and optionally the onboard estimator's or a
simulator's trajectory) and returns a JSON-ready dict of checks, each with a verdict
``pass`` / ``warn`` / ``fail`` and the threshold that produced it:

* convergence: when each state group's sigma settles, final sigmas, whether heading and the
  biases are observable in this log (their sigma shrinks only with suitable motion);
* consistency per measurement type: NIS against its chi-square distribution (mean, fraction
  outside the per-sample 95% band, over time windows), innovation whiteness (autocorrelation
  and Ljung-Box), innovation bias, gated outliers;
* forward vs smoothed: separation against the sigma of the smoother's correction;
* against the onboard estimator (and truth, when simulated): differences with statistics;
* GNSS outages: each gap, its length, and the position sigma growth across it.

All statistics on innovations use the accepted updates only: gated ones are listed as outliers.
"""

from __future__ import annotations

import math

import numpy as np

from .chisquare import chi2
from .estimation import observability
from .log import Trajectory
from .nav.attitude import wrap_angle
from .nav.earth import lla_difference_ned
from .solution import InnovationRecord, NavSolution, RunResult

PASS, WARN, FAIL = "pass", "warn", "fail"
_RANK = {PASS: 0, WARN: 1, FAIL: 2}
DEG_H = math.degrees(1.0) * 3600.0  # rad/s -> deg/h

# ---- thresholds (every verdict names the one it used) ----------------------------------------
#: a sigma has settled once 90% of its total reduction (initial -> steady level) is done
SETTLE_FRACTION = 0.9
#: steady level / initial sigma below which a state counts as observable, and as not observable
#: (the same thresholds as the estimator's own report of its estimated sensor parameters)
OBSERVABLE_RATIO, UNOBSERVABLE_RATIO = observability.OBSERVABLE_RATIO, observability.WEAK_RATIO
#: a position/velocity/attitude sigma ending above this multiple of its initial value warns
SIGMA_GROWTH_WARN = 2.0
#: mean NIS / dimension: pass inside the first band, warn inside the second
NIS_RATIO_PASS, NIS_RATIO_WARN = (0.5, 2.0), (1.0 / 3.0, 3.0)
#: fraction of samples outside the per-sample two-sided 95% band (5% expected)
NIS_OUTSIDE_PASS, NIS_OUTSIDE_WARN = 0.10, 0.20
#: fraction of time windows whose mean NIS is outside its 95% band (5% expected)
NIS_WINDOWS_PASS, NIS_WINDOWS_WARN = 0.15, 0.30
#: Ljung-Box p-value (Bonferroni over components) and autocorrelation size for whiteness
WHITE_P_FAIL, WHITE_P_WARN, WHITE_R_FAIL = 1e-3, 1e-2, 0.3
#: innovation bias: |z| significance, and size in innovation sigmas
BIAS_Z, BIAS_FAIL_SIGMA, BIAS_WARN_SIGMA = 3.29, 0.5, 0.2
#: fraction of updates rejected by the gate
REJECT_PASS, REJECT_WARN = 0.01, 0.05
#: forward-smoothed separation in sigmas of the smoother correction
SEP_MAX_WARN, SEP_MAX_FAIL = 5.0, 8.0
SEP_FRAC3_WARN, SEP_FRAC3_FAIL = 0.01, 0.05
#: floor of the correction sigma, as a fraction of the forward sigma (see _separation)
SEP_FLOOR = 0.1
#: a GNSS gap is an outage when longer than this many median update intervals
OUTAGE_FACTOR = 3.0
OUTAGE_SIGMA_FAIL_M = 10.0
#: a withheld-GNSS outage whose end error exceeds this many predicted sigmas warns
DRIFT_SIGMA_WARN = 3.0
#: RMS differences to the onboard estimator: (pass up to, warn up to)
REFERENCE_LIMITS = {"horizontal_m": (3.0, 10.0), "vertical_m": (5.0, 15.0),
                    "horizontal_speed_m_s": (0.5, 1.5), "roll_pitch_deg": (2.0, 5.0),
                    "yaw_deg": (5.0, 15.0)}
#: fraction of truth errors beyond 3 sigma (0.27% expected)
TRUTH_FRAC3_PASS, TRUTH_FRAC3_WARN = 0.02, 0.10
MAX_LISTED = 100


def _check(section: str, name: str, verdict: str, value, threshold: str, detail: str = "") -> dict:
    return {"section": section, "name": name, "verdict": verdict, "value": value,
            "threshold": threshold, "detail": detail}


def _banded(value: float, pass_band, warn_band) -> str:
    if pass_band[0] <= value <= pass_band[1]:
        return PASS
    return WARN if warn_band[0] <= value <= warn_band[1] else FAIL


def _upto(value: float, pass_max: float, warn_max: float) -> str:
    return PASS if value <= pass_max else WARN if value <= warn_max else FAIL


def worst(verdicts) -> str:
    verdicts = list(verdicts)
    return max(verdicts, key=_RANK.__getitem__) if verdicts else PASS


def _f(x, nd=4):
    """Rounded float for the JSON output; None for NaN."""
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


def _fl(a, nd=4):
    return [_f(v, nd) for v in np.asarray(a, dtype=float).ravel()]


# ---- convergence ----------------------------------------------------------------------------

def sigma_groups(sol: NavSolution) -> dict[str, tuple[np.ndarray, str]]:
    """Sigma series per state group, with units: position and velocity RSS over NED, roll/pitch
    RSS, heading, and each bias axis."""
    g = {
        "position": (np.linalg.norm(sol.pos_sigma_ned, axis=1), "m"),
        "velocity": (np.linalg.norm(sol.vel_sigma_ned, axis=1), "m/s"),
        "attitude": (np.degrees(np.linalg.norm(sol.euler_sigma[:, :2], axis=1)), "deg"),
        "heading": (np.degrees(sol.euler_sigma[:, 2]), "deg"),
    }
    for i, ax in enumerate("xyz"):
        g[f"accel_bias_{ax}"] = (sol.accel_bias_sigma[:, i], "m/s^2")
    for i, ax in enumerate("xyz"):
        g[f"gyro_bias_{ax}"] = (sol.gyro_bias_sigma[:, i] * DEG_H, "deg/h")
    return g


def settle(time_s: np.ndarray, sigma: np.ndarray) -> dict:
    """Initial, steady and final sigma, and when the sigma settled.

    The steady level is the median over the second half of the run (robust to a late outage);
    the sigma has settled when ``SETTLE_FRACTION`` of the drop from the initial value to the
    steady level is done. No drop of more than ``1 - UNOBSERVABLE_RATIO`` means it never did.
    """
    ok = np.isfinite(sigma)
    t, s = time_s[ok], sigma[ok]
    if len(s) < 2:
        return {"initial": None, "steady": None, "final": None, "ratio": None, "settle_s": None,
                "observability": "no sigma"}
    s0, s_end = s[0], s[-1]
    steady = float(np.median(s[t >= t[0] + 0.5 * (t[-1] - t[0])]))
    ratio = steady / s0 if s0 > 0 else float("nan")
    settle_s = None
    if ratio < UNOBSERVABLE_RATIO:
        level = steady + (1.0 - SETTLE_FRACTION) * (s0 - steady)
        settle_s = float(t[np.argmax(s <= level)] - t[0])
    return {"initial": _f(s0, 6), "steady": _f(steady, 6), "final": _f(s_end, 6),
            "ratio": _f(ratio), "settle_s": _f(settle_s, 2) if settle_s is not None else None,
            "observability": _observability(ratio)[1]}


def _observability(ratio) -> tuple[str, str]:
    if ratio is None or not math.isfinite(ratio):
        return WARN, "no sigma"
    what = observability.observability_verdict(ratio)
    if what == "not observable":
        return WARN, "not observable in this log (needs motion / excitation)"
    return (PASS if what == "observable" else WARN), what


def estimated_parameters(stats: dict) -> list[dict]:
    """Observability checks of the GNSS lever arm and delay when the run estimated them (from
    the run's ``stats["gnss_states"]``, see insproc.pipeline.gnss_state_report)."""
    gs = (stats or {}).get("gnss_states") or {}
    rows = list(gs.get("lever_arm", [])) + ([gs["latency"]] if "latency" in gs else [])
    thr = (f"observable if final/prior sigma < {OBSERVABLE_RATIO}; warn between; "
           f"not observable (warn) if >= {UNOBSERVABLE_RATIO}")
    out = []
    for r in rows:
        v, what = _observability(r["sigma_ratio"])
        out.append(_check("observability", r["name"], v, _f(r["sigma_ratio"], 3), thr,
                          f"{what}: {r['value']:+.3f} +/- {r['sigma']:.3f} {r['unit']} (prior "
                          f"1-sigma {r['prior_sigma']:.3f})"))
    return out + mounting_checks(stats)


def mounting_checks(stats: dict) -> list[dict]:
    """Observability checks of the IMU mounting a first pass estimated (the mounting rows of
    ``stats["installation"]``, see insproc.estimation.observability.installation_report)."""
    from .estimation import mounting

    rows = [r for r in ((stats or {}).get("installation") or {}).get("rows", [])
            if r["name"].startswith("mounting") and r["sigma"] is not None]
    thr = (f"observable if 1-sigma <= {np.degrees(mounting.OBSERVABLE_SIGMA):g} deg; warn "
           f"(weakly observable) up to {np.degrees(mounting.WEAK_SIGMA):g} deg, and (not "
           "observable) beyond; roll is weakly observable at best (the road's roll is its "
           "floor) and passes unless not observable")
    out = []
    for r in rows:
        good = r["verdict"] == "observable" or (r["name"] == "mounting roll"
                                                 and r["verdict"] == "weakly observable")
        out.append(_check("observability", r["name"], PASS if good else WARN, _f(r["sigma"], 3),
                          thr, f"{r['verdict']}: {r['value']:+.2f} +/- {r['sigma']:.2f} deg, "
                          f"{'applied' if r['applied'] else 'not applied'}; {r['evidence']}"))
    return out


def convergence(sol: NavSolution, stats: dict | None = None) -> dict:
    """Convergence of the forward filter (the smoother's sigmas are small everywhere)."""
    groups = {}
    for name, (sig, unit) in sigma_groups(sol).items():
        groups[name] = {"unit": unit, **settle(sol.time_s, sig)}
    checks = []
    thr_settle = (f"settle time: {SETTLE_FRACTION:.0%} of the drop from the initial to the "
                  f"steady (second-half median) sigma; a sigma that starts at its steady level "
                  f"passes; warn if it ends above {SIGMA_GROWTH_WARN} x its initial value")
    for name in ("position", "velocity", "attitude"):
        g = groups[name]
        if g["settle_s"] is not None:
            v, detail = PASS, ""
        elif g["initial"] is None:
            v, detail = WARN, "no sigma"
        elif g["final"] > SIGMA_GROWTH_WARN * g["initial"]:
            v, detail = WARN, "sigma grew: not constrained by the measurements"
        else:
            v, detail = PASS, "at its steady level from the start"
        checks.append(_check("convergence", name, v, g["settle_s"], thr_settle,
                             f"sigma {g['initial']} -> {g['final']} {g['unit']}"
                             + (f"; {detail}" if detail else "")))
    thr_obs = (f"observable if steady/initial sigma < {OBSERVABLE_RATIO}; warn between; "
               f"not observable (warn) if >= {UNOBSERVABLE_RATIO}")

    def obs(names, label):
        ratios = [groups[n]["ratio"] for n in names]
        ratios = [r for r in ratios if r is not None]
        r = max(ratios) if ratios else None
        v, what = _observability(r)
        detail = what + ("; per axis: " + ", ".join(
            f"{n.rsplit('_', 1)[-1]} {groups[n]['ratio']}" for n in names) if len(names) > 1
            else f"; sigma {groups[names[0]]['initial']} -> {groups[names[0]]['final']} "
                 f"{groups[names[0]]['unit']}")
        checks.append(_check("observability", label, v, r, thr_obs, detail))

    obs(["heading"], "heading")
    obs([f"accel_bias_{a}" for a in "xyz"], "accel bias")
    obs([f"gyro_bias_{a}" for a in "xyz"], "gyro bias")
    checks += estimated_parameters(stats)
    return {"solution": sol.label, "groups": groups, "checks": checks}


# ---- consistency ----------------------------------------------------------------------------

def whiten(rec: InnovationRecord, mask: np.ndarray | None = None) -> np.ndarray:
    """Innovations premultiplied by the inverse Cholesky factor of S: (M, d), ideally i.i.d.
    N(0, 1). Falls back to division by sqrt(diag S) for samples whose S is not positive
    definite."""
    nu = rec.innovation if mask is None else rec.innovation[mask]
    S = rec.innovation_cov if mask is None else rec.innovation_cov[mask]
    out = np.full(nu.shape, np.nan)
    if not len(nu):
        return out
    sig = np.sqrt(np.abs(np.einsum("nii->ni", S)))
    with np.errstate(divide="ignore", invalid="ignore"):
        out[:] = nu / sig
    good = np.all(np.isfinite(S.reshape(len(S), -1)), axis=1) & np.all(np.isfinite(nu), axis=1)
    try:
        L = np.linalg.cholesky(S[good])
        out[good] = np.linalg.solve(L, nu[good][..., None])[..., 0]
    except np.linalg.LinAlgError:
        pass  # some S not positive definite: keep the per-component normalization
    return out


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalized sample autocorrelation r_1..r_max_lag of a series (by sample index)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)] - np.nanmean(x)
    n = len(x)
    denom = float(np.dot(x, x))
    if n < 2 or denom == 0:
        return np.zeros(max_lag)
    # FFT-based: full autocovariance in O(n log n)
    nfft = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(x, nfft)
    acov = np.fft.irfft(f * np.conj(f), nfft)[: max_lag + 1]
    return acov[1:] / denom


def ljung_box(r: np.ndarray, n: int) -> tuple[float, float]:
    """Ljung-Box Q over the lags in ``r`` and its p-value (chi-square, len(r) dof)."""
    h = len(r)
    k = np.arange(1, h + 1)
    q = float(n * (n + 2) * np.sum(r**2 / (n - k)))
    return q, float(chi2.sf(q, h))


def whiteness_lags(n: int) -> int:
    return int(max(1, min(20, n // 5)))


def nis_windows(time_s: np.ndarray, nis: np.ndarray, dim: int) -> dict:
    """Mean NIS over consecutive windows of accepted updates and each window's 95% band."""
    n = len(nis)
    w = max(10, n // 20)
    k = n // w
    if k == 0:
        return {"window_samples": w, "time_s": [], "mean": [], "band_95": None,
                "fraction_outside": None}
    means = nis[: k * w].reshape(k, w).mean(axis=1)
    times = time_s[: k * w].reshape(k, w).mean(axis=1)
    lo, hi = chi2.ppf([0.025, 0.975], w * dim) / w
    outside = (means < lo) | (means > hi)
    return {"window_samples": int(w), "time_s": _fl(times, 3), "mean": _fl(means),
            "band_95": [_f(lo), _f(hi)], "fraction_outside": _f(outside.mean())}


def consistency(rec: InnovationRecord) -> dict:
    """NIS, whiteness, bias and outliers of one measurement type (section layout in the module
    docstring)."""
    name, d = rec.name, rec.dim
    acc = np.asarray(rec.accepted, dtype=bool)
    n_all, n = len(acc), int(acc.sum())
    out = {"measurement": name, "dim": d, "unit": rec.unit, "components": list(rec.components),
           "attempted": n_all, "used": n, "rejected": n_all - n, "checks": []}
    checks = out["checks"]
    out["outliers"] = _outliers(rec, acc)
    frac_rej = (n_all - n) / n_all if n_all else 0.0
    checks.append(_check(name, "gated outliers", _upto(frac_rej, REJECT_PASS, REJECT_WARN),
                         _f(frac_rej), f"fraction rejected by the gate: pass <= {REJECT_PASS}, "
                         f"warn <= {REJECT_WARN}", f"{n_all - n} of {n_all} rejected"
                         + (_zupt_rejections(rec, acc) if name == "zupt" else "")))
    if n < 10:
        checks.append(_check(name, "data", WARN, n, "at least 10 accepted updates",
                             "too few accepted updates for statistics"))
        return out
    t, nis = rec.time_s[acc], np.asarray(rec.nis, dtype=float)[acc]
    # NIS against chi-square(d)
    lo, hi = chi2.ppf([0.025, 0.975], d)
    mlo, mhi = chi2.ppf([0.025, 0.975], n * d) / n
    mean = float(np.nanmean(nis))
    ratio = mean / d
    outside = float(np.mean((nis < lo) | (nis > hi)))
    out["nis"] = {"mean": _f(mean), "expected": d, "ratio": _f(ratio),
                  "mean_band_95": [_f(mlo), _f(mhi)], "band_95": [_f(lo), _f(hi)],
                  "fraction_outside_95": _f(outside),
                  "fraction_above_95": _f(np.mean(nis > hi)),
                  "fraction_below_95": _f(np.mean(nis < lo))}
    hint = ("S too small: measurement noise or process noise set too low" if ratio > 1 else
            "S too large: measurement noise set too high")
    checks.append(_check(name, "NIS mean", _banded(ratio, NIS_RATIO_PASS, NIS_RATIO_WARN),
                         _f(ratio), f"mean NIS / dim: pass in [{NIS_RATIO_PASS[0]}, "
                         f"{NIS_RATIO_PASS[1]}], warn in [{NIS_RATIO_WARN[0]:.2f}, "
                         f"{NIS_RATIO_WARN[1]}]",
                         f"mean {mean:.3g} for dim {d}" + (f" ({hint})" if abs(math.log(ratio))
                                                            > math.log(2) else "")))
    checks.append(_check(name, "NIS 95% band", _upto(outside, NIS_OUTSIDE_PASS,
                                                     NIS_OUTSIDE_WARN), _f(outside),
                         f"fraction outside chi2({d}) [{lo:.3g}, {hi:.3g}]: 0.05 expected, pass "
                         f"<= {NIS_OUTSIDE_PASS}, warn <= {NIS_OUTSIDE_WARN}"))
    win = nis_windows(t, nis, d)
    out["nis_windows"] = win
    if win["fraction_outside"] is not None:
        checks.append(_check(name, "NIS over time", _upto(win["fraction_outside"],
                                                          NIS_WINDOWS_PASS, NIS_WINDOWS_WARN),
                             win["fraction_outside"],
                             f"fraction of {win['window_samples']}-update windows with mean NIS "
                             f"outside its 95% band: pass <= {NIS_WINDOWS_PASS}, warn <= "
                             f"{NIS_WINDOWS_WARN}"))
    # whiteness and bias on whitened innovations
    e = whiten(rec, acc)
    lags = whiteness_lags(n)
    band = 1.96 / math.sqrt(n)
    white, bias = {}, {}
    p_min, r_max, m_worst = 1.0, 0.0, 0.0
    raw = rec.innovation[acc]
    for i, comp in enumerate(rec.components):
        r = autocorrelation(e[:, i], lags)
        q, p = ljung_box(r, n)
        white[comp] = {"autocorrelation": _fl(r), "ljung_box_q": _f(q, 2), "p_value": _f(p, 6),
                       "fraction_outside_band": _f(np.mean(np.abs(r) > band))}
        p_min, r_max = min(p_min, p), max(r_max, float(np.max(np.abs(r))))
        # effective sample size for a mean of an AR(1)-like series
        r1 = float(np.clip(r[0], 0.0, 0.99))
        n_eff = max(1.0, n * (1 - r1) / (1 + r1))
        m = float(np.nanmean(e[:, i]))
        z = m / (float(np.nanstd(e[:, i])) / math.sqrt(n_eff))
        raw_mean = float(np.nanmean(raw[:, i]))
        raw_se = float(np.nanstd(raw[:, i])) / math.sqrt(n_eff)
        bias[comp] = {"mean_sigma": _f(m), "z": _f(z, 2), "mean": _f(raw_mean, 6),
                      "standard_error": _f(raw_se, 6), "n_effective": _f(n_eff, 1)}
        if abs(z) > BIAS_Z and abs(m) > abs(m_worst):
            m_worst = m
    p_adj = min(1.0, p_min * d)
    out["whiteness"] = {"lags": lags, "band": _f(band), "components": white,
                        "p_value_bonferroni": _f(p_adj, 6), "max_abs_autocorrelation": _f(r_max)}
    out["bias"] = bias
    if p_adj < WHITE_P_FAIL and r_max > WHITE_R_FAIL:
        vw = FAIL
    elif p_adj < WHITE_P_WARN:
        vw = WARN
    else:
        vw = PASS
    checks.append(_check(name, "whiteness", vw, _f(p_adj, 6),
                         f"Ljung-Box over {lags} lags, Bonferroni p: fail if p < {WHITE_P_FAIL} "
                         f"and max |r| > {WHITE_R_FAIL}, warn if p < {WHITE_P_WARN}",
                         f"max |autocorrelation| {r_max:.2f} (band +-{band:.3f})"
                         + ("; time-correlated errors or mistuned noise" if vw != PASS else "")
                         + ("; GNSS errors correlated over minutes: see the gnss error model "
                            "section for what the log shows ([gnss] correlated_errors)"
                            if vw != PASS and name == "gnss_pos" else "")))
    am = abs(m_worst)
    vb = FAIL if am >= BIAS_FAIL_SIGMA else WARN if am >= BIAS_WARN_SIGMA else PASS
    checks.append(_check(name, "bias", vb, _f(m_worst),
                         f"mean whitened innovation with |z| > {BIAS_Z}: fail >= "
                         f"{BIAS_FAIL_SIGMA} sigma, warn >= {BIAS_WARN_SIGMA} sigma",
                         ", ".join(f"{c} {b['mean_sigma']} (z {b['z']})"
                                   for c, b in bias.items())))
    return out


def _zupt_rejections(rec: InnovationRecord, acc: np.ndarray) -> str:
    """What rejected ZUPTs say: their runs and the largest INS speed among them (the
    innovation), so that a user reads whether the INS missed a stop (a large speed at a rest's
    start: the IMU did not show the deceleration, e.g. a simulator's touchdown) or the detector
    took slow motion for rest."""
    rej = ~acc
    if not rej.any():
        return ""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], rej.astype(int), [0]])))
    runs = list(zip(edges[::2], edges[1::2]))
    speed = np.linalg.norm(np.where(rej[:, None], rec.innovation, 0.0), axis=1)
    worst = int(np.argmax(speed))
    return (f" in {len(runs)} run(s), the longest {max(b - a for a, b in runs)} updates; the INS"
            f" was at up to {speed[worst]:.2f} m/s where the vehicle stood (t={rec.time_s[worst]:.2f}"
            " s): it did not see a stop (an IMU without the deceleration) or the rest was slow"
            " motion")


def _outliers(rec: InnovationRecord, acc: np.ndarray) -> dict:
    idx = np.flatnonzero(~acc)
    sig = np.sqrt(np.abs(np.einsum("nii->ni", rec.innovation_cov[idx])))
    with np.errstate(divide="ignore", invalid="ignore"):
        norm = rec.innovation[idx] / sig
    listed = [{"time_s": _f(rec.time_s[i], 3), "nis": _f(rec.nis[i], 2),
               "innovation": _fl(rec.innovation[i]), "normalized": _fl(norm[k], 2)}
              for k, i in enumerate(idx[:MAX_LISTED])]
    return {"count": int(len(idx)), "listed": listed, "unit": rec.unit}


# ---- forward vs smoothed --------------------------------------------------------------------

def _on_times(sol: NavSolution, t: np.ndarray):
    """Solution states at times ``t`` (interpolated when the epochs differ)."""
    if len(sol.time_s) == len(t) and np.array_equal(sol.time_s, t):
        return sol.lla, sol.vel_ned, sol.euler, sol.pos_sigma_ned, sol.vel_sigma_ned, \
            sol.euler_sigma
    def lin(a):
        return np.column_stack([np.interp(t, sol.time_s, c) for c in a.T])
    eul = sol.euler.copy()
    eul[:, 2] = np.unwrap(eul[:, 2])
    lla = sol.lla.copy()
    lla[:, 1] = np.unwrap(lla[:, 1])
    e = lin(eul)
    e[:, 2] = wrap_angle(e[:, 2])
    return lin(lla), lin(sol.vel_ned), e, lin(sol.pos_sigma_ned), lin(sol.vel_sigma_ned), \
        lin(sol.euler_sigma)


def separation_series(result: RunResult) -> dict | None:
    """Forward minus smoothed per axis and normalized: time_s, and per group (position NED m,
    velocity NED m/s, attitude rad) ``diff``, ``sigma`` and ``normalized`` (N, 3) arrays.

    Normalization: in a linear-Gaussian model the smoother's correction x_f - x_s has the
    covariance P_f - P_s exactly (the smoothed error is orthogonal to the correction). The
    "combined sigma" sqrt(sigma_f^2 + sigma_s^2) would treat the two errors as independent,
    while they share all past data, and would hide real model errors. P_f - P_s goes to zero
    at the end of the run (where both are the same estimate) and is poorly known where the two
    sigmas are close, so its square root is floored at SEP_FLOOR * sigma_f.
    """
    if result.smoothed is None:
        return None
    f, t = result.forward, result.forward.time_s
    s = _on_times(result.smoothed, t)
    diffs = {"position": lla_difference_ned(f.lla, s[0]), "velocity": f.vel_ned - s[1],
             "attitude": wrap_angle(f.euler - s[2])}
    sig_f = {"position": f.pos_sigma_ned, "velocity": f.vel_sigma_ned, "attitude": f.euler_sigma}
    sig_s = {"position": s[3], "velocity": s[4], "attitude": s[5]}
    out = {"time_s": t}
    for g, d in diffs.items():
        sd = np.sqrt(np.maximum(sig_f[g] ** 2 - sig_s[g] ** 2, (SEP_FLOOR * sig_f[g]) ** 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            out[g] = {"diff": d, "sigma": sd, "normalized": d / sd,
                      "improvement": 1.0 - sig_s[g] / sig_f[g]}
    return out


def _spans(t: np.ndarray, flag: np.ndarray, values: np.ndarray) -> list[dict]:
    """Contiguous runs of ``flag`` as {start_s, end_s, max}."""
    if not flag.any():
        return []
    edges = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [{"start_s": _f(t[a], 3), "end_s": _f(t[b], 3), "max": _f(np.max(values[a:b + 1]), 2)}
            for a, b in zip(starts[:MAX_LISTED], ends[:MAX_LISTED])]


def forward_vs_smoothed(result: RunResult) -> dict | None:
    ser = separation_series(result)
    if ser is None:
        return None
    t = ser["time_s"]
    axes = {"position": ["north", "east", "down"], "velocity": ["north", "east", "down"],
            "attitude": ["roll", "pitch", "yaw"]}
    out, checks = {"checks": []}, []
    thr = (f"|forward - smoothed| / sqrt(max(sigma_f^2 - sigma_s^2, ({SEP_FLOOR} sigma_f)^2)): "
           f"per axis; fail if max > {SEP_MAX_FAIL} or > {SEP_FRAC3_FAIL:.0%} of samples beyond 3, "
           f"warn if max > {SEP_MAX_WARN} or > {SEP_FRAC3_WARN:.0%} beyond 3")
    for g, names in axes.items():
        z = np.abs(ser[g]["normalized"])
        z = np.where(np.isfinite(z), z, 0.0)
        zmax = np.max(z, axis=1)
        frac3 = float(np.mean(z > 3.0))  # over all axis samples: 0.27% expected
        mx = float(np.max(zmax)) if len(zmax) else 0.0
        imp = ser[g]["improvement"]
        out[g] = {"max_normalized": _f(mx, 2), "fraction_beyond_3": _f(frac3),
                  "rms_normalized": dict(zip(names, _fl(np.sqrt(np.mean(z**2, axis=0)), 3))),
                  "sigma_reduction_mean": dict(zip(names, _fl(np.nanmean(imp, axis=0), 3))),
                  "large_separations": _spans(t, zmax > SEP_MAX_WARN, zmax)}
        if g == "attitude":
            out[g]["unit"] = "rad"
        v = FAIL if (mx > SEP_MAX_FAIL or frac3 > SEP_FRAC3_FAIL) else \
            WARN if (mx > SEP_MAX_WARN or frac3 > SEP_FRAC3_WARN) else PASS
        spans = out[g]["large_separations"]
        detail = (f"{len(spans)} span(s) beyond {SEP_MAX_WARN}: first at "
                  f"{spans[0]['start_s']}-{spans[0]['end_s']} s (model error?)" if spans else
                  "no large separations")
        checks.append(_check("forward vs smoothed", g, v, _f(mx, 2), thr, detail))
    out["checks"] = checks
    return out


# ---- against another trajectory -------------------------------------------------------------

def reference_differences(sol: NavSolution, ref: Trajectory) -> dict | None:
    """Solution minus ``ref`` at the solution epochs inside the reference's span (no
    extrapolation, nor interpolation across reference gaps longer than 1 s or 5 median
    intervals): time_s and (N, 3) ``position`` NED m, ``velocity`` NED m/s, ``attitude`` rad
    (yaw wrapped), each None when the reference lacks it; ``pos_sigma`` etc. ours."""
    rt = np.asarray(ref.time_s, dtype=float)
    if len(rt) < 2:
        return None
    t = sol.time_s
    inside = (t >= rt[0]) & (t <= rt[-1])
    max_gap = max(1.0, 5.0 * float(np.median(np.diff(rt))))
    j = np.clip(np.searchsorted(rt, t), 1, len(rt) - 1)
    inside &= (rt[j] - rt[j - 1]) <= max_gap
    if not inside.any():
        return None
    t = t[inside]

    def lin(a, unwrap_cols=()):
        # each column over its own finite samples: sources often lack a component (e.g. a
        # simulator truth without altitude); a column with none stays NaN
        cols = []
        for c, col in enumerate(np.asarray(a, dtype=float).T):
            ok = np.isfinite(col)
            if not ok.any():
                cols.append(np.full(len(t), np.nan))
                continue
            v = np.unwrap(col[ok]) if c in unwrap_cols else col[ok]
            cols.append(np.interp(t, rt[ok], v))
        return np.column_stack(cols)

    out = {"time_s": t, "mask": inside, "position": None, "velocity": None, "attitude": None,
           "pos_sigma": sol.pos_sigma_ned[inside], "vel_sigma": sol.vel_sigma_ned[inside],
           "att_sigma": sol.euler_sigma[inside]}
    if ref.lla is not None:
        ref_lla = lin(ref.lla, (1,))
        no_alt = ~np.isfinite(ref_lla[:, 2])
        ref_lla[no_alt, 2] = sol.lla[inside][no_alt, 2]  # horizontal difference still valid
        out["position"] = lla_difference_ned(sol.lla[inside], ref_lla)
        out["position"][no_alt, 2] = np.nan
    if ref.vel_ned is not None:
        out["velocity"] = sol.vel_ned[inside] - lin(ref.vel_ned)
    if ref.euler is not None:
        out["attitude"] = wrap_angle(sol.euler[inside] - lin(ref.euler, (0, 1, 2)))
    return out


def _nan_rms(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def _stats(d: np.ndarray, names) -> dict:
    """Mean, RMS and max |.| per column over its finite values (None when there are none)."""
    out = {}
    for n, c in zip(names, d.T):
        c = c[np.isfinite(c)]
        out[n] = ({"mean": _f(np.mean(c)), "rms": _f(_nan_rms(c)),
                   "max_abs": _f(np.max(np.abs(c)))} if len(c) else
                  {"mean": None, "rms": None, "max_abs": None})
    return out


def _beyond_3_sigma(err: np.ndarray, sigma: np.ndarray) -> float:
    """Fraction of epochs, among those with all components known, with any |err| > 3 sigma."""
    ok = np.all(np.isfinite(err), axis=1)
    if not ok.any():
        return float("nan")
    return float(np.mean(np.any(np.abs(err[ok]) > 3 * sigma[ok], axis=1)))


def compare_trajectory(sol: NavSolution, ref: Trajectory, kind: str = "reference") -> dict:
    """Statistics of our solution minus another trajectory; ``kind`` "reference" (onboard
    estimator: verdicts on RMS differences) or "truth" (verdicts on errors beyond 3 sigma).
    Components the other trajectory lacks (NaN) are left out of the statistics and checks."""
    section = f"vs {'onboard ' + ref.name if kind == 'reference' else 'truth'}"
    dd = reference_differences(sol, ref)
    if dd is None:
        return {"name": ref.name, "overlap_s": 0.0,
                "checks": [_check(section, "overlap", WARN, 0.0, "time overlap > 0",
                                  "no time overlap with the solution")]}
    t = dd["time_s"]
    out = {"name": ref.name, "solution": sol.label, "overlap_s": _f(t[-1] - t[0], 2),
           "epochs": int(len(t))}
    checks = []
    ned = ["north", "east", "down"]

    def rms_check(name, values, limit_key, unit, detail=""):
        value = _nan_rms(values)
        if kind != "reference" or not math.isfinite(value):
            return
        lo, hi = REFERENCE_LIMITS[limit_key]
        checks.append(_check(section, name, _upto(value, lo, hi), _f(value, 3),
                             f"RMS {unit}: pass <= {lo}, warn <= {hi}", detail))

    def sigma_check(name, err, sigma, what):
        frac = _beyond_3_sigma(err, sigma)
        if kind != "truth" or not math.isfinite(frac):
            return
        checks.append(_check(section, name, _upto(frac, TRUTH_FRAC3_PASS, TRUTH_FRAC3_WARN),
                             _f(frac), f"fraction of epochs with {what} beyond 3 sigma: pass <= "
                             f"{TRUTH_FRAC3_PASS}, warn <= {TRUTH_FRAC3_WARN}"))

    if dd["position"] is not None:
        p = dd["position"]
        out["position_m"] = _stats(p, ned)
        h = np.hypot(p[:, 0], p[:, 1])
        out["horizontal_m"] = _stats(h[:, None], ["error"])["error"]
        rms_check("horizontal position", h, "horizontal_m", "m",
                  f"max {out['horizontal_m']['max_abs']} m")
        rms_check("vertical position", p[:, 2], "vertical_m", "m",
                  f"mean {out['position_m']['down']['mean']} m (down)")
        known = [i for i in range(3) if np.isfinite(p[:, i]).any()]
        sigma_check("position error vs sigma", p[:, known], dd["pos_sigma"][:, known],
                    "a position axis")
    if dd["velocity"] is not None:
        v = dd["velocity"]
        out["velocity_m_s"] = _stats(v, ned)
        hs = np.hypot(v[:, 0], v[:, 1])
        out["horizontal_speed_m_s"] = _stats(hs[:, None], ["error"])["error"]
        rms_check("horizontal velocity", hs, "horizontal_speed_m_s", "m/s")
        sigma_check("velocity error vs sigma", v, dd["vel_sigma"], "a velocity axis")
    if dd["attitude"] is not None:
        a = np.degrees(dd["attitude"])
        out["attitude_deg"] = _stats(a, ["roll", "pitch", "yaw"])
        rms_check("roll/pitch", np.linalg.norm(a[:, :2], axis=1), "roll_pitch_deg", "deg")
        rms_check("yaw", a[:, 2], "yaw_deg", "deg",
                  f"mean {out['attitude_deg']['yaw']['mean']} deg")
        sigma_check("attitude error vs sigma", dd["attitude"], dd["att_sigma"], "an angle")
    out["checks"] = checks
    return out


# ---- GNSS outages ---------------------------------------------------------------------------

def gnss_records(result: RunResult) -> list[InnovationRecord]:
    return [r for n, r in result.innovations.items()
            if "gnss" in n.lower() or "gps" in n.lower()]


def gnss_outages(result: RunResult) -> dict:
    """Gaps between applied GNSS updates longer than OUTAGE_FACTOR median intervals, with the
    forward filter's horizontal position sigma at the start of the gap and its peak inside."""
    recs = gnss_records(result)
    section = "GNSS outages"
    times = np.unique(np.concatenate([r.time_s[np.asarray(r.accepted, bool)] for r in recs])) \
        if recs else np.array([])
    if len(times) < 3:
        return {"available": False, "outages": [], "checks": [
            _check(section, "GNSS updates", WARN, int(len(times)), "at least 3 GNSS updates",
                   "no GNSS measurements found among the innovations")]}
    dt = np.diff(times)
    med = float(np.median(dt))
    limit = OUTAGE_FACTOR * med
    f = result.forward
    sig_h = np.hypot(f.pos_sigma_ned[:, 0], f.pos_sigma_ned[:, 1])
    outages = []
    for i in np.flatnonzero(dt > limit):
        a, b = times[i], times[i + 1]
        inside = (f.time_s >= a) & (f.time_s < b)
        s_start = float(np.interp(a, f.time_s, sig_h))
        s_peak = float(np.max(sig_h[inside])) if inside.any() else s_start
        outages.append({"start_s": _f(a, 3), "end_s": _f(b, 3), "length_s": _f(b - a, 3),
                        "sigma_h_start_m": _f(s_start, 3), "sigma_h_peak_m": _f(s_peak, 3),
                        "sigma_h_growth_m": _f(s_peak - s_start, 3)})
    out = {"available": True, "measurements": [r.name for r in recs],
           "median_interval_s": _f(med, 4), "gap_limit_s": _f(limit, 4),
           "first_update_s": _f(times[0] - f.time_s[0], 3) if len(f) else None,
           "after_last_update_s": _f(f.time_s[-1] - times[-1], 3) if len(f) else None,
           "outages": outages[:MAX_LISTED], "count": len(outages),
           "total_s": _f(sum(o["length_s"] for o in outages), 3)}
    thr = (f"gap > {OUTAGE_FACTOR} x median interval ({limit:.3g} s): warn for any outage, "
           f"fail if horizontal sigma exceeds {OUTAGE_SIGMA_FAIL_M} m inside one")
    if not outages:
        out["checks"] = [_check(section, "outages", PASS, 0, thr, "no outages")]
        return out
    peak = max(o["sigma_h_peak_m"] or 0.0 for o in outages)
    longest = max(outages, key=lambda o: o["length_s"])
    v = FAIL if peak > OUTAGE_SIGMA_FAIL_M else WARN
    out["checks"] = [_check(section, "outages", v, len(outages), thr,
                            f"longest {longest['length_s']} s at {longest['start_s']} s; "
                            f"peak horizontal sigma {peak:.2f} m")]
    drift = (result.stats or {}).get("outage_drift")
    if drift:
        out["simulated"] = drift
        out["checks"].append(_drift_check(section, drift))
    return out


def _drift_check(section: str, drift: list[dict]) -> dict:
    """Outages withheld on purpose (``--gnss-outage``): is the forward filter's horizontal error
    at the end of each inside DRIFT_SIGMA_WARN of its predicted sigma there?"""
    ratios = [r["forward"]["horizontal_end_m"] / max(r["forward"]["sigma_h_end_m"], 1e-9)
              for r in drift if r.get("samples") and "forward" in r]
    thr = f"forward horizontal error at each outage's end < {DRIFT_SIGMA_WARN} x its sigma"
    if not ratios:
        return _check(section, "simulated outage drift", WARN, None, thr,
                      "no reference samples inside the withheld windows")
    worst_ratio = max(ratios)
    worst_row = drift[int(np.argmax(ratios))]
    detail = (f"{len(ratios)} outages vs {worst_row['reference']}; worst at "
              f"{worst_row['start_s']:.0f} s: {worst_row['forward']['horizontal_end_m']:.2f} m "
              f"for a sigma of {worst_row['forward']['sigma_h_end_m']:.2f} m")
    return _check(section, "simulated outage drift", PASS if worst_ratio < DRIFT_SIGMA_WARN
                  else WARN, _f(worst_ratio, 2), thr, detail)


# ---- the identified noise model --------------------------------------------------------------

#: per-axis white noise at rest differing by more than this factor is reported (warn)
ANISOTROPY_WARN = 3.0


def noise_model(stats: dict, consistency_by_name: dict) -> dict | None:
    """The noise model ``solve`` identified (``stats["noise_model"]``, see
    :mod:`insproc.estimation.tuning`) with its checks; None when it was not identified."""
    from .estimation.tuning import uncertainty_text

    nm = (stats or {}).get("noise_model")
    if not nm:
        return None
    out = dict(nm)
    checks = []
    gain = float(nm.get("loglik_gain", 0.0))
    unid = [k for k, v in nm.get("parameters", {}).items() if not v.get("identified")]
    checks.append(_check(
        "noise model", "identification", PASS if not nm.get("failed_evaluations") else WARN,
        _f(gain, 1), "innovation log-likelihood gain over the starting model (>= 0 by "
        "construction); warn if candidate passes failed",
        f"{nm.get('evaluations')} passes, {nm.get('updates')} updates; "
        + ", ".join(f"{k} {v['value']:.3g}{uncertainty_text(v)}"
                    for k, v in nm.get("parameters", {}).items())
        + (f"; the log cannot show {', '.join(unid)}: kept at the start unless a "
           "likelihood-ratio test took the move" if unid else "")))
    sf = nm.get("scale_factors")
    if sf:  # (see insproc.estimation.scale_factor_id)
        checks.append(_check(
            "noise model", "scale factors", PASS, int(bool(sf.get("kept"))),
            "1: the IMU scale-factor states are estimated (the motion shows them and the "
            "likelihood-ratio test took them); 0: not estimated", sf.get("note", "")))
    st = nm.get("self_test")
    if st:
        # a kept preset is the safe outcome, not a fault of the log
        checks.append(_check(
            "noise model", "self-test", PASS, int(bool(st.get("accepted"))),
            "1: the identified model predicts GNSS withheld over windows better than the "
            "preset and is used; 0: the preset is kept", st.get("verdict", "")))
    axes = nm.get("rest_per_axis") or {}
    factors = nm.get("axis_factors") or {}
    for key, values in axes.items():
        v = np.asarray(values, float)
        if len(v) == 3 and np.all(v > 0):
            ratio = float(v.max() / v.min())
            # the filter takes the rest period's per-axis shape (tuning.axis_factors)
            used = factors.get("source", {}).get("_".join(key.split("_")[:2])) == "rest period"
            checks.append(_check(
                "noise model", f"{key.split('_')[0]} noise per axis at rest",
                WARN if ratio > ANISOTROPY_WARN and not used else PASS, _f(ratio, 2),
                f"max/min axis: warn above {ANISOTROPY_WARN} unless the filter uses them",
                "x/y/z " + "/".join(f"{x:.3g}" for x in v)
                + (": the filter uses these per-axis values (level identified)" if used else
                   ": the filter uses one value per triad (the identified one)"
                   if ratio > ANISOTROPY_WARN else "")))
    failing = [f"{n} {c['name']}" for n, cons in consistency_by_name.items()
               if n.startswith("gnss") for c in cons["checks"]
               if c["verdict"] == FAIL and c["name"] in ("NIS mean", "NIS over time", "whiteness")]
    if failing:
        checks.append(_check(
            "noise model", "what remains", WARN, len(failing),
            "GNSS NIS or whiteness failing with the identified noise model",
            f"{', '.join(failing)} fail although the noise model was fitted to this log: the "
            "remaining misfit is the receiver's (errors correlated in time, multipath "
            "episodes), not the tuning; [gnss] correlated_errors = true models the slow part"))
    out["checks"] = checks
    return out


# ---- the identified GNSS error model and rest noise -----------------------------------------

#: GNSS position checks that say the receiver's error model does not fit
_GNSS_MODEL_CHECKS = ("NIS mean", "NIS 95% band", "NIS over time", "whiteness")
#: share of the burst updates inside receiver episodes (satellite/HDOP changes) above which
#: what remains is said to be the receiver's
RECEIVER_SHARE = 0.5


def gnss_error_section(stats: dict, consistency_by_name: dict) -> dict | None:
    """The GNSS error model ``solve`` identified (``stats["gnss_error_model"]``, see
    :mod:`insproc.estimation.gnss_error_model`), the ZUPT/ZARU noise from the rest periods, and
    what remains in the GNSS position innovations; None when neither was identified."""
    from .estimation.gnss_error_model import format_report, significance_text

    gm = (stats or {}).get("gnss_error_model")
    rest = ((stats or {}).get("aiding") or {}).get("rest_noise") or {}
    if not gm and not rest:
        return None
    sec = "gnss error model"
    checks = []
    out = {"model": gm, "rest_noise": rest, "checks": checks}
    if gm:
        if gm.get("identified"):
            checks.append(_check(sec, "identification", PASS, _f(gm["correlation_time_s"], 1),
                                 "white and correlated shares with their correlation time "
                                 "identified (jackknife uncertainties)",
                                 " ".join(format_report(gm)[0:1]) + "; " + significance_text(gm)
                                 + f"; correlated-error states {gm.get('applied', 'off')}"))
        else:
            checks.append(_check(sec, "identification", WARN, None,
                                 "white and correlated shares identified",
                                 f"not identified: {gm.get('note')}; the filter treats the "
                                 "receiver's errors as white"))
        pos = consistency_by_name.get("gnss_pos") or {}
        bad = [c for c in pos.get("checks", []) if c["name"] in _GNSS_MODEL_CHECKS
               and c["verdict"] == FAIL]
        ep = gm.get("receiver_episodes") or {}
        if not bad:
            checks.append(_check(sec, "what remains", PASS, 0, "GNSS position NIS and whiteness "
                                 "with the identified error model",
                                 "the receiver's errors are described by the model"))
        else:
            names = ", ".join(f"{c['name']} {c['verdict']}" for c in bad)
            share = (ep.get("burst_updates_with_receiver_events", 0)
                     / max(ep.get("burst_updates", 0), 1))
            listed = [e for e in ep.get("listed", []) if e["receiver_events"]][:5]
            when = "; ".join(f"{e['start_s']:.0f}-{e['end_s']:.0f} s ({', '.join(e['receiver_events'])})"
                             for e in listed)
            if gm.get("white_at_bound"):
                detail = (f"{names}: what remains is the receiver, not the tuning: it smooths "
                          "its positions (no fix-to-fix noise left, errors correlated at every "
                          f"lag up to {gm['max_lag_s']:.0f} s), so no white-noise measurement "
                          "model fits its fixes; the NIS and whiteness of its positions say "
                          "that, not that the INS is mistuned")
            elif ep.get("burst_updates") and share >= RECEIVER_SHARE:
                detail = (f"{names}: what remains is the receiver, not the tuning: "
                          f"{ep['episodes_with_receiver_events']} of {ep['episodes']} innovation "
                          f"bursts ({share:.0%} of their updates) coincide with satellite count "
                          f"or HDOP changes (multipath / constellation episodes): {when}")
            elif ep.get("burst_updates"):
                detail = (f"{names}: {ep['episodes']} innovation bursts "
                          f"({ep['burst_fraction']:.1%} of the updates), "
                          + ("few of them at satellite/HDOP changes" if ep.get("has_quality_fields")
                             else "the log has no satellite count or HDOP to attribute them")
                          + ": the receiver's errors beyond the white + Gauss-Markov model "
                          "(or the INS model) remain")
            else:
                detail = (f"{names} without innovation bursts: the receiver's reported sigmas "
                          "or its error spectrum differ from the model over the whole log")
            checks.append(_check(sec, "what remains", WARN, len(bad),
                                 "GNSS position NIS and whiteness with the identified error model",
                                 detail))
    for key, r in rest.items():
        if not r.get("identified"):
            continue
        sig = "/".join(f"{x:.3g}" for x in r["sigma"])
        scat = "/".join(f"{x:.3g}" for x in r["scatter"])
        conf = "/".join(f"{x:.3g}" for x in r["configured_sigma"])
        if r.get("raised"):
            checks.append(_check(sec, f"{key} noise at rest", PASS, _f(max(r["sigma"]), 6),
                                 "scatter during rest within the configured sigma, or the "
                                 "sensor's own noise",
                                 f"scatter {scat} {r['unit']} exceeds the configured {conf}: the "
                                 f"gyro at rest is noisier than its model; sigma {sig} used"))
        elif r.get("above_configured"):
            checks.append(_check(sec, f"{key} noise at rest", WARN, _f(max(r["scatter"]), 6),
                                 "scatter during rest within the configured sigma",
                                 f"scatter {scat} {r['unit']} exceeds the configured {conf}: kept "
                                 "the configured sigma; is the vehicle really at rest there "
                                 "(engine, wind, slow creep)?"))
        else:
            checks.append(_check(sec, f"{key} noise at rest", PASS, _f(max(r["sigma"]), 6),
                                 "scatter during rest within the configured sigma",
                                 f"scatter {scat} {r['unit']}: sigma {sig} used (configured "
                                 f"{conf}, floor {r['floor']:g})"))
        checks[-1]["unit"] = r["unit"]
    for c in checks:
        c.setdefault("unit", "s" if c["name"] == "identification" else "checks")
    return out


# ---- what remains: the receiver or the tuning ------------------------------------------------

#: the sources whose misfit may be the receiver's (the sensors outside the IMU), and the
#: source each one is checked against: a wrong IMU model shows in both, a receiver's
#: correlated or mis-stated errors in one
RECEIVER_SOURCES = {"gnss_pos": "gnss_vel", "gnss_vel": "gnss_pos", "baro": "gnss_pos"}
#: the checks that say a source's error model does not fit
_MISFIT_CHECKS = ("NIS mean", "NIS over time", "whiteness")
#: fix-to-fix scatter over the predicted sigma outside which the reported sigma is said to
#: overstate (below) or understate (above) the receiver's scatter
SCATTER_RATIO_BAND = (0.5, 2.0)
#: innovations correlated over at least this many updates are the receiver's errors
#: correlated in time (an INS mistuning corrected at every fix leaves a few updates)
MIN_CORRELATED_UPDATES = 5
#: ... and over at least this long (s) for a sigma that overstates the fix-to-fix scatter to
#: be said to hold slow errors (a noise-free simulator's fixes leave the INS's own, shorter
#: correlation)
MIN_CORRELATED_S = 3.0
#: a burst: this many updates whose mean NIS exceeds its BURST_P chi-square point
BURST_UPDATES, BURST_P = 10, 0.999


def _misfit(cons: dict) -> list[str]:
    return [c["name"] for c in cons.get("checks", []) if c["name"] in _MISFIT_CHECKS
            and c["verdict"] == FAIL]


def innovation_correlation_time(rec: InnovationRecord, acc: np.ndarray) -> tuple[float, int]:
    """(s, updates): the lag at which the whitened innovations' autocorrelation (mean over the
    components) first falls below 1/e, up to a quarter of the record (then that, a lower
    bound)."""
    e = whiten(rec, acc)
    n = len(e)
    max_lag = max(1, min(n // 4, 500))
    r = np.mean([autocorrelation(e[:, i], max_lag) for i in range(e.shape[1])], axis=0)
    below = np.flatnonzero(r < math.exp(-1.0))
    lag = int(below[0]) + 1 if len(below) else max_lag
    dt = float(np.median(np.diff(rec.time_s[acc]))) if n > 1 else 0.0
    return lag * dt, lag


def innovation_scatter_ratio(rec: InnovationRecord, acc: np.ndarray) -> float:
    """Fix-to-fix scatter of the innovations (robust, 1.4826 median |difference| / sqrt 2,
    successive accepted updates) over their predicted sigma (median sqrt of the diagonal of
    S), the median over the components: about 1 when the measurement's sigma describes its
    white noise; a slow error (correlated, a bias) cancels in the differences."""
    nu = rec.innovation[acc]
    sig = np.sqrt(np.abs(np.einsum("nii->ni", rec.innovation_cov[acc])))
    if len(nu) < 3:
        return float("nan")
    d = np.abs(np.diff(nu, axis=0))
    scatter = 1.4826 * np.nanmedian(d, axis=0) / math.sqrt(2.0)
    return float(np.nanmedian(scatter / np.nanmedian(sig, axis=0)))


def innovation_bursts(rec: InnovationRecord, acc: np.ndarray, t_ref: float) -> list[str]:
    """The longest runs (at most three) over which the mean NIS of BURST_UPDATES accepted
    updates exceeds its BURST_P chi-square point, as "a-b s" after ``t_ref``."""
    nis = np.asarray(rec.nis, float)[acc]
    t = rec.time_s[acc]
    if len(nis) < 3 * BURST_UPDATES:
        return []
    mean = np.convolve(np.where(np.isfinite(nis), nis, 0.0), np.ones(BURST_UPDATES)
                       / BURST_UPDATES, mode="same")
    hot = mean > chi2.ppf(BURST_P, BURST_UPDATES * rec.dim) / BURST_UPDATES
    edges = np.flatnonzero(np.diff(np.concatenate([[0], hot.astype(int), [0]])))
    runs = sorted(zip(edges[::2], edges[1::2]), key=lambda ab: ab[0] - ab[1])[:3]
    return [f"{t[a] - t_ref:.0f}-{t[b - 1] - t_ref:.0f} s" for a, b in sorted(runs)]


def _source_label(name: str) -> str:
    return {"gnss_pos": "GNSS position", "gnss_vel": "GNSS velocity",
            "baro": "baro"}.get(name, name)


def receiver_or_tuning(result: RunResult, consistency_by_name: dict) -> dict | None:
    """For each receiver source (GNSS position and velocity, baro) whose NIS or whiteness
    fails, one plain line on what remains: the receiver (its reported sigma overstates or
    understates its fix-to-fix scatter; its errors are correlated over about N s while the
    source it is checked against is consistent, with the bursts listed) or the tuning (the
    source and the one it is checked against misfit the same way: the INS's model is what
    disagrees with both). None when no receiver source fails."""
    gm = (result.stats or {}).get("gnss_error_model") or {}
    t_ref = float(result.best.time_s[0]) if len(result.best) else 0.0
    checks, lines = [], {}
    for name, other in RECEIVER_SOURCES.items():
        cons = consistency_by_name.get(name)
        rec = result.innovations.get(name)
        if not cons or rec is None or not _misfit(cons) or "nis" not in cons:
            continue
        acc = np.asarray(rec.accepted, bool)
        ratio = float(cons["nis"]["ratio"])
        tau, lag = innovation_correlation_time(rec, acc)
        q = innovation_scatter_ratio(rec, acc)
        oc = consistency_by_name.get(other) or {}
        o_ratio = (oc.get("nis") or {}).get("ratio")
        other_fine = bool(oc) and "nis" in oc and not _misfit(oc)
        label, unit = _source_label(name), rec.unit
        who = "sensor" if name == "baro" else "receiver"
        sig = float(np.nanmedian(np.sqrt(np.abs(np.einsum("nii->ni", rec.innovation_cov[acc])))))
        bursts = innovation_bursts(rec, acc, t_ref)
        where = f" (bursts at {', '.join(bursts)})" if bursts else ""
        ep = gm.get("receiver_episodes") or {}
        events = "; ".join(
            f"{e['start_s'] - t_ref:.0f}-{e['end_s'] - t_ref:.0f} s ({', '.join(e['receiver_events'])})"
            for e in [e for e in ep.get("listed", []) if e["receiver_events"]][:3]) if (
            ep.get("burst_updates_with_receiver_events", 0)
            >= RECEIVER_SHARE * max(ep.get("burst_updates", 0), 1)) else ""
        if name == "gnss_pos" and gm.get("white_at_bound"):
            cause, text = "receiver", (
                f"{label}: the receiver smooths its fixes (no fix-to-fix noise left, errors "
                f"correlated over ~{tau:.0f} s){where}; not a tuning problem")
        elif name == "gnss_pos" and events:
            cause, text = "receiver", (
                f"{label}: the receiver's errors come in episodes at satellite or HDOP changes "
                f"(multipath / constellation: {events}), correlated over ~{tau:.0f} s; not a "
                "tuning problem")
        elif q < SCATTER_RATIO_BAND[0]:
            scatter = (f"sigma overstates its scatter fix to fix ({q * sig:.3g} {unit} "
                       f"against the {sig:.3g} the filter expects)")
            cause, text = "receiver", (
                f"{label}: the {who}'s errors are correlated over ~{tau:.0f} s{where} and its "
                f"{scatter}: its sigma holds slow errors the filter takes as white; not a "
                "tuning problem" + ("; [gnss] correlated_errors = true models the slow part"
                                    if name == "gnss_pos" else "")
                if lag >= MIN_CORRELATED_UPDATES and tau >= MIN_CORRELATED_S else
                f"{label}: the {who}'s {scatter}; not a tuning problem (a scale on its sigma "
                "fits it)" if ratio < 1.0 else
                f"{label}: the {who}'s errors are correlated over ~{tau:.0f} s{where}: its "
                f"readings scatter {q * sig:.3g} {unit} fix to fix, yet its innovations exceed "
                f"the {sig:.3g} the filter expects (NIS {ratio:.2g} of the dimension): slow "
                "errors (drift, multipath) the filter takes as white; not a tuning problem")
        elif q > SCATTER_RATIO_BAND[1]:
            cause, text = "receiver", (
                f"{label}: the {who}'s sigma understates its scatter fix to fix "
                f"({q * sig:.3g} {unit} against the {sig:.3g} the filter expects); not a "
                "tuning problem (a scale on its sigma fits it)")
        elif lag >= MIN_CORRELATED_UPDATES and other_fine:
            cause, text = "receiver", (
                f"{label}: the {who}'s errors are correlated over ~{tau:.0f} s"
                + (f" (multipath episodes at {', '.join(bursts)})" if bursts else "")
                + f" while {_source_label(other)} is consistent; not a tuning problem"
                + ("; [gnss] correlated_errors = true models the slow part"
                   if name == "gnss_pos" else ""))
        elif oc and _misfit(oc):
            way = ("larger than predicted" if ratio > 1 and (o_ratio or 0) > 1 else
                   "smaller than predicted" if ratio < 1 and (o_ratio or 2) < 1 else
                   "inconsistent")
            cause, text = "tuning", (
                f"{label}: its fixes scatter as its sigma says ({q:.2g} of it fix to fix), yet "
                f"its innovations and {_source_label(other)}'s are both {way} (NIS {ratio:.2g} "
                f"and {o_ratio:.2g} of the dimension): the INS's model (IMU noise, biases) is "
                "what disagrees with both: a tuning problem (the default --tune on, or a preset "
                "that matches the IMU)")
        else:
            cause, text = "unclear", (
                f"{label}: NIS {ratio:.2g} of the dimension, errors correlated over ~{tau:.0f} "
                f"s, fix-to-fix scatter {q:.2g} of the predicted sigma{where}: neither the "
                "receiver's signature alone nor the tuning's")
        lines[name] = {"cause": cause, "correlation_time_s": _f(tau, 2),
                       "correlated_updates": lag, "scatter_over_sigma": _f(q, 3),
                       "nis_ratio": _f(ratio), "bursts": bursts, "text": text}
        checks.append(_check(name, "what remains", WARN, cause,
                             "the receiver (correlated or mis-stated errors) or the tuning (the "
                             "INS model disagrees with every source)", text))
    if not checks:
        return None
    for c in checks:
        c["unit"] = "cause"
    return {"sources": lines, "checks": checks}


# ---- all together ---------------------------------------------------------------------------

#: unit of each check's value, by check name (reference RMS checks name theirs in the threshold)
CHECK_UNITS = {
    "position": "s to settle", "velocity": "s to settle", "attitude": "s to settle",
    "heading": "x initial sigma", "accel bias": "x initial sigma", "gyro bias": "x initial sigma",
    "mounting roll": "deg 1-sigma", "mounting pitch": "deg 1-sigma", "mounting yaw": "deg 1-sigma",
    "gated outliers": "fraction rejected", "data": "updates", "NIS mean": "x dim",
    "NIS 95% band": "fraction outside", "NIS over time": "fraction of windows",
    "whiteness": "p-value", "bias": "sigma", "overlap": "s", "GNSS updates": "updates",
    "outages": "outages", "simulated outage drift": "x sigma",
    "horizontal position": "m RMS", "vertical position": "m RMS",
    "horizontal velocity": "m/s RMS", "roll/pitch": "deg RMS", "yaw": "deg RMS",
    "position error vs sigma": "fraction beyond 3 sigma",
    "velocity error vs sigma": "fraction beyond 3 sigma",
    "attitude error vs sigma": "fraction beyond 3 sigma",
}


#: unit of the noise-model section's check values (its "identification" is not the GNSS
#: error model's, whose value is a correlation time)
NOISE_MODEL_UNITS = {"identification": "log-likelihood gain",
                     "self-test": "1 = identified model used", "what remains": "checks",
                     "scale factors": "1 = scale-factor states estimated"}


def check_unit(check: dict) -> str:
    """Unit of a check's value (forward vs smoothed: in sigmas of the smoother correction;
    estimated GNSS states: final over prior sigma)."""
    if check["section"] == "forward vs smoothed":
        return "sigma"
    if check["section"] == "observability" and check["name"] not in CHECK_UNITS:
        return "x prior sigma"
    if check["section"] == "noise model":
        if check["name"].endswith("per axis at rest"):
            return "max/min axis"
        return NOISE_MODEL_UNITS.get(check["name"], "")
    return CHECK_UNITS.get(check["name"], "")


def accuracy_headline(d: dict) -> dict | None:
    """RMS position difference (m) against the truth when the log has one, else against the
    onboard estimator: the first thing a reader of the report wants to know."""
    for key, what in (("truth", "truth"), ("reference", "the onboard estimator")):
        r = d.get(key)
        if r and r.get("epochs") and "horizontal_m" in r:
            down = (r.get("position_m") or {}).get("down") or {}
            return {"against": key, "name": r["name"], "overlap_s": r["overlap_s"],
                    "horizontal_rms_m": r["horizontal_m"]["rms"],
                    "vertical_rms_m": down.get("rms"),
                    "text": f"accuracy vs {what} ({r['name']}, {r['overlap_s']} s): "
                            f"horizontal RMS {r['horizontal_m']['rms']} m, vertical RMS "
                            f"{down.get('rms')} m"}
    return None


def diagnose(result: RunResult, reference: Trajectory | None = None,
             truth: Trajectory | None = None, log_name: str | None = None) -> dict:
    """Every check on one run, JSON-ready. ``reference``: the onboard estimator; ``truth``:
    simulator truth; ``log_name``: the input log, for the title. The top-level ``checks`` list
    holds every verdict, failures first, ``verdict`` the worst; ``headline`` the accuracy."""
    best = result.best
    d: dict = {
        "log": log_name,
        "solution": {"smoothed": result.smoothed is not None, "epochs": len(best),
                     "start_s": _f(best.time_s[0], 3) if len(best) else None,
                     "end_s": _f(best.time_s[-1], 3) if len(best) else None},
        "convergence": convergence(result.forward, result.stats),
        "consistency": {n: consistency(r) for n, r in result.innovations.items()},
        "forward_vs_smoothed": forward_vs_smoothed(result),
        "reference": compare_trajectory(best, reference) if reference is not None else None,
        "truth": compare_trajectory(best, truth, "truth") if truth is not None else None,
        "gnss_outages": gnss_outages(result),
        "installation": (result.stats or {}).get("installation"),
        "warnings": list(result.warnings),
    }
    d["noise_model"] = noise_model(result.stats, d["consistency"])
    d["gnss_error_model"] = gnss_error_section(result.stats, d["consistency"])
    d["what_remains"] = receiver_or_tuning(result, d["consistency"])
    checks = list(d["convergence"]["checks"])
    for c in d["consistency"].values():
        checks += c["checks"]
    for key in ("forward_vs_smoothed", "gnss_outages", "reference", "truth", "noise_model",
                "gnss_error_model", "what_remains"):
        if d[key] is not None:
            checks += d[key]["checks"]
    for c in checks:
        c.setdefault("unit", check_unit(c))
    checks.sort(key=lambda c: -_RANK[c["verdict"]])  # stable: failures, warnings, passes
    d["checks"] = checks
    d["headline"] = accuracy_headline(d)
    d["verdict"] = worst(c["verdict"] for c in checks)
    d["counts"] = {v: sum(c["verdict"] == v for c in checks) for v in (PASS, WARN, FAIL)}
    return d


def format_diagnosis(d: dict) -> str:
    """A readable terminal report of :func:`diagnose`'s output."""
    lines = []
    s = d["solution"]
    lines.append(f"insproc diagnose{': ' + d['log'] if d.get('log') else ''}: {s['epochs']} "
                 f"epochs, {s['start_s']} - {s['end_s']} s, "
                 f"{'smoothed' if s['smoothed'] else 'forward only'}")
    if d.get("headline"):
        lines.append(d["headline"]["text"])
    c = d["counts"]
    lines.append(f"overall: {d['verdict'].upper()}  ({c['pass']} pass, {c['warn']} warn, "
                 f"{c['fail']} fail)")
    lines.append("")
    w_name = max(len(f"[{x['section']}] {x['name']}") for x in d["checks"]) if d["checks"] else 10
    for x in d["checks"]:  # failures first
        val = "" if x["value"] is None else f"{x['value']} {x.get('unit', '')}".rstrip()
        name = f"[{x['section']}] {x['name']}"
        lines.append(f"  {x['verdict'].upper():4}  {name:<{w_name}}  {val:>14}  "
                     f"{x['detail']}")
        lines.append(f"        {'':<{w_name}}  {'':>14}  threshold: {x['threshold']}")
    conv = d["convergence"]["groups"]
    lines.append("")
    lines.append("convergence (forward filter): group, initial -> final sigma, settle time")
    for name, g in conv.items():
        st = f"{g['settle_s']} s" if g["settle_s"] is not None else "not settled"
        lines.append(f"  {name:<13} {g['initial']} -> {g['final']} {g['unit']}, {st}")
    for name, cons in d["consistency"].items():
        out = cons["outliers"]
        if out["count"]:
            lines.append("")
            lines.append(f"gated {name} updates ({out['count']}):")
            for o in out["listed"][:20]:
                lines.append(f"  t={o['time_s']} s  NIS {o['nis']}  innovation "
                             f"{o['innovation']} {out['unit']}")
            if out["count"] > 20:
                lines.append(f"  ... {out['count'] - 20} more (see --json)")
    go = d["gnss_outages"]
    if go.get("outages"):
        lines.append("")
        lines.append(f"GNSS outages ({go['count']}, {go['total_s']} s in total):")
        for o in go["outages"][:20]:
            lines.append(f"  {o['start_s']} - {o['end_s']} s ({o['length_s']} s): horizontal "
                         f"sigma {o['sigma_h_start_m']} -> {o['sigma_h_peak_m']} m")
    for key in ("reference", "truth"):
        r = d.get(key)
        if r and r.get("epochs"):
            lines.append("")
            lines.append(f"vs {key} {r['name']} over {r['overlap_s']} s:")
            for part, unit in (("position_m", "m"), ("velocity_m_s", "m/s"),
                               ("attitude_deg", "deg")):
                if part in r:
                    cells = ", ".join(f"{k} {v['mean']}/{v['rms']}/{v['max_abs']}"
                                      for k, v in r[part].items())
                    lines.append(f"  {part.split('_')[0]:<9} mean/RMS/max {unit}: {cells}")
    inst = (d.get("installation") or {}).get("rows") or []
    if inst:
        lines.append("")
        lines.append("installation: value +/- 1-sigma, observability, applied, evidence")
        for r in inst:
            sig = f" +/- {r['sigma']:.3g}" if r["sigma"] is not None else ""
            lines.append(f"  {r['name']:<15} {r['value']:+.3g}{sig} {r['unit']}: {r['verdict']}"
                         f", {'applied' if r['applied'] else 'not applied'} ({r['source']}); "
                         f"{r['evidence']}")
    for wmsg in d.get("warnings", []):
        lines.append(f"warning: {wmsg}")
    return "\n".join(lines)
