"""A log whose IMU and GNSS overlap for under a few seconds is refused in one line, before any
alignment or filtering (the truncated plane log aligned on 0.8 s and then failed obscurely)."""

from pathlib import Path

import pytest

from insproc.errors import LogFormatError
from insproc.pipeline import MIN_NAVIGABLE_S, require_streams
from insproc.readers import read_log

DATA = Path(__file__).parent / "data"


def test_truncated_log_is_refused_with_the_overlap():
    log = read_log(DATA / "plane-3.8-truncated.bin")
    with pytest.raises(LogFormatError) as err:
        require_streams(log)
    text = str(err.value)
    assert "plane-3.8-truncated.bin" in text and "overlap for only 0.8 s" in text
    assert f"at least {MIN_NAVIGABLE_S:g} s" in text and "\n" not in text
