"""How much the data taught the filter about a state: posterior against prior 1-sigma.

A state that the motion excites (a lever arm seen through turns and accelerations, a GNSS delay
seen through changes of velocity) ends with a sigma well below its prior; one that the motion
leaves unexcited keeps its prior, and its estimate is then only the prior's value. Reporting
the ratio says plainly which of the two a run got.
"""

from __future__ import annotations

import numpy as np

#: posterior/prior sigma below which a state counts as observable, and as weakly observable
OBSERVABLE_RATIO = 0.5
WEAK_RATIO = 0.9


def observability_verdict(ratio: float) -> str:
    """'observable', 'weakly observable' or 'not observable' for a posterior/prior sigma ratio."""
    if ratio < OBSERVABLE_RATIO:
        return "observable"
    if ratio < WEAK_RATIO:
        return "weakly observable"
    return "not observable"


def state_report(name: str, unit: str, value: float, prior_sigma: float,
                 final_sigma: float) -> dict:
    """One estimated state: value, prior and final 1-sigma (state units), ratio and verdict."""
    ratio = float(final_sigma / prior_sigma) if prior_sigma > 0 else float("nan")
    return {"name": name, "unit": unit, "value": float(value),
            "prior_sigma": float(prior_sigma), "sigma": float(final_sigma),
            "sigma_ratio": ratio, "verdict": observability_verdict(ratio)}



# ---- the installation report: mounting, GNSS lever arm, GNSS latency ------------------------

#: turn rate above which a heading counts as visited while turning, and the heading bin, rad
_HEADING_BIN = 10.0 * np.pi / 180.0


def motion_excitation(solution) -> dict:
    """What the motion of a run showed (:class:`insproc.solution.NavSolution`): the RMS body
    rate per axis (deg/s: a lever arm shows through ``w x l`` and through the turning of
    ``C l``), the RMS horizontal and vertical acceleration (m/s^2: a GNSS delay shows through
    changes of velocity), the share of time moving faster than 0.5 m/s, and the span of
    headings visited (deg, 360 when all)."""
    from ..nav.attitude import rotation_from_euler

    t = np.asarray(solution.time_s, float)
    if len(t) < 3:
        return {}
    step = np.maximum(np.diff(t), 1e-9)
    rot = rotation_from_euler(np.asarray(solution.euler, float))
    rate = (rot[:-1].inv() * rot[1:]).as_rotvec() / step[:, None]
    acc = np.diff(np.asarray(solution.vel_ned, float), axis=0) / step[:, None]
    ok = np.all(np.isfinite(rate), axis=1) & np.all(np.isfinite(acc), axis=1)
    speed = np.linalg.norm(np.asarray(solution.vel_ned, float)[:, :2], axis=1)
    bins = np.floor(np.mod(np.asarray(solution.euler, float)[:, 2], 2 * np.pi)
                    / _HEADING_BIN).astype(int)
    return {"rate_rms_deg_s": [float(x) for x in np.degrees(np.sqrt(np.mean(rate[ok] ** 2, 0)))],
            "accel_rms_horizontal_m_s2": float(np.sqrt(np.mean(np.sum(acc[ok, :2] ** 2, 1)))),
            "accel_rms_vertical_m_s2": float(np.sqrt(np.mean(acc[ok, 2] ** 2))),
            "moving_share": float(np.mean(speed > 0.5)),
            "heading_span_deg": float(len(np.unique(bins)) * np.degrees(_HEADING_BIN))}


def _row(name, unit, value, sigma, verdict, evidence, applied, source, prior_sigma=None):
    ratio = float(sigma / prior_sigma) if sigma is not None and prior_sigma else None
    return {"name": name, "unit": unit, "value": float(value),
            "sigma": None if sigma is None else float(sigma),
            "prior_sigma": None if prior_sigma is None else float(prior_sigma),
            "sigma_ratio": ratio, "verdict": verdict, "evidence": evidence,
            "applied": bool(applied), "source": source}


def _mounting_rows(mounting: dict) -> list[dict]:
    applied = mounting.get("applied_deg")
    if mounting.get("source") == "given":
        return [_row(f"mounting {n}", "deg", applied[i], None, "given", "--mounting / "
                     "[aiding] mounting", True, "given") for i, n in enumerate(("roll", "pitch",
                                                                                  "yaw"))]
    axes = mounting.get("axes") or {}
    if not axes:
        return [_row(f"mounting {n}", "deg", 0.0, None, "not observable",
                     mounting.get("note", "not estimated"), False, "first pass")
                for n in ("roll", "pitch", "yaw")]
    rows = []
    gait = (f" (averaged over {mounting['averaged_s']:g} s: a gait)"
            if mounting.get("averaged_s") else "")
    for i, n in enumerate(("roll", "pitch", "yaw")):
        r = axes[n]
        evidence = (f"{mounting.get('duration_s', 0):.0f} s of straight motion at speed in "
                    f"{r.get('blocks', 0)} blocks of a first pass without the vehicle "
                    f"constraints{gait}")
        if n == "roll":
            evidence += ("; the mean roll while moving, the road's own roll (crown, banking) "
                         "is its floor")
        rows.append(_row(f"mounting {n}", "deg", r["value_deg"], r["sigma_deg"], r["verdict"],
                         evidence, applied is not None and applied[i] != 0.0, "first pass"))
    return rows


