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

from .ekf import EpochRows, ForwardRun
from .error_model import feedback

#: epochs smoothed per kernel call; an on-disk store's pages are handed back after each
SMOOTH_BLOCK = 8192


@njit(cache=True)
def rts_backward(p_prior, p_post, phi, dx, xs):
    """Backward pass in place: ``p_post`` becomes the smoothed covariance, ``xs`` (N, n) the
    smoothed error estimate relative to the forward posterior nominal state. The last row of
    each is the start of the pass (already smoothed: zero error at the run's last epoch), so a
    long run can be smoothed in consecutive blocks, from the end, that share one epoch."""
    n_ep = p_post.shape[0]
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


def smooth(run: ForwardRun, covariance_rows: bool = False):
    """Smoothed nominal states and covariances at the output epochs of ``run``.

    Overwrites the store's posterior covariances with smoothed ones (the forward solution must
    have been extracted before). Returns ``(nav, corr, aux, P)`` at the output epochs; with
    ``covariance_rows`` P is an :class:`.ekf.EpochRows` over the store (no copy of every
    matrix; valid until the run is closed).
    """
    st = run.store
    xs = np.zeros(st.dx.shape)  # zero at the last epoch: the smoother starts there
    end = len(xs) - 1  # the last epoch of a block: already smoothed
    while end > 0:
        start = max(end - SMOOTH_BLOCK, 0)
        rts_backward(np.asarray(st.p_prior[start:end + 1]), np.asarray(st.p_post[start:end + 1]),
                     np.asarray(st.phi[start:end + 1]), np.asarray(st.dx[start:end + 1]),
                     xs[start:end + 1])
        st.release()
        end = start
    sel = np.flatnonzero(run.is_output)
    nav = np.array(st.nav[sel])
    corr = np.array(st.corr[sel])
    aux = np.array(st.aux[sel])
    _smoothed_states(nav, corr, aux, xs, sel.astype(np.int64), run.layout.kernel())
    if covariance_rows:
        return nav, corr, aux, EpochRows(st.p_post, sel)
    return nav, corr, aux, np.array(st.p_post[sel])
