"""Error-state model of the strapdown INS: state layout, continuous dynamics, discretisation,
and the compiled kernel that mechanizes the IMU between filter epochs while propagating the
error covariance.

Error state (estimate minus truth), in this order::

    0:3    position error, NED metres
    3:6    velocity error, NED m/s
    6:9    attitude error psi, rad: C_est = (I + [psi x]) C_true (navigation frame)
    9:12   accelerometer bias error, m/s^2
    12:15  gyro bias error, rad/s
    15:18  accelerometer scale-factor error (optional)
    18:21  gyro scale-factor error (optional)
    ...    auxiliary states of aiding sensors (each a first-order Gauss-Markov or random walk)

IMU corrections are ``[b_a (3), b_g (3), s_a (3), s_g (3)]``; corrected increments are
``(raw - b dt) / (1 + s)``. With ``delta_f = -delta_b_a - diag(f) delta_s_a`` (and likewise for
the gyro) the continuous error dynamics are (phi-angle form, Schuler loop included):

    (E1) d(dr)/dt  = F_rr dr + dv
    (E2) d(dv)/dt  = F_vr dr + F_vv dv - [f_n x] psi - C delta_b_a - C diag(f_b) delta_s_a + w_v
    (E3) d(psi)/dt = F_pr dr + F_pv dv - [w_in x] psi - C delta_b_g - C diag(w_b) delta_s_g
                     + w_psi
    (E4) d(db)/dt  = -db / tau + w_b

(the local-navigation-frame error equations of Groves, *Principles of GNSS, Inertial, and
Multisensor Integrated Navigation Systems*, 2nd ed., 2013, section 14.2.4, in the psi-angle
form and with this module's estimate-minus-truth sign; :func:`fill_dynamics` names the equation
of each block). The state indices are the named constants of :mod:`.state_index`.

Covariance propagation runs at a lower rate than the IMU: increments are accumulated over
sub-steps of at most ``max_step`` seconds (0.05 s by default), F is evaluated once per sub-step
with the mean specific force and rate, and the transition is the second-order series
``I + F T + (F T)^2 / 2``. The error dynamics are slow compared with 20 Hz (their fastest time
constants, attitude coupling through specific force, are seconds), so this costs no measurable
accuracy (see tests/test_ekf.py, which compares with a 2 ms step) while the mechanization keeps
every sample.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..config import ImuModel
from ..nav.attitude import quat_product, quat_to_dcm, rotvec_quat, unit_quat
from ..nav.earth import gravity, radii, transport_rate_ned
from ..nav.strapdown import strapdown_step
from .kalman import discretise_predict, predict, symmetrize
from .state_index import (  # noqa: F401  (AuxState, StateLayout, slices: re-exported)
    ATT,
    BA,
    BG,
    CORR_BA,
    CORR_BG,
    CORR_SA,
    CORR_SG,
    ERR_ATT,
    ERR_BA,
    ERR_BG,
    ERR_POS,
    ERR_SA,
    ERR_SG,
    ERR_VEL,
    IMU_CORR_SIZE,
    N_CORE,
    NAV_H,
    NAV_LAT,
    NAV_LON,
    NAV_QUAT,
    NAV_VEL,
    NOISE_ARW2,
    NOISE_BA_INV_TAU,
    NOISE_BA_PSD,
    NOISE_BG_INV_TAU,
    NOISE_BG_PSD,
    NOISE_VRW2,
    POS,
    SA,
    SG,
    VEL,
    AuxState,
    KernelLayout,
    StateLayout,
    noise_aux_inv_tau,
    noise_aux_psd,
)

#: time constant of the low-pass on the specific force used in the dynamics matrix, s
FORCE_SMOOTHING_S = 0.3
#: noise level of that low-passed specific force, horizontally (see propagate), m/s^2
HORIZONTAL_FORCE_NOISE_M_S2 = 0.1


def noise_vector(imu: ImuModel, layout: StateLayout) -> np.ndarray:
    """Packed process-noise parameters for :func:`propagate`, indexed by the ``NOISE_*``
    constants of :mod:`.state_index` (names: ``layout.noise_names()``).

    ``[vrw^2 (x, y, z), arw^2 (x, y, z), accel-bias psd (x, y, z), gyro-bias psd (x, y, z),
    1/tau_a, 1/tau_g, then per aux state: 1/tau, psd]`` (an infinite tau gives 1/tau = 0:
    random walk). The white-noise densities per body axis are ``imu.accel_vrw`` and
    ``imu.gyro_arw`` times ``imu.*_axis_factors``.
    """
    v = np.zeros(len(layout.noise_names()))
    v[NOISE_VRW2:NOISE_VRW2 + 3] = (imu.accel_vrw * np.asarray(imu.accel_vrw_axis_factors)) ** 2
    v[NOISE_ARW2:NOISE_ARW2 + 3] = (imu.gyro_arw * np.asarray(imu.gyro_arw_axis_factors)) ** 2
    v[NOISE_BA_PSD:NOISE_BA_PSD + 3] = imu.accel_bias_driving_psd()
    v[NOISE_BG_PSD:NOISE_BG_PSD + 3] = imu.gyro_bias_driving_psd()
    v[NOISE_BA_INV_TAU] = 1.0 / imu.accel_bias_tau_s
    v[NOISE_BG_INV_TAU] = 1.0 / imu.gyro_bias_tau_s
    for i, a in enumerate(layout.aux):
        v[noise_aux_inv_tau(i)] = 1.0 / a.tau_s
        v[noise_aux_psd(i)] = a.psd
    return v


def initial_covariance(layout: StateLayout, pos_sigma, vel_sigma, att_sigma, imu: ImuModel,
                       accel_bias_sigma=None, gyro_bias_sigma=None) -> np.ndarray:
    """Diagonal initial covariance from 1-sigma values (NED m, m/s, rad nav frame, SI)."""
    d = np.zeros(layout.size)
    d[POS] = np.broadcast_to(pos_sigma, 3)
    d[VEL] = np.broadcast_to(vel_sigma, 3)
    d[ATT] = np.broadcast_to(att_sigma, 3)
    d[BA] = (imu.accel_bias_sigma * np.asarray(imu.accel_bias_axis_factors)
             if accel_bias_sigma is None else accel_bias_sigma)
    d[BG] = (imu.gyro_bias_sigma * np.asarray(imu.gyro_bias_axis_factors)
             if gyro_bias_sigma is None else gyro_bias_sigma)
    if layout.scale_factors:
        d[SA] = imu.accel_scale_sigma
        d[SG] = imu.gyro_scale_sigma
    for i, a in enumerate(layout.aux):
        d[layout.aux_offset + i] = a.sigma0
    return np.diag(d**2)


@njit(cache=True)
def corrected_rate(dtheta, dt, corr, j):
    """Corrected body rate (rad/s) about axis ``j`` over an interval of ``dt`` s."""
    return (dtheta[j] / dt - corr[CORR_BG + j]) / (1.0 + corr[CORR_SG + j])


@njit(cache=True)
def _corrected(dtheta, dvel, dt, corr, out_dth, out_dv):
    for j in range(3):
        out_dth[j] = (dtheta[j] - corr[CORR_BG + j] * dt) / (1.0 + corr[CORR_SG + j])
        out_dv[j] = (dvel[j] - corr[CORR_BA + j] * dt) / (1.0 + corr[CORR_SA + j])


@njit(cache=True)
def fill_dynamics(F, nav, f_n, w_b, noise, lay, earth_rate):
    """Write the continuous error-dynamics matrix for the state at ``nav`` into ``F``.

    ``f_n``: specific force (m/s^2, NED), smoothed (see :func:`propagate`); ``w_b``: mean
    corrected rate (rad/s, body); ``lay``: the run's :class:`.state_index.KernelLayout`;
    ``earth_rate``: Earth's rotation rate (rad/s) of the run.

    The block comments refer to equations (E1)-(E4) of the module docstring.
    """
    F[:, :] = 0.0
    lat, h = nav[NAV_LAT], nav[NAV_H]
    vn, ve, vd = nav[NAV_VEL], nav[NAV_VEL + 1], nav[NAV_VEL + 2]
    sl, cl = np.sin(lat), np.cos(lat)
    tl = sl / cl
    r_m, r_n = radii(lat)
    r_m, r_n = r_m + h, r_n + h  # radii of the curvature at the height
    g = gravity(lat, h)
    c = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4])
    f_b = c.T @ f_n

    w_ie = np.array([earth_rate * cl, 0.0, -earth_rate * sl])
    w_en = transport_rate_ned(lat, h, vn, ve)
    w_in = w_ie + w_en
    # Sensitivities of Earth rate and transport rate to position (dr) and velocity (dv) errors;
    # dlat = dr_N / r_m, dh = -dr_D.
    a_ie_r = np.zeros((3, 3))
    a_ie_r[0, 0] = -earth_rate * sl / r_m
    a_ie_r[2, 0] = -earth_rate * cl / r_m
    a_en_r = np.zeros((3, 3))
    a_en_r[0, 2] = ve / r_n**2
    a_en_r[1, 2] = -vn / r_m**2
    a_en_r[2, 0] = -ve / (cl * cl) / (r_n * r_m)
    a_en_r[2, 2] = -ve * tl / r_n**2
    a_en_v = np.zeros((3, 3))
    a_en_v[0, 1] = 1.0 / r_n
    a_en_v[1, 0] = -1.0 / r_m
    a_en_v[2, 1] = -tl / r_n

    P, V, T = ERR_POS, ERR_VEL, ERR_ATT
    # (E1) position rows, in NED metres: F_rr (the frame's curvature under velocity) and the
    # identity on the velocity error
    F[P, P] = -vd / r_m
    F[P, P + 2] = vn / r_m
    F[P + 1, P] = ve * tl / r_n
    F[P + 1, P + 1] = -(vd + vn * tl) / r_n
    F[P + 1, P + 2] = ve / r_n
    for i in range(3):
        F[P + i, V + i] = 1.0

    # (E2) velocity rows: Coriolis and transport-rate terms F_vr, F_vv, the gravity gradient
    # (Schuler loop, F_vr[D, D]), -[f_n x] on the attitude error and -C on the accel bias
    v_x = np.array([[0.0, -vd, ve], [vd, 0.0, -vn], [-ve, vn, 0.0]])
    F[V:V + 3, P:P + 3] = v_x @ (2.0 * a_ie_r + a_en_r)
    F[V + 2, P + 2] += 2.0 * g / np.sqrt(r_m * r_n)
    wc = 2.0 * w_ie + w_en
    F[V:V + 3, V:V + 3] = v_x @ a_en_v - np.array(
        [[0.0, -wc[2], wc[1]], [wc[2], 0.0, -wc[0]], [-wc[1], wc[0], 0.0]])
    F[V:V + 3, T:T + 3] = -np.array(
        [[0.0, -f_n[2], f_n[1]], [f_n[2], 0.0, -f_n[0]], [-f_n[1], f_n[0], 0.0]])
    F[V:V + 3, ERR_BA:ERR_BA + 3] = -c

    # (E3) attitude rows: F_pr, F_pv from the rate of the frame, -[w_in x] on the attitude
    # error, -C on the gyro bias
    F[T:T + 3, P:P + 3] = -(a_ie_r + a_en_r)
    F[T:T + 3, V:V + 3] = -a_en_v
    F[T:T + 3, T:T + 3] = -np.array(
        [[0.0, -w_in[2], w_in[1]], [w_in[2], 0.0, -w_in[0]], [-w_in[1], w_in[0], 0.0]])
    F[T:T + 3, ERR_BG:ERR_BG + 3] = -c

    # (E4) sensor errors: first-order Gauss-Markov (or random walk with 1/tau = 0)
    for i in range(3):
        F[ERR_BA + i, ERR_BA + i] = -noise[NOISE_BA_INV_TAU]
        F[ERR_BG + i, ERR_BG + i] = -noise[NOISE_BG_INV_TAU]
    if lay.scale_factors:
        # (E2), (E3): delta_f = -diag(f_b) delta_s_a, delta_w = -diag(w_b) delta_s_g, through C
        for j in range(3):
            F[V:V + 3, ERR_SA + j] = -c[:, j] * f_b[j]
            F[T:T + 3, ERR_SG + j] = -c[:, j] * w_b[j]
    for i in range(lay.n_states - lay.aux_offset):
        F[lay.aux_offset + i, lay.aux_offset + i] = -noise[noise_aux_inv_tau(i)]


@njit(cache=True)
def _noise_diag(noise, lay):
    """Diagonal of the continuous white-noise PSD matrix: velocity and attitude random walk,
    bias driving noise (per body axis: the bias states are in the body frame), aux states'
    driving noise (scale factors: none). The velocity and attitude entries are the x axis's;
    with an anisotropic IMU (:func:`_isotropic` false) :func:`_discretise_anisotropic` rotates
    the per-axis densities into the navigation frame instead."""
    q = np.zeros(lay.n_states)
    for i in range(3):
        q[ERR_VEL + i] = noise[NOISE_VRW2]
        q[ERR_ATT + i] = noise[NOISE_ARW2]
        q[ERR_BA + i] = noise[NOISE_BA_PSD + i]
        q[ERR_BG + i] = noise[NOISE_BG_PSD + i]
    for i in range(lay.n_states - lay.aux_offset):
        q[lay.aux_offset + i] = noise[noise_aux_psd(i)]
    return q


@njit(cache=True)
def _isotropic(noise):
    """True when the accelerometer and gyro white noise are the same on the three axes: then
    their navigation-frame PSD is diagonal whatever the attitude."""
    return (noise[NOISE_VRW2 + 1] == noise[NOISE_VRW2] and noise[NOISE_VRW2 + 2] == noise[NOISE_VRW2]
            and noise[NOISE_ARW2 + 1] == noise[NOISE_ARW2]
            and noise[NOISE_ARW2 + 2] == noise[NOISE_ARW2])


@njit(cache=True)
def _discretise_anisotropic(F, qdiag, noise, c, q_scale, dt, eye):
    """:func:`.kalman.discretise` for white noise given per body axis: the velocity and
    attitude PSD blocks are ``C diag(q_body) C^T`` (``c``: body to NED), full 3x3 blocks; the
    other states keep the diagonal ``qdiag`` (its velocity and attitude entries are ignored).
    ``Phi Q`` is formed from the diagonal part and the two 3x3 blocks (no full product)."""
    ft = F * dt
    phi = eye + ft + 0.5 * (ft @ ft)
    qd_diag = qdiag.copy()
    for i in range(3):
        qd_diag[ERR_VEL + i] = 0.0
        qd_diag[ERR_ATT + i] = 0.0
    qv = np.zeros((3, 3))
    qa = np.zeros((3, 3))
    for j in range(3):
        for k in range(3):
            sv = 0.0
            sa = 0.0
            for m in range(3):
                sv += c[j, m] * noise[NOISE_VRW2 + m] * c[k, m]
                sa += c[j, m] * noise[NOISE_ARW2 + m] * c[k, m]
            qv[j, k] = sv * q_scale
            qa[j, k] = sa * q_scale
    pq = phi * qd_diag
    # the column blocks copied to contiguous arrays first, as numba's '@' would do itself (with
    # a performance warning): the same product, the same numbers
    pq[:, ERR_VEL:ERR_VEL + 3] += np.ascontiguousarray(phi[:, ERR_VEL:ERR_VEL + 3]) @ qv
    pq[:, ERR_ATT:ERR_ATT + 3] += np.ascontiguousarray(phi[:, ERR_ATT:ERR_ATT + 3]) @ qa
    qc = np.diag(qd_diag)
    qc[ERR_VEL:ERR_VEL + 3, ERR_VEL:ERR_VEL + 3] = qv
    qc[ERR_ATT:ERR_ATT + 3, ERR_ATT:ERR_ATT + 3] = qa
    qd = 0.5 * (pq @ phi.T + qc) * dt
    return phi, qd


@njit(cache=True)
def propagate(nav, corr, dtheta, dvel, dt, i0, i1, P, phi_out, noise, max_step, lay,
              gap, f_smooth, earth_rate, q_scale=1.0, shrink_horizontal_force=True):
    """Mechanize IMU samples ``i0 .. i1-1`` and propagate the error covariance over them.

    ``nav`` (nominal navigation state) and ``P`` are updated in place; ``phi_out`` receives the
    transition matrix of the whole interval (for the smoother). ``corr`` holds the current IMU
    corrections. The previous increment for the two-sample algorithm is sample ``i0 - 1``
    corrected with the same estimates (or zero at the very start).

    ``gap = [threshold_s, accel_sigma, rate_sigma]``: an IMU interval longer than the threshold
    is a gap in the data, bridged by one increment that cannot know the motion inside it; the
    velocity and attitude covariance grow by ``(accel_sigma dt)^2`` and ``(rate_sigma dt)^2``
    across it, so the filter does not trust a guess.

    ``earth_rate``: Earth's rotation rate, rad/s, used by the mechanization and by F alike
    (negative for a time-reversed pass, see :func:`insproc.nav.strapdown.integrate`).

    ``q_scale`` multiplies the velocity and attitude process noise over the interval (see
    insproc.estimation.ekf.run_forward's ``noise_boosts``).

    ``f_smooth`` (3, NED m/s^2, in/out; NaN to start afresh) is the specific force the
    dynamics matrix uses: the measured one low-passed with time constant FORCE_SMOOTHING_S,
    and (in the filter loop) pushed by every velocity correction, so that it is the specific
    force of the *corrected* trajectory. The raw measured one would not do: its noise, and
    the horizontal part that an uncorrected bias or tilt leaves in it at rest, look like known
    horizontal accelerations that turn a heading error into velocity error, so the filter would
    "see" its heading while standing still (a consumer IMU claimed 3 deg of heading it could
    not have); at rest the corrected trajectory does not accelerate.
    ``shrink_horizontal_force`` (policy, see :mod:`.policies`): shrink the horizontal part of
    that force towards zero where it is at the level of HORIZONTAL_FORCE_NOISE_M_S2.
    """
    n = P.shape[0]
    eye = np.eye(n)
    phi_out[:, :] = eye
    F = np.zeros((n, n))
    qdiag = _noise_diag(noise, lay)
    iso = _isotropic(noise)
    # a boost says how far the INS may have drifted: velocity and attitude random walk, not the
    # sensor biases (free biases would wander to absurd values) nor the aiding sensors' states
    for i in range(3):
        qdiag[ERR_VEL + i] *= q_scale
        qdiag[ERR_ATT + i] *= q_scale
    dth_c = np.zeros(3)
    dv_c = np.zeros(3)
    prev_dth = np.zeros(3)
    prev_dv = np.zeros(3)
    if i0 > 0:
        _corrected(dtheta[i0 - 1], dvel[i0 - 1], dt[i0 - 1], corr, prev_dth, prev_dv)
    sum_dth = np.zeros(3)
    sum_dv = np.zeros(3)
    f_used = np.zeros(3)
    sum_t = 0.0
    for k in range(i0, i1):
        _corrected(dtheta[k], dvel[k], dt[k], corr, dth_c, dv_c)
        strapdown_step(nav, dth_c, dv_c, prev_dth, prev_dv, dt[k], True, earth_rate)
        prev_dth[:] = dth_c
        prev_dv[:] = dv_c
        sum_dth += dth_c
        sum_dv += dv_c
        sum_t += dt[k]
        if dt[k] > gap[0]:
            for j in range(3):
                P[ERR_VEL + j, ERR_VEL + j] += (gap[1] * dt[k]) ** 2
                P[ERR_ATT + j, ERR_ATT + j] += (gap[2] * dt[k]) ** 2
        if sum_t >= max_step or k == i1 - 1:
            f_now = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4]) @ (sum_dv / sum_t)
            if np.isnan(f_smooth[0]):
                f_smooth[:] = f_now
            else:
                f_smooth += (f_now - f_smooth) * (sum_t / (FORCE_SMOOTHING_S + sum_t))
            # horizontal specific force at the level of its own noise is no acceleration the
            # filter may learn heading from: shrink it towards zero (0.5 m/s^2 keeps 96 %,
            # 0.2 m/s^2 80 %, 0.02 m/s^2 4 %)
            shrink = 1.0
            if shrink_horizontal_force:
                h2 = f_smooth[0] * f_smooth[0] + f_smooth[1] * f_smooth[1]
                shrink = h2 / (h2 + HORIZONTAL_FORCE_NOISE_M_S2 * HORIZONTAL_FORCE_NOISE_M_S2)
            f_used[0] = f_smooth[0] * shrink
            f_used[1] = f_smooth[1] * shrink
            f_used[2] = f_smooth[2]
            fill_dynamics(F, nav, f_used, sum_dth / sum_t, noise, lay, earth_rate)
            if iso:
                phi = discretise_predict(P, F, qdiag, sum_t, eye)
            else:
                phi, qd = _discretise_anisotropic(
                    F, qdiag, noise, quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4]), q_scale, sum_t, eye)
                predict(P, phi, qd)
            phi_out[:, :] = phi @ phi_out
            sum_dth[:] = 0.0
            sum_dv[:] = 0.0
            sum_t = 0.0
    symmetrize(P)


@njit(cache=True)
def apply_correction(nav, corr, aux, dx, n_imu, scale):
    """Feed the estimated error ``dx`` (estimate minus truth) back into the nominal state,
    for a layout with ``n_imu`` INS/IMU states and scale factors when ``scale``."""
    feedback(nav, corr, aux, dx, KernelLayout(dx.shape[0], n_imu, scale))


@njit(cache=True)
def feedback(nav, corr, aux, dx, lay):
    """Feed the estimated error ``dx`` (estimate minus truth) back into the nominal state
    (``lay``: the run's KernelLayout)."""
    lat, h = nav[NAV_LAT], nav[NAV_H]
    r_m, r_n = radii(lat)
    r_m, r_n = r_m + h, r_n + h
    nav[NAV_LAT] = lat - dx[ERR_POS] / r_m
    nav[NAV_LON] = nav[NAV_LON] - dx[ERR_POS + 1] / (r_n * np.cos(lat))
    nav[NAV_H] = h + dx[ERR_POS + 2]
    for j in range(3):
        nav[NAV_VEL + j] -= dx[ERR_VEL + j]
    # C_true = exp(-[psi x]) C_est: left-multiply the quaternion by the inverse error rotation
    q = NAV_QUAT
    e0, e1, e2, e3 = rotvec_quat(-dx[ERR_ATT], -dx[ERR_ATT + 1], -dx[ERR_ATT + 2])
    m0, m1, m2, m3 = quat_product(e0, e1, e2, e3, nav[q], nav[q + 1], nav[q + 2], nav[q + 3])
    nav[q], nav[q + 1], nav[q + 2], nav[q + 3] = unit_quat(m0, m1, m2, m3)
    for j in range(3):
        corr[CORR_BA + j] -= dx[ERR_BA + j]
        corr[CORR_BG + j] -= dx[ERR_BG + j]
    if lay.scale_factors:
        for j in range(3):
            corr[CORR_SA + j] -= dx[ERR_SA + j]
            corr[CORR_SG + j] -= dx[ERR_SG + j]
    for j in range(aux.shape[0]):
        aux[j] -= dx[lay.aux_offset + j]
