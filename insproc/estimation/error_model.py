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

    d(dr)/dt   = F_rr dr + dv
    d(dv)/dt   = F_vr dr + F_vv dv - [f_n x] psi - C delta_b_a - C diag(f_b) delta_s_a + w_v
    d(psi)/dt  = F_pr dr + F_pv dv - [w_in x] psi - C delta_b_g - C diag(w_b) delta_s_g + w_psi
    d(db)/dt   = -db / tau + w_b

Covariance propagation runs at a lower rate than the IMU: increments are accumulated over
sub-steps of at most ``max_step`` seconds (0.05 s by default), F is evaluated once per sub-step
with the mean specific force and rate, and the transition is the second-order series
``I + F T + (F T)^2 / 2``. The error dynamics are slow compared with 20 Hz (their fastest time
constants, attitude coupling through specific force, are seconds), so this costs no measurable
accuracy (see tests/test_ekf.py, which compares with a 2 ms step) while the mechanization keeps
every sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..config import ImuModel
from ..nav.attitude import quat_product, quat_to_dcm, rotvec_quat
from ..nav.earth import E2, A, gravity
from ..nav.strapdown import strapdown_step

#: time constant of the low-pass on the specific force used in the dynamics matrix, s
FORCE_SMOOTHING_S = 0.3
#: noise level of that low-passed specific force, horizontally (see propagate), m/s^2
HORIZONTAL_FORCE_NOISE_M_S2 = 0.1

POS, VEL, ATT, BA, BG, SA, SG = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                 slice(12, 15), slice(15, 18), slice(18, 21))
N_CORE = 15
IMU_CORR_SIZE = 12


@dataclass
class AuxState:
    """One scalar auxiliary error state of an aiding sensor (e.g. a barometer bias)."""

    name: str
    sigma0: float  #: initial 1-sigma
    tau_s: float  #: correlation time; inf for a random walk
    psd: float  #: driving noise power spectral density, unit^2/s
    unit: str = ""  #: SI unit of the state ("" for dimensionless), for the output columns


@dataclass
class StateLayout:
    """Which error states a run estimates, and where they sit in the state vector."""

    scale_factors: bool = False
    aux: list[AuxState] = field(default_factory=list)

    @property
    def n_imu(self) -> int:
        return N_CORE + (6 if self.scale_factors else 0)

    @property
    def size(self) -> int:
        return self.n_imu + len(self.aux)

    def aux_index(self, name: str) -> int:
        for i, a in enumerate(self.aux):
            if a.name == name:
                return self.n_imu + i
        raise KeyError(name)


def noise_vector(imu: ImuModel, layout: StateLayout) -> np.ndarray:
    """Packed process-noise parameters for :func:`propagate`.

    ``[vrw^2, arw^2, accel-bias psd, gyro-bias psd, 1/tau_a, 1/tau_g, then per aux state:
    1/tau, psd]`` (an infinite tau gives 1/tau = 0: random walk).
    """
    v = [imu.accel_vrw**2, imu.gyro_arw**2, imu.accel_bias_driving_psd(),
         imu.gyro_bias_driving_psd(), 1.0 / imu.accel_bias_tau_s, 1.0 / imu.gyro_bias_tau_s]
    for a in layout.aux:
        v += [1.0 / a.tau_s, a.psd]
    return np.array(v, dtype=float)


def initial_covariance(layout: StateLayout, pos_sigma, vel_sigma, att_sigma, imu: ImuModel,
                       accel_bias_sigma=None, gyro_bias_sigma=None) -> np.ndarray:
    """Diagonal initial covariance from 1-sigma values (NED m, m/s, rad nav frame, SI)."""
    d = np.zeros(layout.size)
    d[POS] = np.broadcast_to(pos_sigma, 3)
    d[VEL] = np.broadcast_to(vel_sigma, 3)
    d[ATT] = np.broadcast_to(att_sigma, 3)
    d[BA] = imu.accel_bias_sigma if accel_bias_sigma is None else accel_bias_sigma
    d[BG] = imu.gyro_bias_sigma if gyro_bias_sigma is None else gyro_bias_sigma
    if layout.scale_factors:
        d[SA] = imu.accel_scale_sigma
        d[SG] = imu.gyro_scale_sigma
    for i, a in enumerate(layout.aux):
        d[layout.n_imu + i] = a.sigma0
    return np.diag(d**2)


