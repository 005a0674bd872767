"""The CSV reader's count of record lines (the base of its "malformed lines skipped" count):
the fast whole-block count of plain ASCII blocks, handed to pandas as bytes, must count what
the line-by-line definition counts, for any mix of damaged, blank, commented, indented and
non-ASCII lines cut into blocks anywhere, and pandas must see the same text."""

from __future__ import annotations

import io

import numpy as np
import pytest

from insproc.readers import csv as csv_reader

LINES = ["0.01,1.5,-2.25", "12,3,4", "", "   ", "\t", "# comment", "  # indented comment",
         " 1,2,3", "1,2,3 # trailing", "1,2\r", "\x1f", "\x1f1,2", "1,\x0b2", "1,\x0c2",
         "1,2\x1c3", "caf\u00e9,1", "\u00a0", "\u2028", "1,2\x00,3", "#", "a,b,c"]


def _reference_records(data: bytes) -> int:
    """Lines that hold a record, by the definition: decoded (bad bytes replaced, NUL dropped),
    split as str.splitlines splits, not blank and not a comment."""
    text = data.decode("utf-8", "replace").replace("\x00", "")
    return sum(1 for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#"))


def _read_all(data: bytes, sizes) -> tuple[int, str]:
    reader = csv_reader._CsvText(io.BytesIO(data))
    parts = []
    for size in sizes:
        block = reader.read(size)
        parts.append(block.decode("utf-8") if isinstance(block, bytes) else block)
        if not block:
            break
    return reader.records, "".join(parts)


@pytest.mark.parametrize("seed", range(40))
def test_record_count_matches_the_line_by_line_definition(seed):
    rng = np.random.default_rng(seed)
    plain = rng.random() < 0.5  # half the files: mostly plain records, damage rare
    lines = []
    for _ in range(int(rng.integers(1, 400))):
        if plain and rng.random() < 0.97:
            lines.append(f"{rng.random():.6f},{rng.normal():.4f},{int(rng.integers(100))}")
        else:
            lines.append(LINES[int(rng.integers(len(LINES)))])
    data = "\n".join(lines).encode("utf-8")
    if rng.random() < 0.5:
        data += b"\n"
    if rng.random() < 0.2:  # a byte that is not UTF-8, maybe cut by a block boundary
        at = int(rng.integers(len(data) + 1))
        data = data[:at] + b"\xe2\x82" + data[at:]
    sizes = rng.integers(1, 64 if rng.random() < 0.5 else 5000, size=len(data) + 2).tolist()
    records, text = _read_all(data, sizes)
    assert records == _reference_records(data)
    assert text == data.decode("utf-8", "replace").replace("\x00", "")


def test_plain_blocks_take_the_fast_count():
    part = b"\n".join(b"%d,1.5,2" % k for k in range(1000))
    assert csv_reader._plain_records(part) == 1000
    for bad in (b"\n\n", b"\n ", b"\n#", b"\n\t", b"\r", b"\x0b", b"\x1e", b"\n\x1f"):
        assert csv_reader._plain_records(part[:500] + bad + part[500:]) == -1
    assert csv_reader._plain_records(b" " + part) == -1
    assert csv_reader._plain_records(part + b"\n") == -1
    assert csv_reader._plain_records(part.replace(b",", b", ")) == 1000  # spaces inside: plain
