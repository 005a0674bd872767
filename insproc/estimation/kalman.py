"""The generic Kalman-filter core, apart from the navigation error model: discretisation of a
continuous linear model, the covariance prediction, the gated Joseph-form update.

Nothing here knows what the states are (the error model, :mod:`.error_model`, supplies F and
the noise; the measurement types, :mod:`.measurement_registry`, supply y, H and R). The filter
loop (:mod:`.ekf`) runs the steps in the order of a closed-loop error-state filter: predict
(:func:`discretise`, :func:`predict`) between epochs, then :func:`update` for each
measurement, then feedback of the error estimate into the nominal state
(:func:`.error_model.feedback`) and reset of the error state to zero.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..chisquare import chi2


@njit(cache=True)
def discretise(F, qdiag, dt, eye):
    """Transition matrix and process-noise covariance over ``dt`` seconds of the continuous
    model ``dx/dt = F x + w`` with white noise of PSD ``diag(qdiag)``:
    ``Phi = I + F dt + (F dt)^2 / 2`` (second-order series) and the trapezoidal
    ``Qd = (Phi Q Phi^T + Q) dt / 2``. ``eye`` is the identity of F's size."""
    ft = F * dt
    phi = eye + ft + 0.5 * (ft @ ft)
    qd = phi * qdiag
    qd = 0.5 * (qd @ phi.T + np.diag(qdiag)) * dt
    return phi, qd


@njit(cache=True)
def predict(P, phi, qd):
    """``P <- Phi P Phi^T + Qd`` in place."""
    P[:, :] = phi @ P @ phi.T + qd


@njit(cache=True)
def discretise_predict(P, F, qdiag, dt, eye):
    """:func:`discretise` then :func:`predict` in one step, in place on ``P``; returns Phi.

    With the trapezoidal ``Qd = (Phi Q Phi^T + Q) dt / 2``, ``Phi P Phi^T + Qd`` is
    ``Phi (P + Q dt / 2) Phi^T + Q dt / 2``: one product with Phi fewer per step (the
    covariance step is most of the filter's time)."""
    ft = F * dt
    phi = eye + ft + 0.5 * (ft @ ft)
    half = 0.5 * dt * qdiag
    m = P.copy()
    for i in range(P.shape[0]):
        m[i, i] += half[i]
    P[:, :] = phi @ m @ phi.T
    for i in range(P.shape[0]):
        P[i, i] += half[i]
    return phi


@njit(cache=True)
def symmetrize(P):
    """Make ``P`` exactly symmetric in place (rounding leaves it slightly off)."""
    for i in range(P.shape[0]):
        for j in range(i + 1, P.shape[0]):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m


@njit(cache=True)
def update(P, dx, y, H, R, gate):
    """Gate and apply one measurement, in place on ``P`` and ``dx``.

    ``y`` is predicted minus measured at the nominal state, ``H`` its Jacobian; earlier updates
    of this epoch are in ``dx``. Returns (NIS, accepted, residual, innovation covariance); the
    NIS is NaN when the innovation covariance is singular. The innovation is accepted when its
    normalized square is at most ``gate`` (see :func:`chi2_gate`). Joseph form keeps P
    symmetric positive definite.

    Written as loops over the measurement's few rows, skipping the zeros of ``H`` (most of
    it: a GNSS position row has one to a few non-zero entries), instead of n x n matrix
    products: with n = 15 the products' call overhead, not their arithmetic, was most of the
    filter's update time.
    """
    n, d = P.shape[0], y.shape[0]
    z = y.copy()  # the residual after the earlier updates of the epoch: y - H dx
    pht = np.zeros((n, d))  # P H^T
    for a in range(d):
        for j in range(n):
            h = H[a, j]
            if h != 0.0:
                z[a] -= h * dx[j]
                for i in range(n):
                    pht[i, a] += P[i, j] * h
    S = R.copy()  # H P H^T + R
    for a in range(d):
        for j in range(n):
            h = H[a, j]
            if h != 0.0:
                for b in range(d):
                    S[a, b] += h * pht[j, b]
    try:
        s_inv = np.linalg.inv(S)
    except Exception:  # numba raises a generic error for a singular matrix
        return np.nan, False, z, S
    w = s_inv @ z
    nis = 0.0
    for a in range(d):
        nis += z[a] * w[a]
    if not nis <= gate:
        return nis, False, z, S
    K = np.zeros((n, d))  # P H^T S^-1
    for i in range(n):
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += pht[i, b] * s_inv[b, a]
            K[i, a] = acc
            dx[i] += pht[i, a] * w[a]
    # Joseph form (I - K H) P (I - K H)^T + K R K^T, multiplied out through the measurement's
    # rows (P symmetric, so H P = pht^T): (I - K H) P = P - K pht^T = A, then
    # A (I - K H)^T = A - (A H^T) K^T
    A = P.copy()
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for a in range(d):
                acc += K[i, a] * pht[j, a]
            A[i, j] -= acc
    aht = np.zeros((n, d))  # A H^T
    for a in range(d):
        for j in range(n):
            h = H[a, j]
            if h != 0.0:
                for i in range(n):
                    aht[i, a] += A[i, j] * h
    kr = np.zeros((n, d))  # K R
    for i in range(n):
        for a in range(d):
            for b in range(d):
                kr[i, a] += K[i, b] * R[b, a]
    for i in range(n):
        for j in range(n):
            acc = A[i, j]
            for a in range(d):
                acc += kr[i, a] * K[j, a] - aht[i, a] * K[j, a]
            P[i, j] = acc
    symmetrize(P)
    return nis, True, z, S


def chi2_gate(probability: float, dim: int) -> float:
    """NIS threshold that a consistent innovation of ``dim`` components stays under with
    ``probability``."""
    return float(chi2.ppf(probability, dim))
