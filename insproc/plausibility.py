"""Is a solution physically possible? Checked before anything is written as a success.

A solution that leaves the envelope of every vehicle (latitude beyond the poles, a height or
speed no vehicle reaches, NaN) is an error: the log's data contradicts itself and no output is
written. A solution that stays possible but runs far from every GNSS fix the filter accepted
(more than :data:`FAR_FROM_FIXES_M` and five sigmas) is written, with each such stretch
reported loudly in the warnings (prefixed ``IMPLAUSIBLE``) and in ``stats["implausible"]``.
"""

from __future__ import annotations

import numpy as np

from .errors import InsprocError
from .nav import earth
from .sanity import MAX_HEIGHT_M, MAX_SPEED_M_S, MIN_HEIGHT_M
from .solution import RunResult

#: a solution further than this from every accepted GNSS fix (and than 5 of its own sigmas) is
#: not where the vehicle could have been, m
FAR_FROM_FIXES_M = 1_000.0
#: ... and when more than this fraction of it is, the run is refused instead of flagged
REFUSE_FRACTION = 0.5


def _envelope_problem(sol) -> str | None:
    lat, lon, h = sol.lla[:, 0], sol.lla[:, 1], sol.lla[:, 2]
    speed = np.linalg.norm(sol.vel_ned, axis=1)
    with np.errstate(invalid="ignore"):
        checks = [
            (~np.isfinite(sol.lla).all(axis=1) | ~np.isfinite(sol.vel_ned).all(axis=1),
             "position or velocity is not a number"),
            (np.abs(lat) > np.pi / 2, "latitude beyond the poles"),
            (np.abs(lon) > 2 * np.pi, "longitude beyond a full turn"),
            ((h < MIN_HEIGHT_M) | (h > MAX_HEIGHT_M),
             f"height outside {MIN_HEIGHT_M:g}..{MAX_HEIGHT_M:g} m"),
            (speed > MAX_SPEED_M_S, f"speed above {MAX_SPEED_M_S:g} m/s"),
        ]
    for bad, what in checks:
        if bad.any():
            k = int(np.argmax(bad))
            return (f"{what} at t={sol.time_s[k]:.2f} s (lat {np.degrees(lat[k]):.4g} deg, "
                    f"height {h[k]:.4g} m, speed {speed[k]:.4g} m/s)")
    return None


def accepted_fix_positions(result: RunResult, gnss) -> np.ndarray:
    """(M, 3) lla of the GNSS fixes whose position update passed the gate."""
    usable = gnss.usable()
    t, lla = gnss.time_s[usable], gnss.lla[usable]
    rec = result.innovations.get("gnss_pos")
    if rec is None or not len(t):
        return lla
    t_acc = rec.time_s[rec.accepted.astype(bool)]
    idx = np.clip(np.searchsorted(t, t_acc), 0, len(t) - 1)
    prev = np.clip(idx - 1, 0, len(t) - 1)
    nearest = np.where(np.abs(t[prev] - t_acc) < np.abs(t[idx] - t_acc), prev, idx)
    return lla[np.unique(nearest)]


def check_solution(result: RunResult, gnss) -> None:
    """Refuse (InsprocError) a solution outside the physical envelope; flag stretches far from
    every accepted fix in ``result.warnings`` and ``result.stats["implausible"]``."""
    from scipy.spatial import cKDTree

    for sol in (result.forward, result.smoothed):
        if sol is None or not len(sol):
            continue
        problem = _envelope_problem(sol)
        if problem:
            raise InsprocError(
                f"the {sol.label} solution is physically impossible ({problem}): the log's "
                "sensors contradict each other (damaged records, wrong units or a wrong "
                "option); nothing was written; check 'insproc info LOG'")
    fixes = accepted_fix_positions(result, gnss)
    if not len(fixes):
        return
    sol = result.best
    tree = cKDTree(earth.lla_to_ecef(fixes))
    dist, _ = tree.query(earth.lla_to_ecef(sol.lla))
    sigma_h = np.hypot(sol.pos_sigma_ned[:, 0], sol.pos_sigma_ned[:, 1])
    far = dist > np.maximum(FAR_FROM_FIXES_M, 5.0 * sigma_h)
    if not far.any():
        return
    if far.mean() > REFUSE_FRACTION:
        raise InsprocError(
            f"the solution is more than {FAR_FROM_FIXES_M:g} m from every accepted GNSS fix "
            f"for {far.mean():.0%} of the run (up to {dist.max() / 1e3:.4g} km): it cannot be "
            "where the vehicle was; nothing was written; check the log with 'insproc info LOG'")
    edges = np.diff(np.concatenate([[0], far.astype(np.int8), [0]]))
    stretches = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        stretches.append({"start_s": float(sol.time_s[a]), "end_s": float(sol.time_s[b - 1]),
                          "max_distance_m": float(dist[a:b].max())})
    result.stats["implausible"] = stretches
    spans = ", ".join(f"{s['start_s']:.1f}-{s['end_s']:.1f} s ({s['max_distance_m']:.0f} m)"
                      for s in stretches[:5])
    result.warnings.append(
        f"IMPLAUSIBLE: the solution is more than {FAR_FROM_FIXES_M:g} m (and 5 sigmas) from "
        f"every accepted GNSS fix over {len(stretches)} stretch(es): {spans}; do not trust "
        "it there")
