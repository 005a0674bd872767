"""Bulk decoding of ArduPilot DataFlash (``.bin``) records into numpy column arrays.

A DataFlash file is a stream of records ``0xA3 0x95 <type id> <payload>``. Payload layouts are
declared in-band by FMT records (type 128): type id, total record length, name, a format string
of one character per field and the comma-separated column names. The format characters are
pymavlink's (:data:`pymavlink.DFReader.FORMAT_TO_STRUCT`), including the scaled integer codes
(``c``/``C``/``e``/``E`` are hundredths, ``L`` is 1e-7 degrees).

Decoding happens in two vectorized steps instead of pymavlink's per-message loop:

1. :func:`scan_records` (numba) walks the byte stream once, learning record lengths from FMT
   records as it meets them, and returns the offset and type id of every record. Bytes that do
   not start a known record are skipped one at a time until two consecutive valid records are
   found again (resynchronization), and counted.
2. :meth:`DataFlashRecords.columns` gathers all records of one type into a contiguous block
   and views it through a structured numpy dtype built from the FMT format string.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from pymavlink.DFReader import FORMAT_TO_STRUCT

HEAD1, HEAD2 = 0xA3, 0x95
FMT_TYPE = 128
FMT_LENGTH = 89  # header (3) + Type B, Length B, Name 4s, Format 16s, Columns 64s

#: struct code (from pymavlink's table) -> little-endian numpy dtype
_STRUCT_TO_NUMPY = {
    "b": "<i1", "B": "<u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4",
    "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8", "e": "<f2",
    "4s": "S4", "16s": "S16", "64s": "S64",
}


def _numpy_code(fmt_char: str) -> tuple[str, float | None]:
    """numpy dtype and scale factor of one DataFlash format character."""
    if fmt_char == "a":  # int16[32] array, not a string, whatever the struct code says
        return "(32,)<i2", None
    struct_code, scale, _ = FORMAT_TO_STRUCT[fmt_char]
    return _STRUCT_TO_NUMPY[struct_code], scale


@njit(cache=True)
def scan_records(buf):
    """Offsets and type ids of every record in ``buf`` (uint8).

    Returns ``(offsets int64, types uint8, lengths int64[256], skipped_bytes, truncated_bytes)``.
    ``lengths`` holds the record length of every type whose FMT was seen (0 otherwise).
    ``skipped_bytes`` counts bytes that belonged to no record (corruption, unknown types);
    ``truncated_bytes`` the bytes of a final record cut off by the end of the file.
    """
    n = buf.shape[0]
    lengths = np.zeros(256, dtype=np.int64)
    lengths[FMT_TYPE] = FMT_LENGTH
    cap = max(1024, n // 32)
    offsets = np.empty(cap, dtype=np.int64)
    types = np.empty(cap, dtype=np.uint8)
    count = 0
    covered = 0  # bytes inside accepted records
    last_end = 0
    pos = 0
    while pos + 3 <= n:
        if buf[pos] == HEAD1 and buf[pos + 1] == HEAD2:
            t = buf[pos + 2]
            end = pos + lengths[t]
            # accept a record only if another record (or the end of the file) follows it, so
            # that 0xA3 0x95 inside corrupt bytes is not taken for a record start; a good
            # record just before corruption is lost instead (and counted), which is safer
            # than letting garbage values into a sensor stream
            if lengths[t] >= 3 and end <= n and (
                    end + 2 > n or (buf[end] == HEAD1 and buf[end + 1] == HEAD2)):
                if t == FMT_TYPE:
                    new_type = buf[pos + 3]
                    new_len = buf[pos + 4]
                    if new_type != FMT_TYPE and new_len >= 3:
                        lengths[new_type] = new_len
                if count == cap:
                    cap *= 2
                    grown_o = np.empty(cap, dtype=np.int64)
                    grown_t = np.empty(cap, dtype=np.uint8)
                    grown_o[:count] = offsets[:count]
                    grown_t[:count] = types[:count]
                    offsets, types = grown_o, grown_t
                offsets[count] = pos
                types[count] = t
                count += 1
                covered += end - pos
                pos = end
                last_end = end
                continue
        pos += 1
    # a final record cut off by the end of the file: a header (or its first bytes) right
    # after the last good record that declares more bytes than are left
    tail = n - last_end
    truncated = 0
    if tail > 0 and buf[last_end] == HEAD1:
        if tail == 1 or (buf[last_end + 1] == HEAD2 and (
                tail == 2 or lengths[buf[last_end + 2]] > tail)):
            truncated = tail
    skipped = n - covered - truncated
    return offsets[:count], types[:count], lengths, skipped, truncated


@njit(cache=True)
def gather_payloads(buf, offsets, payload_len):
    """Copy the payloads (record bytes after the 3-byte header) at ``offsets`` into one
    contiguous ``(N, payload_len)`` uint8 block."""
    out = np.empty((offsets.shape[0], payload_len), dtype=np.uint8)
    for k in range(offsets.shape[0]):
        start = offsets[k] + 3
        for j in range(payload_len):
            out[k, j] = buf[start + j]
    return out


@dataclass
class MessageFormat:
    """One FMT record: a message layout."""

    type_id: int
    name: str
    length: int  #: whole record, header included, bytes
    format: str
    columns: list[str]
    dtype: np.dtype | None = None  #: payload layout; None when the format cannot be decoded
    scales: dict[str, float] = field(default_factory=dict)


def _cstr(raw: bytes) -> str:
    return raw.split(b"\x00", 1)[0].decode("ascii", "replace")


def _build_dtype(fmt: MessageFormat) -> None:
    if len(fmt.columns) != len(fmt.format):
        return
    names, formats, scales = [], [], {}
    try:
        for ch, col in zip(fmt.format, fmt.columns):
            code, scale = _numpy_code(ch)
            names.append(col)
            formats.append(code)
            if scale is not None:
                scales[col] = scale
        dtype = np.dtype({"names": names, "formats": formats})
    except (KeyError, ValueError):  # unknown format char, duplicated column name
        return
    payload = fmt.length - 3
    if dtype.itemsize > payload:
        return
    if dtype.itemsize < payload:  # trailing padding the format does not describe
        dtype = np.dtype({"names": names, "formats": formats,
                          "offsets": [dtype.fields[n][1] for n in names], "itemsize": payload})
    fmt.dtype, fmt.scales = dtype, scales


class DataFlashRecords:
    """All records of one DataFlash file, located but not yet decoded.

    ``formats`` maps message name -> :class:`MessageFormat`; :meth:`columns` decodes one message
    type into a dict of column arrays (scaled to the units pymavlink reports, e.g. degrees for
    ``L`` latitudes and ``c`` centi-degrees).
    """

    def __init__(self, data: bytes | np.ndarray):
        self.buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes) else data
        offsets, types, _, self.skipped_bytes, self.truncated_bytes = scan_records(self.buf)
        order = np.argsort(types, kind="stable")  # keeps file order within a type
        self._offsets = offsets[order]
        bounds = np.concatenate([[0], np.cumsum(np.bincount(types, minlength=256))])
        self._bounds = bounds
        self.record_count = len(offsets)
        self.formats: dict[str, MessageFormat] = {}
        self.undecodable: list[str] = []
        for raw in self._raw_fields(FMT_TYPE, 86):
            type_id, length = int(raw[0]), int(raw[1])
            fmt = MessageFormat(type_id, _cstr(bytes(raw[2:6])), length,
                                _cstr(bytes(raw[6:22])),
                                [c for c in _cstr(bytes(raw[22:86])).split(",") if c])
            _build_dtype(fmt)
            if fmt.dtype is None:
                self.undecodable.append(fmt.name)
            self.formats[fmt.name] = fmt

    def _type_offsets(self, type_id: int) -> np.ndarray:
        return self._offsets[self._bounds[type_id]:self._bounds[type_id + 1]]

    def _raw_fields(self, type_id: int, payload_len: int) -> np.ndarray:
        return gather_payloads(self.buf, self._type_offsets(type_id), payload_len)

    def count(self, name: str) -> int:
        """Number of records of message ``name`` (0 when absent)."""
        fmt = self.formats.get(name)
        return len(self._type_offsets(fmt.type_id)) if fmt else 0

    def has(self, name: str) -> bool:
        return self.count(name) > 0 and self.formats[name].dtype is not None

    def columns(self, name: str) -> Columns | None:
        """Every column of message ``name`` (decoded lazily, see :class:`Columns`), or
        ``None`` when the log holds no decodable record of that type."""
        if not self.has(name):
            return None
        fmt = self.formats[name]
        block = self._raw_fields(fmt.type_id, fmt.length - 3)
        return Columns(block.view(fmt.dtype)[:, 0], fmt.scales)


class Columns(Mapping):
    """Column name -> values of one message type, each column decoded on first access:
    numbers as float64 scaled to pymavlink's units, strings as ``bytes`` arrays, arrays
    (format ``a``) as int arrays."""

    def __init__(self, records: np.ndarray, scales: dict[str, float]):
        self._records = records
        self._scales = scales
        self._decoded: dict[str, np.ndarray] = {}

    def __getitem__(self, col: str) -> np.ndarray:
        if col not in self._decoded:
            if col not in self._records.dtype.names:
                raise KeyError(col)
            self._decoded[col] = _decoded_column(self._records[col], self._scales.get(col))
        return self._decoded[col]

    def __contains__(self, col) -> bool:
        return col in self._records.dtype.names

    def __iter__(self):
        return iter(self._records.dtype.names)

    def __len__(self) -> int:
        return len(self._records.dtype.names)

    def subset(self, rows: np.ndarray) -> Columns:
        """The same columns for the records selected by ``rows`` (mask or indices)."""
        return Columns(self._records[rows], self._scales)


def _decoded_column(values: np.ndarray, scale: float | None) -> np.ndarray:
    if values.dtype.kind not in "iuf" or values.ndim != 1:
        return values
    values = values.astype(np.float64)
    if scale is not None and 0.0 < scale < 1.0:
        values /= 1.0 / scale  # dividing by 100 or 1e7 rounds better (as pymavlink does)
    elif scale is not None:
        values *= scale
    return values
