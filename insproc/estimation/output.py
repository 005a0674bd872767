"""Turn filter states and covariances into :class:`insproc.solution.NavSolution` rows."""

from __future__ import annotations

import numpy as np

from ..nav.attitude import euler_from_quat
from ..solution import NavSolution
from .state_index import (
    ATT,
    BA,
    BG,
    CORR_BA,
    CORR_BG,
    CORR_SA,
    CORR_SG,
    NAV_LAT,
    NAV_QUAT,
    NAV_VEL,
    POS,
    SA,
    SG,
    VEL,
    StateLayout,
)


def attitude_error_to_euler(euler: np.ndarray, p_att: np.ndarray) -> np.ndarray:
    """Covariance of (roll, pitch, yaw) errors from that of the nav-frame attitude error psi.

    A small rotation psi applied in NED changes ZYX angles by ``d = E^-1 psi`` with
    ``E = [z, Rz(yaw) y, Rz(yaw) Ry(pitch) x]`` acting on (dyaw, dpitch, droll).
    """
    pitch, yaw = euler[:, 1], euler[:, 2]
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    n = len(euler)
    e = np.zeros((n, 3, 3))  # columns act on (droll, dpitch, dyaw)
    e[:, :, 0] = np.stack([cy * cp, sy * cp, -sp], axis=-1)
    e[:, :, 1] = np.stack([-sy, cy, np.zeros(n)], axis=-1)
    e[:, 2, 2] = 1.0
    j = np.linalg.inv(e)
    return np.einsum("nij,njk,nlk->nil", j, p_att, j)


#: epochs whose covariances are summarised at a time (a long log's matrices are never copied
#: whole)
COV_BLOCK = 16384


def solution_from_states(label, time_s, nav, corr, aux, P, layout: StateLayout) -> NavSolution:
    """NavSolution from nominal states (N, 10), IMU corrections (N, 12), aux (N, k), P (N, n, n).

    ``P`` is an array or anything whose slices ``P[a:b]`` are (see :class:`.ekf.EpochRows`):
    it is read :data:`COV_BLOCK` epochs at a time."""
    euler = euler_from_quat(nav[:, NAV_QUAT:NAV_QUAT + 4])
    n = len(euler)
    diag = np.empty((n, np.asarray(P[0:1]).shape[-1] if n else layout.size))
    eul_var = np.empty((n, 3))
    pos_cov = np.empty((n, 3, 3))
    for a in range(0, n, COV_BLOCK):
        b = min(a + COV_BLOCK, n)
        p = np.asarray(P[a:b])
        diag[a:b] = np.sqrt(np.maximum(np.einsum("nii->ni", p), 0.0))
        eul_var[a:b] = np.einsum("nii->ni", attitude_error_to_euler(euler[a:b], p[:, ATT, ATT]))
        pos_cov[a:b] = p[:, POS, POS]
    extra, extra_sigma, units = {}, {}, {}
    if layout.scale_factors:
        extra["accel_scale"], extra_sigma["accel_scale"] = corr[:, CORR_SA:CORR_SA + 3], diag[:, SA]
        extra["gyro_scale"], extra_sigma["gyro_scale"] = corr[:, CORR_SG:CORR_SG + 3], diag[:, SG]
        units["accel_scale"] = units["gyro_scale"] = ""
    for i, a in enumerate(layout.aux):
        extra[a.name] = aux[:, i:i + 1]
        units[a.name] = a.unit
        extra_sigma[a.name] = diag[:, layout.aux_offset + i:layout.aux_offset + i + 1]
    return NavSolution(
        label=label, time_s=np.asarray(time_s, float), lla=nav[:, NAV_LAT:NAV_LAT + 3].copy(),
        vel_ned=nav[:, NAV_VEL:NAV_VEL + 3].copy(), euler=euler, pos_sigma_ned=diag[:, POS],
        vel_sigma_ned=diag[:, VEL],
        euler_sigma=np.sqrt(np.maximum(eul_var, 0.0)),
        accel_bias=corr[:, CORR_BA:CORR_BA + 3].copy(), gyro_bias=corr[:, CORR_BG:CORR_BG + 3].copy(),
        accel_bias_sigma=diag[:, BA], gyro_bias_sigma=diag[:, BG],
        pos_cov_ned=pos_cov, extra=extra, extra_sigma=extra_sigma,
        extra_units=units)
