"""Numbers to text, many at a time: CSV rows and JSON messages from one compiled kernel.

A *template* is a list of literal byte strings with one number slot between each pair; a
row of a 2-D float array fills the slots. CSV lines are templates of commas and a newline;
JSON messages are templates made from a prototype object whose leaves are :class:`Column`
values (see :func:`render_json`). Formatting per slot:

* ``FIXED``: ``digits`` decimals (``%.Nf``); integers are ``FIXED`` with 0 decimals;
* ``SCIENTIFIC``: ``digits`` significant digits (``%.{N-1}e``);
* ``NUMBER``: as Python's ``repr`` of a float (so as ``json.dumps``) but with at most 16
  significant digits: the 15 digits that read back as the same double when there are such
  (so the same text as ``repr`` for 1e-8 <= |x| < 1e37), else 16 correctly rounded digits
  (for 1e-7 <= |x| < 1e16; outside, within one unit in the 16th); trailing zeros dropped,
  scientific below 1e-4 and from 1e16 on;
* ``BOOLEAN``: ``true`` / ``false`` (non-zero / zero).

Non-finite values print as ``nan`` / ``inf`` / ``-inf``, or as ``null`` for JSON. Python's
``%``-formatting or ``json.dumps`` take about 1 microsecond per number on a small machine;
the kernel about 50 ns.
"""

from __future__ import annotations

import json

import numpy as np
from numba import njit

FIXED, SCIENTIFIC, NUMBER, BOOLEAN = 0, 1, 2, 3
#: a JSON integer: FIXED with no decimals
INTEGER = FIXED
#: exact powers of ten (10**22 is the largest double that is one)
_POW10 = np.array([10.0 ** k for k in range(23)])
#: bytes one slot can take at most: sign, 19 integer digits or 17 significant digits, point,
#: exponent "e-308", or "false"
_SLOT_BYTES = 28
_POW10_INT = np.array([10 ** k for k in range(19)], dtype=np.int64)
_DIGIT_PAIRS = np.array(list("".join(f"{k:02d}" for k in range(100)).encode()), dtype=np.uint8)
_NULL = np.array(list(b"null"), dtype=np.uint8)
_NAN = np.array(list(b"nan"), dtype=np.uint8)
_INF = np.array(list(b"inf"), dtype=np.uint8)
_TRUE = np.array(list(b"true"), dtype=np.uint8)
_FALSE = np.array(list(b"false"), dtype=np.uint8)


def parse_format(fmt: str) -> tuple[int, int]:
    """'%.9f' -> (FIXED, 9) decimals; '%.16e' -> (SCIENTIFIC, 17) significant digits."""
    if not (fmt.startswith("%.") and fmt[-1] in "fe"):
        raise ValueError(f"unsupported number format {fmt!r}; use '%.Nf' or '%.Ne'")
    digits = int(fmt[2:-1])
    if fmt[-1] == "e":
        if not 1 <= digits + 1 <= 16:
            raise ValueError(f"{fmt!r}: at most 15 digits after the point")
        return SCIENTIFIC, digits + 1
    if not 0 <= digits <= 15:
        raise ValueError(f"{fmt!r}: at most 15 decimals")
    return FIXED, digits


@njit(cache=True, inline="always")
def _put_uint(buf, pos, v, width):
    """Write non-negative integer ``v`` as decimal, zero-padded to ``width`` (0: natural);
    two digits per division."""
    n = 1
    while n < 19 and v >= _POW10_INT[n]:
        n += 1
    n = max(n, width)
    p = pos + n
    while v >= 100:
        q = v // 100
        r = 2 * (v - 100 * q)
        p -= 2
        buf[p] = _DIGIT_PAIRS[r]
        buf[p + 1] = _DIGIT_PAIRS[r + 1]
        v = q
    if v >= 10:
        p -= 2
        buf[p] = _DIGIT_PAIRS[2 * v]
        buf[p + 1] = _DIGIT_PAIRS[2 * v + 1]
    else:
        p -= 1
        buf[p] = 48 + v
    while p > pos:
        p -= 1
        buf[p] = 48
    return pos + n