@njit(cache=True)
def _corrected(dtheta, dvel, dt, corr, out_dth, out_dv):
    for j in range(3):
        out_dth[j] = (dtheta[j] - corr[3 + j] * dt) / (1.0 + corr[9 + j])
        out_dv[j] = (dvel[j] - corr[j] * dt) / (1.0 + corr[6 + j])


@njit(cache=True)
def fill_dynamics(F, nav, f_n, w_b, noise, n_imu, scale, earth_rate):
    """Write the continuous error-dynamics matrix for the state at ``nav`` into ``F``.

    ``f_n``: specific force (m/s^2, NED), smoothed (see :func:`propagate`); ``w_b``: mean
    corrected rate (rad/s, body); ``earth_rate``: Earth's rotation rate (rad/s) of the run.
    """
    F[:, :] = 0.0
    lat, h = nav[0], nav[2]
    vn, ve, vd = nav[3], nav[4], nav[5]
    sl, cl = np.sin(lat), np.cos(lat)
    tl = sl / cl
    w = 1.0 - E2 * sl * sl
    r_n = A / np.sqrt(w) + h
    r_m = A * (1.0 - E2) / (w * np.sqrt(w)) + h
    g = gravity(lat, h)
    c = quat_to_dcm(nav[6:10])
    f_b = c.T @ f_n

    w_ie = np.array([earth_rate * cl, 0.0, -earth_rate * sl])
    w_en = np.array([ve / r_n, -vn / r_m, -ve * tl / r_n])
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

    # position
    F[0, 0] = -vd / r_m
    F[0, 2] = vn / r_m
    F[1, 0] = ve * tl / r_n
    F[1, 1] = -(vd + vn * tl) / r_n
    F[1, 2] = ve / r_n
    for i in range(3):
        F[i, 3 + i] = 1.0

    # velocity
    v_x = np.array([[0.0, -vd, ve], [vd, 0.0, -vn], [-ve, vn, 0.0]])
    F[3:6, 0:3] = v_x @ (2.0 * a_ie_r + a_en_r)
    F[5, 2] += 2.0 * g / np.sqrt(r_m * r_n)
    wc = 2.0 * w_ie + w_en
    F[3:6, 3:6] = v_x @ a_en_v - np.array(
        [[0.0, -wc[2], wc[1]], [wc[2], 0.0, -wc[0]], [-wc[1], wc[0], 0.0]])
    F[3:6, 6:9] = -np.array(
        [[0.0, -f_n[2], f_n[1]], [f_n[2], 0.0, -f_n[0]], [-f_n[1], f_n[0], 0.0]])
    F[3:6, 9:12] = -c

    # attitude
    F[6:9, 0:3] = -(a_ie_r + a_en_r)
    F[6:9, 3:6] = -a_en_v
    F[6:9, 6:9] = -np.array(
        [[0.0, -w_in[2], w_in[1]], [w_in[2], 0.0, -w_in[0]], [-w_in[1], w_in[0], 0.0]])
    F[6:9, 12:15] = -c

    # sensor errors
    for i in range(3):
        F[9 + i, 9 + i] = -noise[4]
        F[12 + i, 12 + i] = -noise[5]
    if scale:
        for j in range(3):
            F[3:6, 15 + j] = -c[:, j] * f_b[j]
            F[6:9, 18 + j] = -c[:, j] * w_b[j]
    n_aux = F.shape[0] - n_imu
    for i in range(n_aux):
        F[n_imu + i, n_imu + i] = -noise[6 + 2 * i]


@njit(cache=True)
def _noise_diag(n, noise, n_imu):
    q = np.zeros(n)
    for i in range(3):
        q[3 + i] = noise[0]
        q[6 + i] = noise[1]
        q[9 + i] = noise[2]
        q[12 + i] = noise[3]
    for i in range(n - n_imu):
        q[n_imu + i] = noise[7 + 2 * i]
    return q


