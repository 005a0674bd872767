"""A minimal PX4 ULog writer for synthetic test logs (header, formats, info, subscriptions, data)."""

from __future__ import annotations

import struct

import numpy as np

ULOG_HEADER = b"ULog\x01\x12\x35" + b"\x01"
TYPES = {"uint64_t": "Q", "int32_t": "i", "uint32_t": "I", "float": "f", "double": "d",
         "uint8_t": "B", "bool": "?", "uint16_t": "H", "int16_t": "h"}


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(path, topics: dict, info: dict | None = None) -> None:
    """``topics``: key -> (fields, columns[, multi_id]) where fields is a list of (type, name,
    count) and columns maps each field name to an (N,) or (N, count) array; ``timestamp`` (us)
    first. The topic name is the key up to an optional ``#``."""
    out = bytearray(ULOG_HEADER + struct.pack("<Q", 0))
    out += _msg(b"B", bytes(40))  # flag bits: no compat/incompat flags, no appended data
    for key, value in (info or {}).items():
        raw = value.encode()
        k = f"char[{len(raw)}] {key}".encode()
        out += _msg(b"I", struct.pack("<B", len(k)) + k + raw)
    formats = {}
    for key, (fields, *_) in topics.items():
        formats[key.split("#")[0]] = fields
    for name, fields in formats.items():
        spec = "".join(f"{t}[{c}] {n};" if c > 1 else f"{t} {n};" for t, n, c in fields)
        out += _msg(b"F", f"{name}:{spec}".encode())
    for msg_id, (key, (_, _, *multi)) in enumerate(topics.items()):
        out += _msg(b"A", struct.pack("<BH", multi[0] if multi else 0, msg_id)
                    + key.split("#")[0].encode())
    rows = []
    for msg_id, (fields, cols, *_) in enumerate(topics.values()):
        fmt = "<" + "".join(TYPES[t] * c for t, _, c in fields)
        n = len(cols["timestamp"])
        for i in range(n):
            values = []
            for t, fname, c in fields:
                v = np.asarray(cols[fname][i]).reshape(-1)
                values += [int(x) if TYPES[t] in "QiIBHh" else
                           (bool(x) if t == "bool" else float(x)) for x in v[:c]]
            rows.append((int(cols["timestamp"][i]),
                         _msg(b"D", struct.pack("<H", msg_id) + struct.pack(fmt, *values))))
    for _, raw in sorted(rows, key=lambda r: r[0]):
        out += raw
    with open(path, "wb") as fh:
        fh.write(out)