def installation_report(mounting: dict | None, gnss_states: dict, latency_prepass: dict | None,
                        lever_arm_m, lever_source: str, latency_s: float,
                        latency_source: str, excitation: dict) -> dict:
    """One observability report of the installation of a run: the IMU mounting on the vehicle
    (:mod:`insproc.estimation.mounting`; only when a vehicle constraint used it), the GNSS
    lever arm (body FRD, m) and the GNSS latency (s). Each row has the value the run used or
    estimated, its 1-sigma, the prior sigma and their ratio when the filter estimated it, a
    verdict ("observable", "weakly observable", "not observable", or "given" / "not
    estimated" for values fixed from the user, the log or the default), the evidence behind
    the verdict, whether the value was applied to the solution, and where it came from.

    ``gnss_states``: :func:`insproc.pipeline.gnss_state_report`; ``latency_prepass``: the
    :func:`insproc.estimation.latency.estimate_gnss_latency` report (None when not run);
    ``excitation``: :func:`motion_excitation` of the run's solution."""
    rows = _mounting_rows(mounting) if mounting else []
    rates = excitation.get("rate_rms_deg_s")
    turned = (f"body rate RMS x/y/z {rates[0]:.1f}/{rates[1]:.1f}/{rates[2]:.1f} deg/s, "
              f"headings over {excitation['heading_span_deg']:.0f} deg") if rates else ""
    accel = (f"horizontal acceleration RMS {excitation['accel_rms_horizontal_m_s2']:.2f} m/s^2"
             if excitation else "")
    states = {r["name"]: r for r in gnss_states.get("lever_arm", [])}
    for axis, xyz in enumerate("xyz"):
        name = f"lever arm {xyz}"
        r = states.get(name)
        if r is not None:
            rows.append(_row(name, "m", r["value"], r["sigma"], r["verdict"],
                             f"filter state, posterior/prior sigma {r['sigma_ratio']:.2f}; "
                             + turned, True, "estimated", r["prior_sigma"]))
        else:
            rows.append(_row(name, "m", lever_arm_m[axis], None, "not estimated",
                             "fixed (--lever-arm auto estimates it); " + turned, True,
                             lever_source))
    state = gnss_states.get("latency")
    if state is not None:
        # after a pre-pass that measured it, the state's prior is that measurement's sigma
        # (widened), so its posterior/prior ratio no longer says whether the log shows it
        measured = bool(latency_prepass and latency_prepass.get("observable"))
        pre = f"; pre-pass {latency_prepass['note']}" if measured else ""
        rows.append(_row("GNSS latency", "s", state["value"], state["sigma"],
                         "observable" if measured else state["verdict"],
                         f"filter state, posterior/prior sigma {state['sigma_ratio']:.2f}{pre}; "
                         + accel, True, "estimated", state["prior_sigma"]))
    elif latency_prepass is not None:
        ok = bool(latency_prepass.get("observable"))
        sigma = latency_prepass.get("sigma_s")
        rows.append(_row("GNSS latency", "s", latency_s, sigma if ok else None,
                         "observable" if ok else "not observable",
                         f"pre-pass: {latency_prepass.get('note', '')}; " + accel, ok,
                         "estimated" if ok else latency_source))
    else:
        rows.append(_row("GNSS latency", "s", latency_s, None, "not estimated",
                         "fixed (--gnss-latency auto estimates it); " + accel, True,
                         latency_source))
    return {"rows": rows, "excitation": excitation}


def format_installation(report: dict) -> list[str]:
    """Summary lines of an :func:`installation_report`."""
    rows = (report or {}).get("rows") or []
    if not rows:
        return []
    lines = ["installation (value +/- 1-sigma: observability; applied):"]
    for r in rows:
        unit = r["unit"]
        fmt = ".2f" if unit == "deg" else ".3f"
        sig = f" +/- {r['sigma']:{fmt}}" if r["sigma"] is not None else ""
        prior = (f" (prior {r['prior_sigma']:{fmt}})" if r["prior_sigma"] is not None else "")
        if r["source"] in ("estimated", "first pass"):
            how = f"{r['verdict']}; {'applied' if r['applied'] else 'not applied'}"
        else:
            how = r["verdict"] + (f" ({r['source']})" if r["source"] != r["verdict"] else "")
        lines.append(f"{r['name']:>16}: {r['value']:+{fmt}}{sig} {unit}{prior}: {how}")
    unseen = [r["name"] for r in rows if r["verdict"] == "not observable"
              and r["source"] in ("estimated", "first pass")]
    if unseen:
        lines.append(f"                  (the motion did not show {', '.join(unseen)}: "
                     "measure and give them: --mounting, --lever-arm, --gnss-latency)")
    return lines