@njit(cache=True, inline="always")
def _put_point_digits(buf, pos, v, ndig, before):
    """Non-negative ``v`` as ``ndig`` decimal digits (zero-padded), with a decimal point after
    the first ``before`` of them (0 < ``before`` < ``ndig``): the digits are written with the
    constant divisor of :func:`_put_uint` and the last ``ndig - before`` moved one place on,
    where ``v // 10**k`` and ``v % 10**k`` would be two divisions by a run-time divisor (the
    slowest instruction of the formatter)."""
    end = _put_uint(buf, pos, v, ndig)
    cut = end - (ndig - before)
    for p in range(end, cut, -1):
        buf[p] = buf[p - 1]
    buf[cut] = 46  # '.'
    return end + 1


@njit(cache=True, inline="always")
def _put_bytes(buf, pos, src, start, stop):
    n = stop - start
    for i in range(n):
        buf[pos + i] = src[start + i]
    return pos + n


@njit(cache=True, inline="always")
def _put_zeros(buf, pos, count):
    for i in range(count):
        buf[pos + i] = 48
    return pos + count


@njit(cache=True, inline="always")
def _put_mantissa_exponent(buf, pos, mant, ndig, e, pow10):
    """``mant`` (``ndig`` digits) as d.ddd, then the exponent ``e`` as e+XX / e-XX."""
    if ndig > 1:
        pos = _put_point_digits(buf, pos, mant, ndig, 1)
    else:
        pos = _put_uint(buf, pos, mant, 0)
    buf[pos] = 101  # 'e'
    buf[pos + 1] = 45 if e < 0 else 43
    return _put_uint(buf, pos + 2, abs(e), 2)


@njit(cache=True, inline="always")
def _scaled(x, k, pow10):
    """round(x * 10**k) as int64, correctly rounded for 0 <= k <= 22 (x * 10**k as an exact
    two-double product), within one unit otherwise (a few roundings, for x < 1e-7 or >= 1e16)."""
    if 0 <= k <= 22:
        s = pow10[k]
        p = x * s
        # Dekker's exact product: x * s == p + err
        xh = x * 134217729.0
        xh -= xh - x
        xl = x - xh
        sh = s * 134217729.0
        sh -= sh - s
        sl = s - sh
        err = ((xh * sh - p) + xh * sl + xl * sh) + xl * sl
        whole = np.round(p)
        r = (p - whole) + err
        mant = np.int64(whole)  # adjusted as an integer: above 2**53 doubles are even only
        if r > 0.5:
            mant += 1
        elif r < -0.5:
            mant -= 1
        return mant
    while k > 22:
        x *= pow10[22]
        k -= 22
    while k < -22:
        x /= pow10[22]
        k += 22
    return np.int64(np.round(x * pow10[k] if k >= 0 else x / pow10[-k]))


@njit(cache=True, inline="always")
def _put_fixed(buf, pos, x, d, pow10):
    v = np.int64(np.round(x * pow10[d]))
    if not d:
        return _put_uint(buf, pos, v, 0)
    # at least one digit before the point: d + 1 digits, more when v has them
    n = d + 1
    while n < 19 and v >= _POW10_INT[n]:
        n += 1
    return _put_point_digits(buf, pos, v, n, n - d)


@njit(cache=True, inline="always")
def _put_scientific(buf, pos, x, d, pow10):
    e = 0
    mant = np.int64(0)
    if x > 0.0:
        e = int(np.floor(np.log10(x)))
        mant = np.int64(np.round(x / 10.0 ** e * pow10[d - 1]))
        if mant >= np.int64(pow10[d]):  # rounds up to the next power of ten
            e += 1
            mant = np.int64(pow10[d - 1])
        elif mant < np.int64(pow10[d - 1]):
            e -= 1
            mant = np.int64(np.round(x / 10.0 ** e * pow10[d - 1]))
    return _put_mantissa_exponent(buf, pos, mant, d, e, pow10)


