"""Issue 12's speed changes give the numbers and the text of the code they replace, bit for
bit: compiled passes against the numpy / Python forms they stand in for, on random data with
the edge cases (NaN, infinities, signed zeros, odd block boundaries)."""

import numpy as np
import pytest

from insproc.estimation import stationary


def _numpy_moment_sums(rows, n, positions, ref):
    """The detector's former form: cumulative sums of the stacked deviations and squares."""
    def moments(a, b):
        d = rows(a, b) - ref
        return np.hstack([d, d * d])

    return stationary.cumulative_sums_at(moments, n, positions)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN and infinities in the data
@pytest.mark.parametrize("block", [1, 7, 64, 1 << 18])
def test_moment_sums_equal_the_cumulative_sums(monkeypatch, block):
    monkeypatch.setattr(stationary, "RATE_BLOCK", block)
    rng = np.random.default_rng(block)
    n, k = 997, 6
    x = rng.normal(size=(n, k)) * rng.choice([1e-6, 1.0, 1e6], size=(n, k))
    x[rng.integers(0, n, 5), rng.integers(0, k, 5)] = np.nan
    x[3, 2], x[500, 4], x[501, 5] = np.inf, -np.inf, -0.0
    ref = np.median(x[::11], axis=0)
    rows = lambda a, b: x[a:b]  # noqa: E731
    positions = np.concatenate([rng.integers(0, n + 1, 200), [0, n, n, 5, 5]])
    want = _numpy_moment_sums(rows, n, positions, ref)
    got = stationary._moment_sums_at(rows, n, positions, ref)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    # the window statistics built on them, as the detector calls them
    med = np.median(x[::4], axis=0)
    mean, var = stationary.window_stats_rows(rows, n, 20, 5, med)
    assert mean.shape == (len(range(0, n - 20 + 1, 5)), k)
    starts = np.arange(0, n - 20 + 1, 5)
    c = _numpy_moment_sums(rows, n, np.concatenate([starts, starts + 20]), med)
    m = len(starts)
    np.testing.assert_array_equal(mean, (c[m:, :k] - c[:m, :k]) / 20)


def test_moment_sums_stop_at_the_last_position(monkeypatch):
    """Rows after the last position are not asked for, as cumulative_sums_at does not."""
    monkeypatch.setattr(stationary, "RATE_BLOCK", 4)
    x = np.arange(30.0).reshape(10, 3)
    asked = []

    def rows(a, b):
        asked.append((a, b))
        return x[a:b]

    got = stationary._moment_sums_at(rows, 10, np.array([2, 6]), np.zeros(3))
    assert max(b for _, b in asked) == 6
    np.testing.assert_array_equal(got[1, :3], x[:6].sum(axis=0))
    np.testing.assert_array_equal(got[1, 3:], (x[:6] ** 2).sum(axis=0))


# --- the compiled number formatter (writers.textfmt), against Python's formatting ---------------

def _texts(values, kind, digits=0, null_nonfinite=False):
    from itertools import pairwise

    from insproc.writers.textfmt import render

    buf, offsets = render(np.asarray(values, dtype=float)[:, None], [b"", b""], kind, digits,
                          null_nonfinite)
    text = bytes(buf).decode()
    return [text[a:b] for a, b in pairwise(offsets)]


def _python_number(x: float) -> str:
    """textfmt's NUMBER in the usual range (1e-7 <= |x| < 1e16), from Python's correctly
    rounded formatting: 15 significant digits when they read back as x, else 16, written as
    repr writes a float."""
    if x == 0.0:
        return repr(x)
    text = f"{x:.14e}" if float(f"{x:.14e}") == x else f"{x:.15e}"
    mant, exp = text.split("e")
    sign, mant = ("-", mant[1:]) if mant.startswith("-") else ("", mant)
    digits, e = mant.replace(".", "").rstrip("0"), int(exp)
    if e < -4 or e >= 16:
        body = digits[0] + ("." + digits[1:] if len(digits) > 1 else "") + f"e{e:+03d}"
    elif e < 0:
        body = "0." + "0" * (-e - 1) + digits
    elif len(digits) <= e + 1:
        body = digits + "0" * (e + 1 - len(digits)) + ".0"
    else:
        body = digits[:e + 1] + "." + digits[e + 1:]
    return sign + body


