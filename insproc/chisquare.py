"""The chi-square quantile and survival function, as ``scipy.stats.chi2`` gives them, without
importing ``scipy.stats``.

``import scipy.stats`` costs about a second of CPU on the 2-core CI machine (it builds every
distribution's docstring), and every ``solve`` paid it for ``chi2.ppf`` alone (the update
gate, the NIS bands, the stationary test). ``scipy.stats.chi2`` evaluates these functions with
``scipy.special`` (``ppf = 2 gammaincinv(df / 2, q)``, ``sf = chdtrc(df, x)``) after its
argument checks; here are the same calls with the same checks, so the numbers are the same to
the bit (``tests/test_chisquare.py`` compares them with scipy.stats over a grid and the edges).

Use: ``from insproc.chisquare import chi2`` in place of ``from scipy.stats import chi2``;
:data:`chi2` has ``ppf(q, df)`` and ``sf(x, df)`` (scalars or arrays, broadcast; loc 0,
scale 1).
"""

from __future__ import annotations

import numpy as np
from scipy import special


def _result(out: np.ndarray):
    return out[()] if out.ndim == 0 else out


class _ChiSquare:
    """``ppf`` and ``sf`` of the chi-square distribution with ``df`` degrees of freedom."""

    @staticmethod
    def ppf(q, df):
        """The ``q`` quantile: 0 at ``q`` = 0, inf at 1, NaN outside [0, 1] or for ``df``
        not positive."""
        q, df = np.broadcast_arrays(np.asarray(q), np.asarray(df))
        valid = df > 0
        inside = valid & (0 < q) & (q < 1)
        out = np.full(q.shape, np.nan)
        out[valid & (q == 0)] = 0.0
        out[valid & (q == 1)] = np.inf
        if np.any(inside):
            # scipy.stats: _ppf * scale + loc, with scale 1 and loc 0
            out[inside] = 2 * special.gammaincinv(df[inside] / 2, q[inside]) * 1.0 + 0.0
        return _result(out)

    @staticmethod
    def sf(x, df):
        """``P(X > x)``: 1 for ``x`` <= 0, NaN for NaN ``x`` or ``df`` not positive."""
        x, df = np.broadcast_arrays(np.asarray(x, dtype=np.promote_types(
            np.asarray(x).dtype, np.float64)), np.asarray(df))
        valid = df > 0
        inside = valid & (0 < x) & (x < np.inf)
        out = np.zeros(x.shape, x.dtype)
        out[~valid | np.isnan(x)] = np.nan
        out[valid & (x <= 0)] = 1.0
        if np.any(inside):
            out[inside] = special.chdtrc(df[inside], x[inside])
        return _result(out)


#: drop-in for ``scipy.stats.chi2``'s ``ppf`` and ``sf``
chi2 = _ChiSquare()