@njit(cache=True, inline="always")
def _drop_zeros(mant, ndig, power, zeros):
    """``mant`` and its digit count without ``zeros`` trailing zeros when it has them
    (``power`` = 10**zeros, a literal where inlined, so no hardware division)."""
    if mant % power == 0:
        return mant // power, ndig - zeros
    return mant, ndig


@njit(cache=True, inline="always")
def _put_general(buf, pos, x, pow10):
    """Finite ``x >= 0`` in the style of Python's float repr, 16 significant digits."""
    if x == 0.0:
        buf[pos], buf[pos + 1], buf[pos + 2] = 48, 46, 48  # "0.0"
        return pos + 3
    e = int(np.floor(np.log10(x)))
    mant = _scaled(x, 15 - e, pow10)
    if mant >= np.int64(pow10[16]):
        e += 1
        mant = _scaled(x, 15 - e, pow10)
    elif mant < np.int64(pow10[15]):
        e -= 1
        mant = _scaled(x, 15 - e, pow10)
    if mant >= np.int64(pow10[16]):  # x just below a power of ten rounded up to it
        mant //= 10
        e += 1
    elif mant == np.int64(pow10[15]):  # x may be just below 10**e (log10 rounded up to e)
        below = _scaled(x, 16 - e, pow10)
        if below < np.int64(pow10[16]):
            mant, e = below, e - 1
    if e == 308 and mant > 1797693134862315:  # the largest doubles would round to overflow
        mant = 1797693134862315
    if -8 <= e <= 36:
        # 15 digits when they give x back (as repr's shortest form does): the 15-digit integer
        # times an exact power of ten is one correctly rounded operation
        m15 = _scaled(x, 14 - e, pow10)
        e15 = e
        if m15 >= _POW10_INT[15]:
            m15 //= 10
            e15 += 1
        back = np.float64(m15) * pow10[e15 - 14] if e15 >= 14 else \
            np.float64(m15) / pow10[14 - e15]
        if back == x:
            mant, e = m15 * 10, e15
    ndig = 16
    # drop trailing zeros, halving the stride (literal divisors: multiplications)
    mant, ndig = _drop_zeros(mant, ndig, 100000000, 8)
    mant, ndig = _drop_zeros(mant, ndig, 10000, 4)
    mant, ndig = _drop_zeros(mant, ndig, 100, 2)
    mant, ndig = _drop_zeros(mant, ndig, 10, 1)
    if e < -4 or e >= 16:
        return _put_mantissa_exponent(buf, pos, mant, ndig, e, pow10)
    if e < 0:
        buf[pos], buf[pos + 1] = 48, 46  # "0."
        pos = _put_zeros(buf, pos + 2, -e - 1)
        return _put_uint(buf, pos, mant, ndig)
    if ndig <= e + 1:  # an integer: digits, zeros, ".0"
        pos = _put_uint(buf, pos, mant, 0)
        pos = _put_zeros(buf, pos, e + 1 - ndig)
        buf[pos], buf[pos + 1] = 46, 48
        return pos + 2
    return _put_point_digits(buf, pos, mant, ndig, e + 1)


@njit(cache=True, inline="always")
def _put_number(buf, pos, x, kind, digits, pow10, null_nonfinite):
    if not np.isfinite(x):
        if null_nonfinite:
            return _put_bytes(buf, pos, _NULL, 0, 4)
        if np.isnan(x):
            return _put_bytes(buf, pos, _NAN, 0, 3)
        if x < 0.0:
            buf[pos] = 45
            pos += 1
        return _put_bytes(buf, pos, _INF, 0, 3)
    if kind == BOOLEAN:
        if x != 0.0:
            return _put_bytes(buf, pos, _TRUE, 0, 4)
        return _put_bytes(buf, pos, _FALSE, 0, 5)
    if x < 0.0 or (x == 0.0 and np.signbit(x)):
        buf[pos] = 45  # '-'
        pos += 1
        x = -x
    if kind == FIXED:
        return _put_fixed(buf, pos, x, digits, pow10)
    if kind == SCIENTIFIC:
        return _put_scientific(buf, pos, x, digits, pow10)
    return _put_general(buf, pos, x, pow10)


