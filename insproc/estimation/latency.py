"""GNSS latency: how late a receiver stamps its fixes, found by matching velocity changes.

A fix stamped t describes the antenna at t - tau. Over the interval between two GNSS fixes the
GNSS velocity changes by what the accelerometers measured over the same interval shifted by
tau. The accelerometers, rotated into NED with the attitude of a first forward run, give that
change independently of the filter (whose velocity follows the GNSS and so hides the delay);
the latency is the shift that best matches the two, by least squares over a grid of shifts
refined by a parabola, with its sigma from the curvature of the misfit.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..log import GnssData
from ..nav.attitude import rotation_from_euler
from ..solution import NavSolution

#: shifts searched, seconds (negative: stamps early)
SEARCH_S = (-0.5, 1.0)
SEARCH_STEP_S = 0.005
#: the latency counts as observable with a sigma below this, seconds
OBSERVABLE_SIGMA_S = 0.05


def estimate_gnss_latency(t_imu: np.ndarray, dvel: np.ndarray, gnss: GnssData,
                          solution: NavSolution) -> dict:
    """Latency estimate (s), its sigma, and whether the log's accelerations made it observable.

    ``t_imu``/``dvel``: IMU delta-velocity increments (body, m/s) ending at ``t_imu``;
    ``solution``: a forward run's attitude and accelerometer bias estimates.
    """
    if gnss.vel_ned is None:
        return {"observable": False, "note": "the log has no GNSS velocity"}
    ok = gnss.usable() & np.all(np.isfinite(gnss.vel_ned), axis=1)
    t0, t1 = solution.time_s[0], solution.time_s[-1]
    ok &= (gnss.time_s > t0 + SEARCH_S[1]) & (gnss.time_s < t1 + SEARCH_S[0])
    tg, vg = gnss.time_s[ok], gnss.vel_ned[ok, :2]
    if len(tg) < 20:
        return {"observable": False, "note": "too few GNSS velocities"}
    # horizontal velocity change from the accelerometers, cumulative over the IMU samples
    inside = (t_imu >= t0) & (t_imu <= t1)
    t = t_imu[inside]
    rots = Rotation.from_quat(rotation_from_euler(solution.euler).as_quat())
    att = Slerp(solution.time_s, rots)(t)
    dt = np.diff(np.concatenate([[t[0]], t]))
    bias = np.column_stack([np.interp(t, solution.time_s, solution.accel_bias[:, i])
                            for i in range(3)])
    dv_n = att.apply(dvel[inside] - bias * dt[:, None])[:, :2]
    v_ins = np.concatenate([[np.zeros(2)], np.cumsum(dv_n, axis=0)])
    t_ins = np.concatenate([[t[0] - dt[0]], t])
    dvg = np.diff(vg, axis=0)
    shifts = np.arange(SEARCH_S[0], SEARCH_S[1] + 1e-9, SEARCH_STEP_S)
    misfit = np.empty(len(shifts))
    for k, tau in enumerate(shifts):  # a few hundred shifts, each vectorized over all fixes
        v = np.column_stack([np.interp(tg - tau, t_ins, v_ins[:, i]) for i in range(2)])
        misfit[k] = np.sum((dvg - np.diff(v, axis=0)) ** 2)
    best = int(np.argmin(misfit))
    if best in (0, len(shifts) - 1):
        return {"observable": False, "note": "best shift at the edge of the search range"}
    # parabola through the minimum and its neighbours
    y0, y1, y2 = misfit[best - 1:best + 2]
    curv = (y0 - 2 * y1 + y2) / SEARCH_STEP_S**2
    offset = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) * SEARCH_STEP_S if curv > 0 else 0.0
    tau = float(shifts[best] + offset)
    n = dvg.size
    resid_var = max(y1 / max(n - 1, 1), 1e-12)
    sigma = float(np.sqrt(2.0 * resid_var / curv)) if curv > 0 else np.inf
    observable = bool(sigma < OBSERVABLE_SIGMA_S)
    return {"latency_s": tau, "sigma_s": sigma, "observable": observable,
            "note": f"{tau:+.3f} +/- {sigma:.3f} s from {len(tg)} GNSS velocities"}
