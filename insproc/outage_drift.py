"""How far the solution drifts inside simulated GNSS outages (``--gnss-outage``).

The way published GNSS/INS evaluations measure aiding: withhold GNSS over chosen windows (for
example 60 s every 180 s), run the filter, and compare the solution inside each window with an
independent reference. The reference is the simulator's truth when the log has it, else the
withheld fixes themselves (the filter never saw them; their own noise, a metre or two for a
standalone receiver, is part of the figure). Reported for the forward and the smoothed solution:
the horizontal error at the start of the window, its maximum and its value at the end, the
maximum vertical error, and the forward filter's predicted horizontal sigma at the end.
"""

from __future__ import annotations

import numpy as np

from .errors import InsprocError
from .log import GnssData, Trajectory
from .nav.attitude import rotation_from_euler
from .nav.earth import lla_difference_ned, radii
from .solution import NavSolution


def expand_outages(specs, t_start: float, t_end: float) -> list[tuple[float, float]]:
    """Outage windows ``(start_s, duration_s)`` from ``(start, duration)`` or ``(start,
    duration, every)`` specs; the latter repeats every ``every`` seconds until ``t_end``."""
    out = []
    for spec in specs:
        start, duration = float(spec[0]), float(spec[1])
        if not duration > 0:
            raise InsprocError(f"GNSS outage {spec}: the duration must be positive")
        if len(spec) > 2:
            every = float(spec[2])
            if not every > duration:
                raise InsprocError(f"GNSS outage {spec}: the repeat interval must be longer "
                                   "than the outage")
            while start < t_end:
                out.append((start, duration))
                start += every
        else:
            out.append((start, duration))
    return sorted(out)


def _interp_lla(sol: NavSolution, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, sol.time_s, sol.lla[:, i]) for i in range(3)])


def _antenna_lla(sol: NavSolution, t: np.ndarray, lever_arm_m: np.ndarray) -> np.ndarray:
    """The solution moved from the IMU to the antenna (body FRD lever arm) at times ``t``."""
    lla = _interp_lla(sol, t)
    if not np.any(lever_arm_m):
        return lla
    idx = np.clip(np.searchsorted(sol.time_s, t), 0, len(sol.time_s) - 1)
    lever_ned = rotation_from_euler(sol.euler[idx]).apply(lever_arm_m)
    r_m, r_n = radii(lla[:, 0])
    h = lla[:, 2]
    return np.column_stack([lla[:, 0] + lever_ned[:, 0] / (r_m + h),
                            lla[:, 1] + lever_ned[:, 1] / ((r_n + h) * np.cos(lla[:, 0])),
                            h - lever_ned[:, 2]])


def outage_drift(outages, solutions: list[NavSolution], gnss: GnssData,
                 lever_arm_m=np.zeros(3), truth: Trajectory | None = None,
                 latency_s: float = 0.0) -> list[dict]:
    """Per outage window: the reference used, its sample count, and per solution the errors
    (m) described in the module docstring. Windows with no reference samples are reported
    with ``samples = 0`` and no errors.

    Windows are in GNSS time stamps (as ``--gnss-outage`` drops fixes); a fix stamped ``t``
    describes ``t - latency_s``, so the filter runs without GNSS over the window shifted by the
    latency, and only solution epochs inside that shifted window are compared (the first
    epoch after it has already seen GNSS again)."""
    lever = np.asarray(lever_arm_m, dtype=float)
    use_truth = truth is not None and truth.lla is not None and len(truth.time_s) > 1
    rows = []
    for start, duration in outages:
        t0, t1 = start - latency_s, start + duration - latency_s  # no GNSS in the filter
        row = {"start_s": float(start), "duration_s": float(duration),
               "reference": "truth" if use_truth else "withheld GNSS fixes"}
        fix_sigma_h = None
        if use_truth:
            inside = (truth.time_s >= t0) & (truth.time_s < t1)
            t_ref, lla_ref = truth.time_s[inside], truth.lla[inside]
        else:
            stamp = gnss.time_s
            inside = gnss.usable() & (stamp >= start) & (stamp < start + duration)
            t_ref, lla_ref = stamp[inside] - latency_s, gnss.lla[inside]
            if gnss.pos_sigma_ned is not None:
                # the withheld fixes' own horizontal 1-sigma radius (the receiver's)
                fix_sigma_h = np.hypot(gnss.pos_sigma_ned[inside, 0],
                                       gnss.pos_sigma_ned[inside, 1])
        for sol in solutions:
            if sol is None:
                continue
            # the solution epoch after each reference time must be inside the window too
            nxt = np.searchsorted(sol.time_s, t_ref)
            inside_sol = (t_ref >= sol.time_s[0]) & (nxt < len(sol.time_s))
            inside_sol[inside_sol] &= sol.time_s[nxt[inside_sol]] < t1
            t, ref = t_ref[inside_sol], lla_ref[inside_sol]
            row["samples"] = int(len(t))
            if len(t) == 0:
                continue
            est = _interp_lla(sol, t) if use_truth else _antenna_lla(sol, t, lever)
            err = lla_difference_ned(est, ref)
            h = np.hypot(err[:, 0], err[:, 1])
            entry = {"horizontal_start_m": float(h[0]), "horizontal_max_m": float(h.max()),
                     "horizontal_end_m": float(h[-1]),
                     "vertical_max_m": float(np.abs(err[:, 2]).max())}
            sig = np.hypot(sol.pos_sigma_ned[:, 0], sol.pos_sigma_ned[:, 1])
            entry["sigma_h_end_m"] = float(np.interp(t[-1], sol.time_s, sig))
            if fix_sigma_h is not None and np.isfinite(fix_sigma_h[inside_sol][-1]):
                entry["reference_sigma_h_end_m"] = float(fix_sigma_h[inside_sol][-1])
            row[sol.label] = entry
        rows.append(row)
    return rows


def format_outage_drift(rows: list[dict]) -> list[str]:
    """Summary lines: one per outage, forward and smoothed maximum horizontal error."""
    lines = []
    for r in rows:
        if not r.get("samples"):
            lines.append(f"outage {r['start_s']:.0f}+{r['duration_s']:.0f} s: no "
                         f"{r['reference']} inside to measure the drift")
            continue
        parts = []
        for label in ("forward", "smoothed"):
            if label in r:
                e = r[label]
                parts.append(f"{label} max {e['horizontal_max_m']:.2f} m (end "
                             f"{e['horizontal_end_m']:.2f} m, vertical max "
                             f"{e['vertical_max_m']:.2f} m)")
        lines.append(f"outage {r['start_s']:.0f}+{r['duration_s']:.0f} s vs {r['reference']}: "
                     f"horizontal " + "; ".join(parts))
    return lines
