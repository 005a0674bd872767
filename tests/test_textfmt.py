"""textfmt: the compiled number/template formatter against Python's own formatting."""

import json
from itertools import pairwise

import numpy as np
import pytest

from insproc.writers.textfmt import (
    BOOLEAN,
    INTEGER,
    NUMBER,
    Column,
    columns,
    format_rows,
    render,
    render_json,
)


def _texts(values, kind=NUMBER, digits=None, null_nonfinite=False):
    buf, offsets = render(np.asarray(values, dtype=float)[:, None], [b"", b""], kind, digits,
                          null_nonfinite)
    text = bytes(buf).decode()
    return [text[a:b] for a, b in pairwise(offsets)]


def _significant(text: str) -> int:
    return len(text.lstrip("-").split("e")[0].replace(".", "").strip("0"))


def test_number_matches_repr_for_short_values():
    rng = np.random.default_rng(3)
    values = np.concatenate([
        np.round(rng.standard_normal(2000) * 10.0 ** rng.integers(-3, 8, 2000), 6),
        rng.integers(-10**9, 10**9, 500).astype(float),
        [0.0, -0.0, 0.1, 0.3, 2.5, 1.0, -1.0, 1e-4, 1e-5, 1.5e-7, 1e15, 1e16, 2.5e21, 123456.789,
         47.3977, 8.5456, 488.0, 1 / 3, 2 / 3, 0.05],
    ])
    assert _texts(values) == [repr(float(v)) for v in values]


def test_number_keeps_16_significant_digits_of_any_double():
    rng = np.random.default_rng(4)
    values = np.concatenate([rng.standard_normal(20000) * 10.0 ** rng.integers(-300, 300, 20000),
                             [5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                              -1.7976931348623157e308, 9.999999999999999e-5]])
    texts = _texts(values)
    back = np.array([json.loads(t) for t in texts])
    assert all(isinstance(json.loads(t), float) for t in texts)
    assert np.all(np.isfinite(back))
    normal = np.abs(values) > 1e-300
    rel = np.abs(back[normal] - values[normal]) / np.abs(values[normal])
    assert rel.max() < 1e-15
    assert max(_significant(t) for t in texts) <= 16
    # in the usual range the 16 digits are correctly rounded: shortest 17-digit reprs lose only
    # their last digit
    usual = (np.abs(values) >= 1e-7) & (np.abs(values) < 1e16)
    for t, v in zip(np.array(texts)[usual], values[usual]):
        if _significant(repr(float(v))) == 16:
            assert t == repr(float(v))


def test_nonfinite_integer_boolean():
    assert _texts([np.nan, np.inf, -np.inf, 1.0], null_nonfinite=True) == ["null"] * 3 + ["1.0"]
    assert _texts([np.nan, np.inf, -np.inf]) == ["nan", "inf", "-inf"]
    assert _texts([3.0, -7.0, 4e9, 0.0], INTEGER) == ["3", "-7", "4000000000", "0"]
    assert _texts([1.0, 0.0, 2.0], BOOLEAN) == ["true", "false", "true"]


def test_csv_rows_match_printf():
    rng = np.random.default_rng(5)
    data = np.column_stack([np.round(rng.uniform(-1e4, 1e4, 500), 4), rng.standard_normal(500),
                            rng.integers(0, 30, 500)])
    data[7, 1] = np.nan
    text = bytes(format_rows(data, ["%.6f", "%.15e", "%.0f"])).decode()
    lines = text.splitlines()
    assert len(lines) == len(data) and text.endswith("\n")
    for line, row in zip(lines, data):
        a, b, c = line.split(",")
        assert a == format(row[0], ".6f") and c == format(row[2], ".0f")
        if np.isnan(row[1]):
            assert b == "nan"
        else:
            assert b.count("e") == 1 and len(b.lstrip("-").split("e")[0]) == 17
            assert float(b) == pytest.approx(row[1], rel=1e-15)


def test_render_json_equals_json_dumps():
    rng = np.random.default_rng(6)
    n = 50
    xyz = np.round(rng.standard_normal((n, 3)), 5)
    t = np.arange(n) * 0.1
    flag = rng.random(n) > 0.5
    nis = np.round(rng.random(n), 3)
    nis[3] = np.nan
    proto = {"timestamp": {"sec": Column(np.floor(t), INTEGER),
                           "nsec": Column(np.round((t % 1) * 1e9), INTEGER)},
             "frame_id": "map \"quoted\"", "position": dict(zip("xyz", columns(xyz))),
             "list": columns(xyz), "nis": Column(nis), "accepted": Column(flag, BOOLEAN),
             "constant": 0.25, "names": ["a", "b"]}
    buf, offsets = render_json(proto)
    text = bytes(buf).decode()
    got = [text[a:b] for a, b in pairwise(offsets)]
    want = [json.dumps({"timestamp": {"sec": int(np.floor(t[i])),
                                      "nsec": int(np.round((t[i] % 1) * 1e9))},
                        "frame_id": "map \"quoted\"",
                        "position": dict(zip("xyz", xyz[i].tolist())), "list": xyz[i].tolist(),
                        "nis": None if np.isnan(nis[i]) else float(nis[i]),
                        "accepted": bool(flag[i]), "constant": 0.25, "names": ["a", "b"]},
                       separators=(",", ":")) for i in range(n)]
    assert got == want


def test_render_checks_its_template():
    with pytest.raises(ValueError):
        render(np.zeros((2, 2)), [b"", b""], NUMBER)
    with pytest.raises(ValueError):
        render_json({"a": 1})
