"""Conversion of results to plain JSON types (for summary.json, `info --json`, `diagnose --json`)."""

from __future__ import annotations

import math

import numpy as np


def to_json(obj):
    """Plain JSON types: numpy scalars and arrays converted, NaN and infinities become None,
    bytes decoded, anything else (paths, dates) as its string."""
    if isinstance(obj, dict):
        return {str(k): to_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_json(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, bytes):
        return obj.decode("utf-8", "replace")
    return str(obj)
