"""Where a solution's yaw is not held, and why: ``stats.yaw_observability`` and one summary
line per stretch (review leftover of session 6: the copter's final smoothed yaw 1-sigma is
58 deg after landing, honest, with no word of why).

GNSS velocity shows the heading only under horizontal acceleration (a yaw error turns the
horizontal specific force into a growing velocity error); at rest a ZARU holds the heading (it
pins the vertical gyro bias, so the yaw does not drift) and only a heading aid, the
magnetometer, gives it. A stretch whose yaw 1-sigma exceeds :data:`YAW_SIGMA_LIMIT_DEG` is
reported with which of these it lacked, read from the solution's own velocity and from the
updates the filter accepted there. The filter has no GNSS (dual-antenna) heading update.
"""

from __future__ import annotations

import numpy as np

from ..solution import InnovationRecord, NavSolution

#: yaw 1-sigma above which a stretch is reported, deg
YAW_SIGMA_LIMIT_DEG = 10.0
#: horizontal speed below which the vehicle is taken as at rest, m/s
AT_REST_SPEED_M_S = 0.2
#: horizontal acceleration at which GNSS velocity shows the heading, m/s^2 (a 10 deg yaw error
#: then grows a velocity error of 0.09 m/s per second, the size of a receiver's sigma)
HEADING_ACCEL_M_S2 = 0.5
#: the acceleration is the velocity change over this interval, s (GNSS velocity noise averages
#: out over it; a turn or a speed change lasts longer)
ACCEL_INTERVAL_S = 1.0
#: a condition holds over a stretch when it holds at this share of its epochs
MOST = 0.5
#: stretches shorter than this (a sigma crossing the limit for an epoch) are not reported, s
MIN_STRETCH_S = 1.0
#: summary lines at most; the rest are in summary.json
MAX_LINES = 3


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def horizontal_acceleration(sol: NavSolution) -> np.ndarray:
    """|d(v_N, v_E)/dt| at each epoch over the :data:`ACCEL_INTERVAL_S` before it, m/s^2 (0
    at the first epoch)."""
    t = np.asarray(sol.time_s, float)
    v = np.asarray(sol.vel_ned, float)[:, :2]
    j = np.searchsorted(t, t - ACCEL_INTERVAL_S, side="right") - 1
    j = np.clip(j, 0, None)
    dt = t - t[j]
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.linalg.norm(v - v[j], axis=1) / dt
    return np.where(dt > 0, acc, 0.0)


def _updates_between(rec: InnovationRecord | None, t0: float, t1: float) -> tuple[int, int]:
    """(accepted, attempted) updates of ``rec`` at ``t0 <= t <= t1``."""
    if rec is None or not len(rec):
        return 0, 0
    inside = (rec.time_s >= t0) & (rec.time_s <= t1)
    return (int(np.count_nonzero(inside & np.asarray(rec.accepted, bool))),
            int(np.count_nonzero(inside)))


def yaw_report(sol: NavSolution, innovations: dict[str, InnovationRecord],
               log_has_mag: bool = False, mag_aiding: bool = False,
               noise_boosts: list[dict] | None = None) -> dict:
    """``stats.yaw_observability`` of ``sol``: the stretches whose yaw 1-sigma exceeds
    :data:`YAW_SIGMA_LIMIT_DEG`, each with its span (s), largest and last sigma (deg), the
    share of it at rest and under horizontal acceleration, the updates accepted there and the
    reasons; empty when there is none. ``log_has_mag``: the log holds a magnetometer;
    ``mag_aiding``: magnetic heading aiding was configured on; ``noise_boosts``: the forward
    filter's re-runs with raised process noise (``stats.reacquisition_boosts``: ``start_s``,
    ``end_s``), named where a stretch starts inside one (the sigma grew there)."""
    if not len(sol):
        return {}
    t = np.asarray(sol.time_s, float)
    sigma = np.degrees(np.asarray(sol.euler_sigma, float)[:, 2])
    runs = [(i0, i1) for i0, i1 in _runs(sigma > YAW_SIGMA_LIMIT_DEG)
            if t[i1 - 1] - t[i0] >= MIN_STRETCH_S]
    if not runs:
        return {}
    speed = np.hypot(sol.vel_ned[:, 0], sol.vel_ned[:, 1])
    accel = horizontal_acceleration(sol)
    stretches = []
    for i0, i1 in runs:
        t0, t1 = float(t[i0]), float(t[i1 - 1])
        tried = {name: _updates_between(innovations.get(name), t0, t1)
                 for name in ("gnss_pos", "gnss_vel", "mag_heading", "zaru")}
        updates = {name: n[0] for name, n in tried.items()}
        at_rest = float(np.mean(speed[i0:i1] < AT_REST_SPEED_M_S))
        accelerating = float(np.mean(accel[i0:i1] >= HEADING_ACCEL_M_S2))
        reasons = []
        if at_rest >= MOST:
            reasons.append("at rest")
            if updates["zaru"] == 0:
                reasons.append("ZARU rejected" if tried["zaru"][1] else
                               "no ZARU (rest not detected)")
        elif accelerating < 1.0 - MOST:
            reasons.append("no horizontal acceleration (GNSS velocity shows no heading)")
        if updates["gnss_pos"] + updates["gnss_vel"] == 0:
            reasons.append("no GNSS")
        if updates["mag_heading"] == 0:
            if log_has_mag and not mag_aiding:
                reasons.append("no magnetometer heading (the log has a magnetometer: [aiding] "
                               "mag_heading = true uses it)")
            elif mag_aiding and log_has_mag:
                reasons.append("no magnetometer heading accepted")
            else:
                reasons.append("no magnetometer heading")
        for b in noise_boosts or []:
            if b["start_s"] - ACCEL_INTERVAL_S <= t0 <= b["end_s"]:
                reasons.append(f"grew over the raised process noise of {b['start_s']:.1f}-"
                               f"{b['end_s']:.1f} s")
        stretches.append({
            "span_s": [t0, t1], "to_end": bool(i1 == len(t)),
            "max_sigma_deg": float(sigma[i0:i1].max()), "end_sigma_deg": float(sigma[i1 - 1]),
            "at_rest_share": at_rest, "accelerating_share": accelerating,
            "updates_accepted": updates, "reasons": reasons})
    return {"solution": sol.label, "limit_deg": YAW_SIGMA_LIMIT_DEG,
            "stretches": stretches}


def format_yaw_report(report: dict) -> list[str]:
    """One summary line per stretch of :func:`yaw_report` (largest sigma first, at most
    :data:`MAX_LINES`)."""
    stretches = sorted((report or {}).get("stretches", []), key=lambda s: -s["max_sigma_deg"])
    lines = []
    for s in stretches[:MAX_LINES]:
        t0, t1 = s["span_s"]
        where = f"from {t0:.1f} s" if s["to_end"] else f"over {t0:.1f}-{t1:.1f} s"
        what = ("yaw unobservable" if s["reasons"] else
                f"yaw 1-sigma above {report['limit_deg']:g} deg")
        why = ", ".join(s["reasons"]) or "although GNSS, acceleration and a heading aid were there"
        lines.append(f"{what} {where} ({report['solution']}): {why}; 1-sigma reaches "
                     f"{s['max_sigma_deg']:.0f} deg")
    if len(stretches) > MAX_LINES:
        lines.append(f"  and {len(stretches) - MAX_LINES} more stretches with yaw 1-sigma above "
                     f"{report['limit_deg']:g} deg (stats.yaw_observability in summary.json)")
    return lines
