"""In-motion alignment: a Gaussian sum of yaw hypotheses run on IMU and GNSS velocity.

Body FRD, NED, radians, SI.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import DEG, G0, ImuModel
from ..log import GnssData, ImuData
from ..nav import earth
from ..nav.attitude import (
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_product,
    quat_to_dcm,
    rotvec_quat,
    unit_quat,
    wrap_angle,
)
from .heading import MotionResult, Unavailable
from .stationary import gnss_velocity, runs

#: horizontal speed from which the in-motion alignment counts the vehicle as moving, m/s
MOTION_MIN_SPEED = 1.0
#: in-motion alignment is reported once its heading sigma stays below this for MOTION_HOLD_S
MOTION_TARGET_SIGMA = 5.0 * DEG
MOTION_HOLD_S = 5.0
#: ... or, failing that, at its best epoch if that is below this
MOTION_MAX_SIGMA = 20.0 * DEG
#: how long after the motion starts the yaw-hypothesis bank runs at most, s
MOTION_MAX_RUN_S = 300.0
#: time-tag uncertainty of GNSS velocity assumed by the in-motion alignment, s
GNSS_TIMING_S = 0.1
#: number of yaw hypotheses in the Gaussian-sum estimator
GSF_HYPOTHESES = 16


@njit(cache=True)
def _level_quat(f_b, c_nb, acc_n, psi):
    """Quaternion with yaw ``psi`` whose tilt puts ``f_b`` minus the known acceleration
    ``acc_n`` (expressed in body through ``c_nb``) along the at-rest specific force."""
    fc = f_b - c_nb.T @ acc_n
    roll = math.atan2(-fc[1], -fc[2])
    pitch = math.atan2(fc[0], math.sqrt(fc[1] * fc[1] + fc[2] * fc[2]))
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    qz = np.array([math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)])
    return quat_multiply(qz, np.array([cr * cp, sr * cp, cr * sp, -sr * sp]))


@njit(cache=True)
def _gsf_kernel(t_imu, gyro, accel, dt, acc_nav, t_gnss, vel_gnss, var_gnss, f0_b, gyro_bias,
                w_ie_n, n_hyp, tilt_sigma0, q_vel, q_tilt, q_yaw):
    """Run a bank of ``n_hyp`` yaw hypotheses over the IMU samples from ``t_gnss[0]``.

    Each hypothesis integrates its own attitude quaternion from the gyros and carries a small
    error-state EKF over (vN, vE, tilt error N, tilt error E, yaw error), on the main filter's
    convention (estimate minus truth, :mod:`.error_model`) with a Joseph-form update,
    predicted with the specific force rotated by its attitude and updated with GNSS horizontal
    velocity; the
    hypotheses are weighted by the likelihood of their innovations. Modelling the tilt errors
    matters: under a constant acceleration a yaw error and a tilt error look alike, and only
    the filter's covariance keeps track of which combination the data has pinned down. No
    assumption links the velocity to the nose direction.

    Each hypothesis starts levelled on ``f0_b`` (specific force at the start) with the initial
    GNSS acceleration ``acc_nav`` compensated through its own yaw; ``tilt_sigma0`` (rad) is the
    initial tilt sigma. Process noise: velocity ``q_vel`` (m/s/sqrt(s)), tilt ``q_tilt`` and
    yaw ``q_yaw`` (rad/sqrt(s)).

    Returns, per GNSS epoch and hypothesis: yaw, yaw variance, log weight, roll, pitch.
    """
    m = len(t_gnss)
    out_yaw = np.full((m, n_hyp), np.nan)
    out_pyy = np.full((m, n_hyp), np.nan)
    out_logw = np.full((m, n_hyp), np.nan)
    out_roll = np.full((m, n_hyp), np.nan)
    out_pitch = np.full((m, n_hyp), np.nan)
    quats = np.zeros((n_hyp, 4))
    x = np.zeros((n_hyp, 2))
    P = np.zeros((n_hyp, 5, 5))
    dv_sum = np.zeros((n_hyp, 3))
    logw = np.full(n_hyp, -math.log(n_hyp))
    i0 = 0
    while i0 < len(t_imu) - 1 and t_imu[i0] < t_gnss[0]:
        i0 += 1
    for k in range(n_hyp):
        psi = 2.0 * math.pi * k / n_hyp - math.pi
        q = _level_quat(f0_b, np.eye(3), np.zeros(3), psi)
        for _ in range(3):
            q = _level_quat(f0_b, quat_to_dcm(q), acc_nav[i0], psi)
        quats[k] = q
        x[k, 0] = vel_gnss[0, 0]
        x[k, 1] = vel_gnss[0, 1]
        P[k, 0, 0] = var_gnss[0, 0]
        P[k, 1, 1] = var_gnss[0, 1]
        P[k, 2, 2] = tilt_sigma0 ** 2
        P[k, 3, 3] = tilt_sigma0 ** 2
        P[k, 4, 4] = (math.pi / n_hyp) ** 2
    j = 1  # next GNSS epoch
    i = i0
    n = len(t_imu)
    t_last = t_gnss[0]
    we0, we1, we2 = w_ie_n[0], w_ie_n[1], w_ie_n[2]
    while i < n and j < m:
        h = dt[i]
        g0, g1, g2 = gyro[i, 0] - gyro_bias[0], gyro[i, 1] - gyro_bias[1], gyro[i, 2] - gyro_bias[2]
        a0, a1, a2 = accel[i, 0], accel[i, 1], accel[i, 2]
        for k in range(n_hyp):
            # in scalars (the hottest loop of alignment: n_hyp per IMU sample): the DCM of the
            # hypothesis (quat_to_dcm), the Earth rate taken out in body axes, the specific
            # force rotated to NED, the attitude advanced by the corrected increment
            qw, qx, qy, qz = quats[k, 0], quats[k, 1], quats[k, 2], quats[k, 3]
            c00 = 1.0 - 2.0 * (qy * qy + qz * qz)
            c01 = 2.0 * (qx * qy - qw * qz)
            c02 = 2.0 * (qx * qz + qw * qy)
            c10 = 2.0 * (qx * qy + qw * qz)
            c11 = 1.0 - 2.0 * (qx * qx + qz * qz)
            c12 = 2.0 * (qy * qz - qw * qx)
            c20 = 2.0 * (qx * qz - qw * qy)
            c21 = 2.0 * (qy * qz + qw * qx)
            c22 = 1.0 - 2.0 * (qx * qx + qy * qy)
            w0 = g0 - (c00 * we0 + c10 * we1 + c20 * we2)
            w1 = g1 - (c01 * we0 + c11 * we1 + c21 * we2)
            w2 = g2 - (c02 * we0 + c12 * we1 + c22 * we2)
            dv0 = (c00 * a0 + c01 * a1 + c02 * a2) * h
            dv1 = (c10 * a0 + c11 * a1 + c12 * a2) * h
            dv2 = (c20 * a0 + c21 * a1 + c22 * a2) * h
            e0, e1, e2, e3 = rotvec_quat(w0 * h, w1 * h, w2 * h)
            m0, m1, m2, m3 = quat_product(qw, qx, qy, qz, e0, e1, e2, e3)
            quats[k, 0], quats[k, 1], quats[k, 2], quats[k, 3] = unit_quat(m0, m1, m2, m3)
            x[k, 0] += dv0
            x[k, 1] += dv1
            dv_sum[k, 0] += dv0
            dv_sum[k, 1] += dv1
            dv_sum[k, 2] += dv2
        if i + 1 >= n or t_imu[i + 1] > t_gnss[j]:
            big_t = t_imu[i] - t_last
            t_last = t_imu[i]
            for k in range(n_hyp):
                # Transition over the interval. Error state dx = (dvN, dvE, psiN, psiE, psiD),
                # estimate minus truth with C_est = (I + [psi x]) C_true as in error_model:
                # d(dv)/dt = -[f_n x] psi, so dv += psi x sum(dv) (exact over the interval,
                # since the velocity errors do not feed back into the attitude errors).
                F = np.eye(5)
                d = dv_sum[k]
                F[0, 3] = d[2]
                F[0, 4] = -d[1]
                F[1, 2] = -d[2]
                F[1, 4] = d[0]
                Pk = F @ P[k] @ F.T
                Pk[0, 0] += q_vel * q_vel * big_t
                Pk[1, 1] += q_vel * q_vel * big_t
                Pk[2, 2] += q_tilt * q_tilt * big_t
                Pk[3, 3] += q_tilt * q_tilt * big_t
                Pk[4, 4] += q_yaw * q_yaw * big_t
                dv_sum[k, :] = 0.0
                # measurement: y = predicted - measured = H dx + noise, H = [I2 0]
                y = np.array([x[k, 0] - vel_gnss[j, 0], x[k, 1] - vel_gnss[j, 1]])
                R = np.array([[var_gnss[j, 0], 0.0], [0.0, var_gnss[j, 1]]])
                S = Pk[:2, :2] + R
                det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
                s_inv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
                K = np.ascontiguousarray(Pk[:, :2]) @ s_inv
                dx = K @ y
                ikh = np.eye(5)
                ikh[:, :2] -= K
                Pn = ikh @ Pk @ ikh.T + K @ R @ K.T  # Joseph form
                P[k] = 0.5 * (Pn + Pn.T)
                # feedback: the estimate minus its error; C_true = exp(-[psi x]) C_est
                x[k, 0] -= dx[0]
                x[k, 1] -= dx[1]
                qc = quat_from_rotvec(-dx[2:5])
                quats[k] = quat_normalize(quat_multiply(qc, quats[k]))
                md = y @ s_inv @ y
                logw[k] += -0.5 * md - 0.5 * math.log(det)
            lmax = logw.max()
            tot = 0.0
            for k in range(n_hyp):
                tot += math.exp(logw[k] - lmax)
            for k in range(n_hyp):
                logw[k] = max(logw[k] - lmax - math.log(tot), math.log(1e-6))
            for k in range(n_hyp):
                q = quats[k]
                out_yaw[j, k] = math.atan2(2.0 * (q[0] * q[3] + q[1] * q[2]),
                                           1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]))
                out_roll[j, k] = math.atan2(2.0 * (q[0] * q[1] + q[2] * q[3]),
                                            1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
                out_pitch[j, k] = math.asin(max(-1.0, min(1.0, 2.0 * (q[0] * q[2] - q[3] * q[1]))))
                out_pyy[j, k] = P[k, 4, 4]
                out_logw[j, k] = logw[k]
            j += 1
        i += 1
    return out_yaw, out_pyy, out_logw, out_roll, out_pitch


def motion_alignment(imu: ImuData, gnss: GnssData | None, t_start: float,
                     gyro_bias: np.ndarray, gyro_bias_sigma: float, lat: float,
                     imu_model: ImuModel, gyro_noise: float | None,
                     accept_wide: bool = False) -> MotionResult:
    """Attitude at a moving epoch from the Gaussian sum of yaw hypotheses (see _gsf_kernel).

    ``gyro_bias`` (rad/s) is removed from the gyros; ``gyro_bias_sigma`` (rad/s) is what is
    left unknown of it (the preset sigma when no stationary window measured it). The bank
    starts a few seconds before the GNSS speed first exceeds ``MOTION_MIN_SPEED``. When it
    never holds a heading sigma below
    ``MOTION_MAX_SIGMA`` it raises, unless ``accept_wide``: then its best epoch is returned with
    its honest, wide sigma (a start for a filter that lets later motion decide).
    """
    gv = gnss_velocity(gnss) if gnss is not None else None
    if gv is None:
        raise Unavailable("no GNSS velocity for in-motion alignment")
    t_g, v_g, s_g = gv
    speed_h = np.hypot(v_g[:, 0], v_g[:, 1])
    # slower than this, GNSS velocity noise swamps the accelerations the bank feeds on (a
    # 0.3 m/s rover gave a confident wrong heading): the course over ground serves those
    moving = np.flatnonzero((t_g >= t_start) & (speed_h > MOTION_MIN_SPEED))
    if not len(moving):
        raise Unavailable(f"GNSS shows no motion above {MOTION_MIN_SPEED} m/s after "
                          f"t={t_start:.1f} s")
    t_move = t_g[moving[0]]
    # start a few seconds before the motion (the hypotheses need no motion to start) or at t_start
    sel = (t_g >= max(t_start, t_move - 5.0, imu.time_s[0])) & (t_g <= t_move + MOTION_MAX_RUN_S)
    sel &= t_g <= imu.time_s[-1]
    t_gs, v_gs, s_gs = t_g[sel], v_g[sel], s_g[sel]
    if len(t_gs) < 5:
        raise Unavailable("fewer than 5 GNSS epochs overlap the IMU during the motion")
    i0 = max(int(np.searchsorted(imu.time_s, t_gs[0])) - 1, 0)
    i1 = int(np.searchsorted(imu.time_s, t_gs[-1])) + 1
    # the rates of the bank's samples only (not the whole log's)
    rows = slice(i0, i1)
    t_i, dt_i, (g_i, a_i) = imu.time_s[rows], imu.sample_intervals(rows), imu.rates(rows)
    # GNSS acceleration over about one second, for the tilt correction of the AHRS
    span = max(1, int(round(0.5 / max(np.median(np.diff(t_gs)), 1e-3))))
    idx = np.arange(len(t_gs))
    lo, hi = np.maximum(idx - span, 0), np.minimum(idx + span, len(t_gs) - 1)
    acc_g = (v_gs[hi] - v_gs[lo]) / np.maximum(t_gs[hi] - t_gs[lo], 1e-3)[:, None]
    acc_nav = np.stack([np.interp(t_i, t_gs, acc_g[:, k]) for k in range(3)], axis=1)
    # specific force over the first half second, levelled per hypothesis in the kernel
    nf = min(len(a_i), max(1, int(round(0.5 * imu.rate_hz))))
    f0_b = a_i[:nf].mean(axis=0)
    # Process noise. Velocity (m/s/sqrt(s)): accelerometer noise, with a floor for vibration
    # and GNSS timing; tilt and yaw (rad/sqrt(s)): gyro noise plus the unknown gyro bias,
    # whose angle error grows like sigma*t, approximated by a random walk matched at ~30 s.
    q_vel = max(3.0 * imu_model.accel_vrw, 0.3)
    arw = max(gyro_noise or imu_model.gyro_arw, imu_model.gyro_arw)
    q_att = math.sqrt(arw ** 2 + gyro_bias_sigma ** 2 * 30.0)
    tilt_sigma0 = math.hypot(imu_model.accel_bias_sigma / G0, 2.0 * DEG)
    w_ie_n = np.asarray(earth.earth_rate_ned(lat))
    # GNSS velocity is time-tagged to within ~0.1 s on small receivers: under acceleration that
    # is a velocity error the filter must not read as a yaw or tilt error
    var = s_gs[:, :2] ** 2 + (GNSS_TIMING_S * np.abs(acc_g[:, :2])) ** 2
    yaw, pyy, logw, roll, pitch = _gsf_kernel(
        t_i, np.ascontiguousarray(g_i), np.ascontiguousarray(a_i), dt_i, acc_nav, t_gs,
        np.ascontiguousarray(v_gs[:, :2]), np.ascontiguousarray(var), f0_b,
        np.asarray(gyro_bias, dtype=float), w_ie_n, GSF_HYPOTHESES, tilt_sigma0, q_vel, q_att,
        q_att)
    w = np.exp(logw)
    w /= np.nansum(w, axis=1, keepdims=True)
    mean_yaw = np.angle(np.nansum(w * np.exp(1j * yaw), axis=1))
    spread = wrap_angle(yaw - mean_yaw[:, None])
    sig_yaw = np.sqrt(np.nansum(w * (pyy + spread ** 2), axis=1))
    valid = np.isfinite(logw).all(axis=1)
    sig_yaw[~valid] = np.inf
    # the heading is only trusted once the vehicle has moved: some velocity change since start
    dv_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(v_gs[:, :2], axis=0),
                                                            axis=1))])
    good = (sig_yaw < MOTION_TARGET_SIGMA) & (dv_cum > 2.0)
    choice = None
    for a, b in runs(good):
        if t_gs[b - 1] - t_gs[a] >= MOTION_HOLD_S:
            choice = int(np.searchsorted(t_gs, t_gs[a] + MOTION_HOLD_S))
            break
    warns = []
    if choice is None:
        cand = np.where(dv_cum > 2.0, sig_yaw, np.inf)
        best = int(np.argmin(cand))
        if not np.isfinite(cand[best]) or (cand[best] > MOTION_MAX_SIGMA and not accept_wide):
            best_sig = math.degrees(cand[best]) if np.isfinite(cand[best]) else float("inf")
            raise Unavailable(
                f"in-motion alignment did not converge (best heading sigma {best_sig:.0f} deg): "
                "the vehicle did not accelerate or turn enough")
        choice = best
        warns.append(f"in-motion heading sigma is {math.degrees(sig_yaw[best]):.1f} deg (target "
                     f"{math.degrees(MOTION_TARGET_SIGMA):.0f} deg): the motion was gentle"
                     + ("; the filter starts with this wide heading and lets the data decide"
                        if sig_yaw[best] > MOTION_MAX_SIGMA else ""))
    wk = w[choice]
    r = float(np.nansum(wk * roll[choice]))
    p = float(np.nansum(wk * pitch[choice]))
    tilt_spread = math.sqrt(float(np.nansum(wk * ((roll[choice] - r) ** 2
                                                  + (pitch[choice] - p) ** 2))))
    tilt_sig = math.sqrt((imu_model.accel_bias_sigma / G0) ** 2 + (1.0 * DEG) ** 2
                         + tilt_spread ** 2)
    note = (f"in-motion alignment from GNSS velocity: {GSF_HYPOTHESES} yaw hypotheses, "
            f"converged {t_gs[choice] - t_move:.1f} s after the motion started at t={t_move:.1f} s")
    return MotionResult(
        time_s=float(t_gs[choice]),
        euler=np.array([r, p, float(mean_yaw[choice])]),
        euler_sigma=np.array([tilt_sig, tilt_sig, float(sig_yaw[choice])]),
        vel_ned=v_gs[choice].copy(), note=note, warnings=warns,
        span=(float(t_gs[0]), float(t_gs[choice])))
