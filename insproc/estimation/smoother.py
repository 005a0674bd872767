"""Rauch-Tung-Striebel backward pass over the forward run's error-state quantities.

With a closed-loop filter the error state is reset to zero after every correction, so the
smoothed error at epoch k (relative to the forward *posterior* nominal state there) follows from
the one at k+1 shifted to the *prior* nominal of k+1 by the correction ``dx[k+1]`` applied there
(prior nominal minus truth = correction + posterior nominal minus truth):

    C_k     = P+_k Phi_{k+1}^T (P-_{k+1})^-1
    xs_k    = C_k (xs_{k+1} + dx_{k+1})
    Ps_k    = P+_k + C_k (Ps_{k+1} - P-_{k+1}) C_k^T

The smoothed state is the forward posterior nominal corrected by ``xs_k``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .ekf import ForwardRun
from .error_model import feedback


@njit(cache=True)
def rts_backward(p_prior, p_post, phi, dx, xs):
    """Backward pass in place: ``p_post`` becomes the smoothed covariance, ``xs`` (N, n) the
    smoothed error estimate relative to the forward posterior nominal state."""
    n_ep = p_post.shape[0]
    xs[n_ep - 1, :] = 0.0
    for k in range(n_ep - 2, -1, -1):
        p_pred = p_prior[k + 1]
        ct = np.linalg.solve(p_pred, phi[k + 1] @ p_post[k])
        c = ct.T
        xs[k, :] = c @ (xs[k + 1] + dx[k + 1])
        ps = p_post[k] + c @ (p_post[k + 1] - p_pred) @ ct
        p_post[k] = 0.5 * (ps + ps.T)


@njit(cache=True)
def _smoothed_states(nav, corr, aux, xs, sel, lay):
    """The smoothed error ``xs[sel[row]]`` fed back into row ``row`` of ``nav``, ``corr``,
    ``aux`` (the forward posterior nominal states at the output epochs ``sel``), in place."""
    for row in range(len(sel)):
        feedback(nav[row], corr[row], aux[row], xs[sel[row]], lay)


def smooth(run: ForwardRun):
    """Smoothed nominal states and covariances at the output epochs of ``run``.

    Overwrites the store's posterior covariances with smoothed ones (the forward solution must
    have been extracted before). Returns ``(nav, corr, aux, P)`` at the output epochs.
    """
    st = run.store
    xs = np.zeros(st.dx.shape)
    rts_backward(np.asarray(st.p_prior), np.asarray(st.p_post), np.asarray(st.phi),
                 np.asarray(st.dx), xs)
    sel = np.flatnonzero(run.is_output)
    nav = np.array(st.nav[sel])
    corr = np.array(st.corr[sel])
    aux = np.array(st.aux[sel])
    _smoothed_states(nav, corr, aux, xs, sel.astype(np.int64), run.layout.kernel())
    return nav, corr, aux, np.array(st.p_post[sel])
