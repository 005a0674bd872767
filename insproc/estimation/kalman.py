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
from scipy.stats import chi2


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
def symmetrize(P):
    """Make ``P`` exactly symmetric in place (rounding leaves it slightly off)."""
    P[:, :] = 0.5 * (P + P.T)


@njit(cache=True)
def update(P, dx, y, H, R, gate):
    """Gate and apply one measurement, in place on ``P`` and ``dx``.

    ``y`` is predicted minus measured at the nominal state, ``H`` its Jacobian; earlier updates
    of this epoch are in ``dx``. Returns (NIS, accepted, residual, innovation covariance); the
    NIS is NaN when the innovation covariance is singular. The innovation is accepted when its
    normalized square is at most ``gate`` (see :func:`chi2_gate`). Joseph form keeps P
    symmetric positive definite.
    """
    z = y - H @ dx
    pht = P @ H.T
    S = H @ pht + R
    try:
        s_inv = np.linalg.inv(S)
    except Exception:  # numba raises a generic error for a singular matrix
        return np.nan, False, z, S
    nis = z @ s_inv @ z
    if not nis <= gate:
        return nis, False, z, S
    K = pht @ s_inv
    dx += K @ z
    ikh = np.eye(P.shape[0]) - K @ H
    P[:, :] = ikh @ P @ ikh.T + K @ R @ K.T
    symmetrize(P)
    return nis, True, z, S


def chi2_gate(probability: float, dim: int) -> float:
    """NIS threshold that a consistent innovation of ``dim`` components stays under with
    ``probability``."""
    return float(chi2.ppf(probability, dim))
