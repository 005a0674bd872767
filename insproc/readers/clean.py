"""Checks every reader applies to time-stamped records: finite, strictly increasing times."""

from __future__ import annotations

import numpy as np

from ..log import Log


def clean_time(rows: np.ndarray, log: Log, what: str, time_col: int = 0) -> np.ndarray:
    """Drop rows whose time is not finite, duplicated, or goes backwards; count each in ``log``.

    ``rows`` is a 2-D array with time in column ``time_col``. Returns the kept rows, sorted by
    time only when the file was merely out of order (each reversal is reported).
    """
    keep = kept_rows(rows[:, time_col], log, what)
    return rows if keep is None else rows[keep]


def kept_rows(t: np.ndarray, log: Log, what: str) -> np.ndarray | None:
    """The row indices :func:`clean_time` keeps for the times ``t``, in their new order, or
    None when every row stays where it is (the usual case: no copy of the data is needed)."""
    keep = None
    finite = np.isfinite(t)
    if not finite.all():
        log.note_dropped(f"{what}: non-finite time", int((~finite).sum()))
        keep = np.flatnonzero(finite)
        t = t[keep]
    if len(t) < 2:
        return keep
    d = np.diff(t)
    backwards = int((d < 0).sum())
    if backwards:
        log.warnings.append(f"{what}: time goes backwards {backwards} time(s); records sorted")
        order = np.argsort(t, kind="stable")
        keep = order if keep is None else keep[order]
        t = t[order]
        d = np.diff(t)
    dup = np.concatenate([[False], d == 0])
    if dup.any():
        log.note_dropped(f"{what}: duplicated time stamp", int(dup.sum()))
        keep = np.flatnonzero(~dup) if keep is None else keep[~dup]
    return keep