def test_number_format_equals_python_over_the_usual_range():
    from insproc.writers.textfmt import NUMBER

    rng = np.random.default_rng(12)
    x = rng.uniform(1.0, 10.0, 30000) * 10.0 ** rng.integers(-7, 16, 30000)
    x = np.concatenate([x, np.round(x, 3), np.nextafter(10.0 ** np.arange(-6, 16), 0),
                        10.0 ** np.arange(-6, 16), [0.5, 2.5, 0.05, 123456.789, 1e15 + 0.5]])
    x = x[(x >= 1e-7) & (x < 1e16)]
    x = np.concatenate([x, -x, [0.0, -0.0]])
    assert _texts(x, NUMBER) == [_python_number(float(v)) for v in x]


def test_json_render_of_random_values_equals_json_dumps():
    """Whole messages, non-finite values as null, against json.dumps of the same numbers
    (values whose 15 digits give them back, where the two formats agree by definition)."""
    import json

    from insproc.writers.textfmt import BOOLEAN, Column, columns, render_json

    rng = np.random.default_rng(13)
    n = 3000
    vals = np.array([float(f"{v:.15g}") for v in
                     rng.choice([-1.0, 1.0], n * 4) * rng.uniform(1.0, 10.0, n * 4)
                     * 10.0 ** rng.integers(-7, 15, n * 4)])
    vals = vals.reshape(n, 4)
    vals[rng.integers(0, n, 60), rng.integers(0, 4, 60)] = rng.choice(
        [np.nan, np.inf, -np.inf, -0.0, 0.0], 60)
    flag = rng.random(n) > 0.5
    buf, offsets = render_json({"v": columns(vals[:, :3]), "s": Column(vals[:, 3]),
                                "ok": Column(flag, BOOLEAN), "c": "x"})
    text = bytes(buf).decode()
    got = [text[a:b] for a, b in zip(offsets[:-1], offsets[1:])]

    def num(v):
        return float(v) if np.isfinite(v) else None

    want = [json.dumps({"v": [num(v) for v in vals[i, :3]], "s": num(vals[i, 3]),
                        "ok": bool(flag[i]), "c": "x"}, separators=(",", ":")) for i in range(n)]
    assert got == want


@pytest.mark.parametrize("decimals", [1, 2, 6, 9, 12, 15])
def test_fixed_format_places_the_point_as_the_rounded_integer_says(decimals):
    """'%.Nf' is round(x * 10**N) written with N digits after the point (the digits now come
    from one pass and a moved point, no division by 10**N)."""
    from insproc.writers.textfmt import FIXED, SCIENTIFIC

    rng = np.random.default_rng(decimals)
    x = rng.uniform(0, 10.0, 5000) * 10.0 ** rng.integers(-decimals - 2, 18 - decimals, 5000)
    x = np.concatenate([x, -x, [0.0, -0.0, 10.0 ** -decimals, 0.5 * 10.0 ** -decimals]])
    want = []
    for v in x:
        digits = str(int(np.round(abs(v) * 10.0 ** decimals))).zfill(decimals + 1)
        sign = "-" if v < 0 or (v == 0 and np.signbit(v)) else ""
        want.append(sign + digits[:-decimals] + "." + digits[-decimals:])
    assert _texts(x, FIXED, decimals) == want
    # scientific: d.ddd and the exponent, the point after the first digit
    sci = _texts(x[:200], SCIENTIFIC, decimals + 1)
    for t, v in zip(sci, x[:200]):
        mant = t.lstrip("-").split("e")[0]
        assert mant[1] == "." and len(mant) == decimals + 2
        assert float(t) == pytest.approx(v, rel=10.0 ** -decimals, abs=1e-300)
