"""Writing synthetic DataFlash logs (for tests and the reader benchmark), in bulk with numpy.

:func:`build_log` lays out the FMT records and then every data record in time order, each
record encoded through the same structured dtypes the reader decodes with, so that a value
written here reads back scaled exactly as pymavlink would report it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from insproc.readers.dataflash_decode import FMT_LENGTH, FMT_TYPE, HEAD1, HEAD2, MessageFormat, _build_dtype


def message_format(type_id: int, name: str, fmt: str, columns: str) -> MessageFormat:
    """A message layout from its format characters and comma-separated column names."""
    from insproc.readers.dataflash_decode import _numpy_code

    size = sum(np.dtype(_numpy_code(c)[0]).itemsize for c in fmt)
    mf = MessageFormat(type_id, name, size + 3, fmt, columns.split(","))
    _build_dtype(mf)
    if mf.dtype is None:
        raise ValueError(f"cannot encode format {fmt!r} with columns {columns!r}")
    return mf


FMT_FORMAT = MessageFormat(FMT_TYPE, "FMT", FMT_LENGTH, "BBnNZ",
                           ["Type", "Length", "Name", "Format", "Columns"])
_build_dtype(FMT_FORMAT)


def encode(mf: MessageFormat, values: dict) -> np.ndarray:
    """``(N, length)`` uint8 records of message ``mf``; ``values`` maps column -> scalar or
    (N,) array in the units pymavlink reports (scaled columns are divided back and rounded).
    Columns left out are written as zero."""
    n = max((np.size(v) for v in values.values()), default=1)
    head = np.dtype([("h1", "u1"), ("h2", "u1"), ("id", "u1"), ("payload", mf.dtype)])
    rec = np.zeros(n, dtype=head)
    rec["h1"], rec["h2"], rec["id"] = HEAD1, HEAD2, mf.type_id
    for col, v in values.items():
        field = rec["payload"][col]
        v = np.asarray(v)
        if col in mf.scales:
            v = np.round(v / mf.scales[col])
        elif field.dtype.kind in "iu":
            v = np.round(v)
        field[...] = v
    return rec.view(np.uint8).reshape(n, mf.length)


def fmt_record(mf: MessageFormat) -> np.ndarray:
    """The FMT record that declares ``mf``."""
    return encode(FMT_FORMAT, {"Type": mf.type_id, "Length": mf.length,
                               "Name": mf.name.encode(), "Format": mf.format.encode(),
                               "Columns": ",".join(mf.columns).encode()})


@njit(cache=True)
def _scatter(out, block, positions):
    width = block.shape[1]
    for k in range(block.shape[0]):
        p = positions[k]
        for j in range(width):
            out[p + j] = block[k, j]


def build_log(streams: list[tuple[MessageFormat, dict, np.ndarray]]) -> bytes:
    """A whole DataFlash file: FMT records first, then all records ordered by time.

    ``streams`` holds ``(format, values, time_s)``; ``time_s`` orders the records (the
    TimeUS/TimeMS columns must be part of ``values``).
    """
    fmts = [fmt_record(FMT_FORMAT)] + [fmt_record(mf) for mf, _, _ in streams]
    header = np.concatenate([f.ravel() for f in fmts])
    blocks = [encode(mf, values) for mf, values, _ in streams]
    times = np.concatenate([np.broadcast_to(t, (len(b),)) for (_, _, t), b in
                            zip(streams, blocks)])
    lengths = np.concatenate([np.full(len(b), b.shape[1]) for b in blocks])
    which = np.concatenate([np.full(len(b), i) for i, b in enumerate(blocks)])
    order = np.argsort(times, kind="stable")
    start = np.empty(len(order), dtype=np.int64)
    start[order] = np.concatenate([[0], np.cumsum(lengths[order])[:-1]]) + len(header)
    out = np.empty(len(header) + int(lengths.sum()), dtype=np.uint8)
    out[:len(header)] = header
    for i, b in enumerate(blocks):
        _scatter(out, b, start[which == i])
    return out.tobytes()