@njit(cache=True, nogil=True)
def _render(data, kinds, digits, literals, literal_ends, pow10, null_nonfinite):
    n, m = data.shape
    buf = np.empty(n * (literal_ends[-1] + m * _SLOT_BYTES), dtype=np.uint8)
    offsets = np.empty(n + 1, dtype=np.int64)
    offsets[0] = 0
    pos = 0
    for r in range(n):
        pos = _put_bytes(buf, pos, literals, 0, literal_ends[1])
        for j in range(m):
            pos = _put_number(buf, pos, data[r, j], kinds[j], digits[j], pow10,
                              null_nonfinite)
            pos = _put_bytes(buf, pos, literals, literal_ends[j + 1], literal_ends[j + 2])
        offsets[r + 1] = pos
    return buf[:pos], offsets


def render(data: np.ndarray, literals: list[bytes], kinds, digits=None,
           null_nonfinite: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Fill the template ``literals[0] slot literals[1] ... slot literals[m]`` with each row of
    ``data`` (N, m); slot j formatted as ``kinds[j]`` with ``digits[j]``.

    Returns the text of all rows as one uint8 array and the (N + 1,) row offsets into it.
    """
    data = np.ascontiguousarray(np.asarray(data, dtype=float).reshape(len(data), -1))
    m = data.shape[1]
    if len(literals) != m + 1:
        raise ValueError(f"{m} slots need {m + 1} literals, not {len(literals)}")
    kinds = np.broadcast_to(np.asarray(kinds, dtype=np.int64), (m,)).copy()
    digits = np.broadcast_to(np.asarray(0 if digits is None else digits, dtype=np.int64),
                             (m,)).copy()
    lit = np.frombuffer(b"".join(literals), dtype=np.uint8)
    ends = np.concatenate([[0], np.cumsum([len(s) for s in literals])]).astype(np.int64)
    return _render(data, kinds, digits, lit, ends, _POW10, null_nonfinite)


def format_rows(data: np.ndarray, formats: list[str]) -> np.ndarray:
    """Rows of ``data`` (N, len(formats)) as comma-separated lines ending in a newline, as
    uint8 text; ``formats`` are ``'%.Nf'`` / ``'%.Ne'``."""
    spec = [parse_format(f) for f in formats]
    literals = [b""] + [b","] * (len(formats) - 1) + [b"\n"]
    return render(data, literals, [k for k, _ in spec], [d for _, d in spec])[0]


# --- JSON --------------------------------------------------------------------------------------

class Column:
    """A leaf of a JSON prototype: one value per message, from ``values`` (N,), as ``kind``
    (``NUMBER``, ``INTEGER`` or ``BOOLEAN``)."""

    __slots__ = ("kind", "values")

    def __init__(self, values, kind: int = NUMBER):
        self.values = np.asarray(values, dtype=float)
        self.kind = kind


def columns(values: np.ndarray, kind: int = NUMBER) -> list[Column]:
    """The columns of ``values`` (N, k) as a list of k :class:`Column`."""
    values = np.asarray(values, dtype=float)
    return [Column(values[:, j], kind) for j in range(values.shape[1])]


_MARK = "\x01slot\x01"


def render_json(prototype) -> tuple[np.ndarray, np.ndarray]:
    """N compact JSON messages (``json.dumps`` separators ``,`` and ``:``) from ``prototype``:
    dicts, lists and constants as they are written, with :class:`Column` leaves filled per
    message (non-finite numbers as ``null``). Returns the text as uint8 and (N + 1,) offsets."""
    cols: list[Column] = []

    def mark(obj):
        if isinstance(obj, Column):
            cols.append(obj)
            return _MARK
        if isinstance(obj, dict):
            return {k: mark(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [mark(v) for v in obj]
        return obj

    text = json.dumps(mark(prototype), separators=(",", ":"), allow_nan=False)
    literals = text.split(json.dumps(_MARK))
    if len(literals) != len(cols) + 1 or not cols:
        raise ValueError("a JSON prototype needs Column leaves and no string equal to the marker")
    data = np.column_stack([c.values for c in cols])
    return render(data, [s.encode() for s in literals], [c.kind for c in cols],
                  null_nonfinite=True)
