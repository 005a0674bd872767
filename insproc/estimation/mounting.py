"""IMU mounting on the vehicle (the installation angles the vehicle constraints need), found
from a first pass without those constraints, and applied by turning the IMU samples into the
vehicle frame.

A wheeled vehicle moves along its own forward axis: where it drives straight at speed, the
velocity of its constraint point (rear-axle centre, ``nhc_lever_arm_m`` from the IMU) in the
IMU body frame points along the vehicle's x axis. Its direction gives the mounting yaw and
pitch. Convention as ``--imu-rotation``: the mounting ``(roll, pitch, yaw)`` is the ZYX
attitude of the IMU frame in the vehicle FRD frame, ``v_vehicle = C(rpy) v_imu``; with roll
zero, a vehicle-forward velocity ``s`` appears in the IMU as
``s (cos y cos p, -sin y, cos y sin p)``.

Roll is not observable this way: the constraints say that lateral *and* vertical velocity are
zero, and a roll only mixes those two zeros. What shows it is the road: on average roads are
level, to a degree or so of crown and banking, so the mean IMU roll while driving is the
mounting roll with that degree as its floor of uncertainty (weakly observable at best). It is
applied only when it is larger than the road could explain (:data:`ROLL_SIGNIFICANCE` sigmas
and :data:`LARGE_ANGLE`): a roll only changes which frame the solution's attitude is in, not
what the constraints do, so a smaller one is reported and left alone.

A walker (ZUPT, no wheels) moves along its forward axis on average too, but the gait rocks the
body and sways it sideways at the step rate: its velocity and turn rate are averaged over
:data:`WALKER_AVERAGE_S` before the same estimate.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import DEG
from ..log import Log
from ..nav.attitude import rotation_from_euler

#: samples used: faster than this (m/s) at the constraint point (weighted by speed squared,
#: as the angle of a velocity error shrinks with the speed) ...
MIN_SPEED_M_S = 0.5
#: ... turning slower than this (rad/s, all axes) ...
MAX_RATE_RAD_S = 3.0 * DEG
#: ... in blocks of this length (s), whose means are taken as independent
BLOCK_S = 5.0
#: fewer straight-driving seconds than this say nothing about the mounting
MIN_DURATION_S = 20.0
#: a 1-sigma below this is "observable", below the second "weakly observable", rad
OBSERVABLE_SIGMA = 1.0 * DEG
WEAK_SIGMA = 5.0 * DEG
#: an estimated angle larger than this gets a warning (rad): the installation is crooked
LARGE_ANGLE = 2.5 * DEG
#: 1-sigma of the mean road roll (crown, banking) under a driving vehicle, rad: the floor of
#: the mounting roll's uncertainty
ROAD_ROLL_SIGMA = 1.0 * DEG
#: a mounting roll is applied only when it exceeds this many of its sigmas (and LARGE_ANGLE)
ROLL_SIGNIFICANCE = 3.0
#: a walker's velocity and rates are averaged over this (s: a few steps) before the estimate
WALKER_AVERAGE_S = 2.0


def verdict(sigma: float) -> str:
    if sigma <= OBSERVABLE_SIGMA:
        return "observable"
    if sigma <= WEAK_SIGMA:
        return "weakly observable"
    return "not observable"


def _block_mean_sigma(t: np.ndarray, x: np.ndarray, w: np.ndarray | None = None):
    """Weighted mean of ``x`` and its 1-sigma from the scatter of ``BLOCK_S`` block means (the
    samples of one straight stretch are correlated, the blocks of different stretches less
    so), and the number of blocks."""
    w = np.ones(len(x)) if w is None else np.asarray(w, float)
    blocks = np.floor((t - t[0]) / BLOCK_S).astype(np.int64)
    _, inv = np.unique(blocks, return_inverse=True)
    weight = np.bincount(inv, weights=w)
    means = np.bincount(inv, weights=w * x) / weight
    n = len(means)
    mean = float(np.sum(weight * means) / np.sum(weight))
    if n < 2:
        return mean, np.inf, n
    n_eff = np.sum(weight) ** 2 / np.sum(weight**2)
    spread = np.sum(weight * (means - mean) ** 2) / np.sum(weight) * n_eff / (n_eff - 1.0)
    return mean, float(np.sqrt(spread / n_eff)), n


def _window_means(t, rot, v_body, euler, euler_sigma, average_s: float):
    """Means over consecutive windows of ``average_s`` (s) of the body velocity, roll and
    attitude sigma, and the mean body rate over each window (from its end attitudes); the
    samples as they are (rates from consecutive attitudes) when ``average_s`` is 0."""
    if average_s <= 0 or len(t) < 2:
        w = np.zeros_like(v_body)
        if len(t) > 1:
            step = np.diff(t)
            w[1:] = (rot[:-1].inv() * rot[1:]).as_rotvec() / np.maximum(step, 1e-9)[:, None]
            w[0] = w[1]
        return t, v_body, w, euler, euler_sigma
    win = np.floor((t - t[0]) / average_s).astype(np.int64)
    starts = np.flatnonzero(np.diff(win, prepend=-1))
    ends = np.append(starts[1:], len(t)) - 1
    full = ends > starts
    starts, ends = starts[full], ends[full]
    count = (ends - starts + 1).astype(float)
    csum = np.vstack([np.zeros((1, 9)), np.cumsum(np.hstack([v_body, euler, euler_sigma]), 0)])
    mean = (csum[ends + 1] - csum[starts]) / count[:, None]
    w = (rot[starts].inv() * rot[ends]).as_rotvec() / (t[ends] - t[starts])[:, None]
    return 0.5 * (t[starts] + t[ends]), mean[:, :3], w, mean[:, 3:6], mean[:, 6:9]


def estimate_mounting(solution, constraint_lever_m=(0.0, 0.0, 0.0),
                      min_speed_m_s: float = MIN_SPEED_M_S, average_s: float = 0.0) -> dict:
    """Mounting (roll, pitch, yaw) of the IMU on the vehicle from a navigation solution of a
    run without vehicle constraints (:class:`insproc.solution.NavSolution`, the smoothed one
    when there is one), as a report dict with values and 1-sigmas in degrees.

    Each straight, fast sample gives yaw and pitch from the direction of the constraint
    point's body velocity ``C^T v + w x l``; the estimate is the mean, its sigma the scatter
    of block means combined with the solution's own median attitude sigma (an attitude error
    that persists over the run moves every sample alike). ``average_s`` > 0 (s, a walker)
    first averages the samples over windows of that length. Roll: see the module docstring."""
    t = np.asarray(solution.time_s, float)
    rot = rotation_from_euler(np.asarray(solution.euler, float))
    v_body = rot.inv().apply(np.asarray(solution.vel_ned, float))
    # body rate from the attitudes (Earth rate, < 0.005 deg/s, is left in)
    t, v_body, w, euler, euler_sigma = _window_means(
        t, rot, v_body, np.asarray(solution.euler, float),
        np.asarray(solution.euler_sigma, float), average_s)
    v_point = v_body + np.cross(w, np.asarray(constraint_lever_m, float))
    speed = np.linalg.norm(v_point, axis=1)
    use = (speed > min_speed_m_s) & np.all(np.abs(w) < MAX_RATE_RAD_S, axis=1) \
        & np.all(np.isfinite(v_point), axis=1)
    out: dict = {"samples": int(use.sum()),
                 "duration_s": float(use.sum() * np.median(np.diff(t))) if len(t) > 1 else 0.0,
                 "averaged_s": float(average_s),
                 "convention": "roll, pitch, yaw (deg, ZYX) of the IMU frame in the vehicle "
                               "FRD frame, as --imu-rotation"}
    if out["duration_s"] < MIN_DURATION_S:
        out["note"] = (f"only {out['duration_s']:.0f} s of straight driving faster than "
                       f"{min_speed_m_s:g} m/s (need {MIN_DURATION_S:.0f} s)")
        return out
    att_sigma = np.median(euler_sigma[use], axis=0)
    # roll first: the yaw and pitch that go with it differ (a roll turns the forward axis's
    # lateral and vertical components into each other)
    roll, roll_sigma, roll_blocks = _block_mean_sigma(t[use], euler[use, 0])
    roll_sigma = float(np.hypot(np.hypot(roll_sigma, att_sigma[0]), ROAD_ROLL_SIGMA))
    roll_applied = roll_applicable(roll, roll_sigma)
    # forward axis u in the IMU frame: C^T(r, p, y) e1 = u, so [cos p cos y, -sin y,
    # sin p cos y] = Rx(r) u
    u = v_point[use] / speed[use, None]
    if roll_applied:
        u = rotation_from_euler(np.array([roll, 0.0, 0.0])).apply(u)
    yaw = np.arcsin(np.clip(-u[:, 1], -1.0, 1.0))
    pitch = np.arctan2(u[:, 2], u[:, 0])
    rows = {}
    for name, x, s_att in (("pitch", pitch, att_sigma[1]), ("yaw", yaw, att_sigma[2])):
        # a few samples where the vehicle slid or the solution was off do not decide it
        med = np.median(x)
        mad = 1.4826 * np.median(np.abs(x - med))
        keep = np.abs(x - med) <= max(5.0 * mad, 0.2 * DEG)
        mean, sigma_scatter, blocks = _block_mean_sigma(t[use][keep], x[keep],
                                                        speed[use][keep] ** 2)
        sigma = float(np.hypot(sigma_scatter, s_att))
        rows[name] = {"value_deg": float(np.degrees(mean)), "sigma_deg": float(np.degrees(sigma)),
                      "blocks": blocks, "verdict": verdict(sigma)}
    rows["roll"] = {"value_deg": float(np.degrees(roll)),
                    "sigma_deg": float(np.degrees(roll_sigma)), "blocks": roll_blocks,
                    "verdict": verdict(roll_sigma), "applied": roll_applied,
                    "note": "the constraints do not show it: mean IMU roll while moving, "
                            f"with a {np.degrees(ROAD_ROLL_SIGMA):g} deg road (crown, banking) "
                            "floor on its sigma; applied only when larger than "
                            f"{ROLL_SIGNIFICANCE:g} sigma and "
                            f"{np.degrees(LARGE_ANGLE):g} deg"}
    out["axes"] = rows
    return out


def roll_applicable(roll: float, sigma: float) -> bool:
    """Whether a mounting angle (rad) with 1-sigma ``sigma`` is told apart from zero well
    enough to apply when nothing needs it (a roll: the road's own roll; see the module
    docstring)."""
    return bool(verdict(sigma) != "not observable"
                and abs(roll) > max(ROLL_SIGNIFICANCE * sigma, LARGE_ANGLE))


def applicable_mounting(report: dict, constraints: bool = True) -> np.ndarray | None:
    """(roll, pitch, yaw) rad to apply from an :func:`estimate_mounting` report: pitch and yaw
    when both are at least weakly observable, roll when :func:`roll_applicable` says so (else
    zero); None when pitch or yaw is not observable. Without ``constraints`` (a walker: ZUPT
    does not depend on the mounting, only the attitude's frame does) pitch and yaw too are
    applied only where :func:`roll_applicable` says so, zero elsewhere."""
    axes = report.get("axes")
    if not axes or any(axes[a]["verdict"] == "not observable" for a in ("pitch", "yaw")):
        return None
    roll = axes["roll"]["value_deg"] if axes["roll"].get("applied") else 0.0
    pitch, yaw = axes["pitch"]["value_deg"], axes["yaw"]["value_deg"]
    if not constraints:
        pitch, yaw = (r["value_deg"] if roll_applicable(np.radians(r["value_deg"]),
                                                        np.radians(r["sigma_deg"])) else 0.0
                      for r in (axes["pitch"], axes["yaw"]))
    return np.radians([roll, pitch, yaw])


def apply_mounting(log: Log, config, rpy: np.ndarray):
    """The log with every IMU stream (and the magnetometer) turned into the vehicle frame by
    the mounting ``rpy`` (rad, see the module docstring), and the configuration with its body
    frame lever arms (GNSS antenna, constraint point) turned alike, so that they keep meaning
    the same physical points. Neither argument is modified."""
    c = rotation_from_euler(np.asarray(rpy, float)).as_matrix()

    def turn(imu):
        return None if imu is None else dataclasses.replace(imu, gyro=imu.gyro @ c.T,
                                                            accel=imu.accel @ c.T)
    mag = log.mag
    if mag is not None:
        mag = dataclasses.replace(mag, field_t=mag.field_t @ c.T)
    deg = tuple(round(float(x), 3) for x in np.degrees(rpy))
    new_log = dataclasses.replace(
        log, imu=turn(log.imu), other_imus=[turn(i) for i in log.other_imus], mag=mag,
        assumptions=list(log.assumptions) + [
            f"IMU samples turned into the vehicle frame by the mounting roll/pitch/yaw = {deg} "
            "deg (--mounting); the solution's attitude is the vehicle's"])
    gnss = dataclasses.replace(config.gnss, lever_arm_m=c @ np.asarray(config.gnss.lever_arm_m))
    aiding = dataclasses.replace(config.aiding,
                                 nhc_lever_arm_m=c @ np.asarray(config.aiding.nhc_lever_arm_m))
    return new_log, dataclasses.replace(config, gnss=gnss, aiding=aiding)


def turn_alignment(alignment, rpy):
    """An alignment found on the IMU frame (``insproc align -o`` before the mounting) in the
    vehicle frame of mounting ``rpy`` (rad): attitude ``C_nv = C_ni C^T``, body-frame biases
    ``C b``. Sigmas are kept (the mounting is a few degrees)."""
    from ..nav.attitude import euler_from_rotation

    c = rotation_from_euler(np.asarray(rpy, float))
    att = rotation_from_euler(np.asarray(alignment.euler, float)) * c.inv()
    return dataclasses.replace(alignment, euler=np.asarray(euler_from_rotation(att)),
                               gyro_bias=c.apply(alignment.gyro_bias),
                               accel_bias=c.apply(alignment.accel_bias))