@njit(cache=True)
def propagate(nav, corr, dtheta, dvel, dt, i0, i1, P, phi_out, noise, max_step, n_imu, scale,
              gap, f_smooth, earth_rate, q_scale=1.0):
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
    """
    n = P.shape[0]
    eye = np.eye(n)
    phi_out[:, :] = eye
    F = np.zeros((n, n))
    qdiag = _noise_diag(n, noise, n_imu)
    # a boost says how far the INS may have drifted: velocity and attitude random walk, not the
    # sensor biases (free biases would wander to absurd values) nor the aiding sensors' states
    for i in range(3, 9):
        qdiag[i] *= q_scale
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
                P[3 + j, 3 + j] += (gap[1] * dt[k]) ** 2
                P[6 + j, 6 + j] += (gap[2] * dt[k]) ** 2
        if sum_t >= max_step or k == i1 - 1:
            f_now = quat_to_dcm(nav[6:10]) @ (sum_dv / sum_t)
            if np.isnan(f_smooth[0]):
                f_smooth[:] = f_now
            else:
                f_smooth += (f_now - f_smooth) * (sum_t / (FORCE_SMOOTHING_S + sum_t))
            # horizontal specific force at the level of its own noise is no acceleration the
            # filter may learn heading from: shrink it towards zero (0.5 m/s^2 keeps 96 %,
            # 0.2 m/s^2 80 %, 0.02 m/s^2 4 %)
            h2 = f_smooth[0] * f_smooth[0] + f_smooth[1] * f_smooth[1]
            shrink = h2 / (h2 + HORIZONTAL_FORCE_NOISE_M_S2 * HORIZONTAL_FORCE_NOISE_M_S2)
            f_used[0] = f_smooth[0] * shrink
            f_used[1] = f_smooth[1] * shrink
            f_used[2] = f_smooth[2]
            fill_dynamics(F, nav, f_used, sum_dth / sum_t, noise, n_imu, scale, earth_rate)
            ft = F * sum_t
            phi = eye + ft + 0.5 * (ft @ ft)
            # trapezoidal discretisation of the white process noise
            qd = phi * qdiag
            qd = 0.5 * (qd @ phi.T + np.diag(qdiag)) * sum_t
            P[:, :] = phi @ P @ phi.T + qd
            phi_out[:, :] = phi @ phi_out
            sum_dth[:] = 0.0
            sum_dv[:] = 0.0
            sum_t = 0.0
    # keep P exactly symmetric
    P[:, :] = 0.5 * (P + P.T)


@njit(cache=True)
def apply_correction(nav, corr, aux, dx, n_imu, scale):
    """Feed the estimated error ``dx`` (estimate minus truth) back into the nominal state."""
    lat, h = nav[0], nav[2]
    sl = np.sin(lat)
    w = 1.0 - E2 * sl * sl
    r_n = A / np.sqrt(w) + h
    r_m = A * (1.0 - E2) / (w * np.sqrt(w)) + h
    nav[0] = lat - dx[0] / r_m
    nav[1] = nav[1] - dx[1] / (r_n * np.cos(lat))
    nav[2] = h + dx[2]
    nav[3] -= dx[3]
    nav[4] -= dx[4]
    nav[5] -= dx[5]
    # C_true = exp(-[psi x]) C_est: left-multiply the quaternion by the inverse error rotation
    e0, e1, e2, e3 = rotvec_quat(-dx[6], -dx[7], -dx[8])
    m0, m1, m2, m3 = quat_product(e0, e1, e2, e3, nav[6], nav[7], nav[8], nav[9])
    norm = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
    if m0 < 0.0:
        norm = -norm
    nav[6], nav[7], nav[8], nav[9] = m0 / norm, m1 / norm, m2 / norm, m3 / norm
    for j in range(6):
        corr[j] -= dx[9 + j]
    if scale:
        for j in range(6):
            corr[6 + j] -= dx[15 + j]
    for j in range(aux.shape[0]):
        aux[j] -= dx[n_imu + j]
