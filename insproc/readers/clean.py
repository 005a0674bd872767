"""Checks every reader applies to time-stamped records: finite, strictly increasing times."""

from __future__ import annotations

import numpy as np

from ..log import Log


def clean_time(rows: np.ndarray, log: Log, what: str, time_col: int = 0) -> np.ndarray:
    """Drop rows whose time is not finite, duplicated, or goes backwards; count each in ``log``.

    ``rows`` is a 2-D array with time in column ``time_col``. Returns the kept rows, sorted by
    time only when the file was merely out of order (each reversal is reported).
    """
    t = rows[:, time_col]
    finite = np.isfinite(t)
    if not finite.all():
        log.note_dropped(f"{what}: non-finite time", int((~finite).sum()))
        rows, t = rows[finite], t[finite]
    if len(t) < 2:
        return rows
    d = np.diff(t)
    backwards = int((d < 0).sum())
    if backwards:
        log.warnings.append(f"{what}: time goes backwards {backwards} time(s); records sorted")
        order = np.argsort(t, kind="stable")
        rows, t = rows[order], t[order]
        d = np.diff(t)
    dup = np.concatenate([[False], d == 0])
    if dup.any():
        log.note_dropped(f"{what}: duplicated time stamp", int(dup.sum()))
        rows = rows[~dup]
    return rows
