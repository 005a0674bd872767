"""The invariant every bad-input test checks, shared by tests/test_bad_input.py and the fuzz
suite: a call either succeeds, or exits with status 2 and exactly one line on stderr."""

from __future__ import annotations

import os
from pathlib import Path

from click.testing import CliRunner

from insproc.cli import cli

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sample_logs" / "sim-racetrack"
DATA = ROOT / "tests" / "data"


def invoke(*args):
    """Run the CLI in-process; stderr separate from stdout."""
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)


def stderr_lines(result) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.strip()]


def is_clean(result) -> bool:
    """Exit 0, or exit 2 with one ``insproc: error:`` line; never an escaped exception."""
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        return False
    if result.exit_code == 0:
        return True
    lines = stderr_lines(result)
    return result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("insproc: error: ")


def describe(result) -> str:
    import traceback

    tb = ""
    if result.exc_info and not isinstance(result.exception, SystemExit):
        tb = "".join(traceback.format_exception(*result.exc_info))[-3000:]
    return f"exit {result.exit_code}\nstderr: {result.stderr}\n{tb}"


def assert_clean_error(result, *words):
    """Exit 2, one stderr line, naming each of ``words`` (the file, key or option)."""
    assert result.exit_code == 2 and is_clean(result), describe(result)
    line = stderr_lines(result)[0]
    for w in words:
        assert str(w) in line, line
    return line


def no_debris(folder: Path) -> list[str]:
    """Hidden temporary entries our writers leave when they fail half-way."""
    return [p for p in os.listdir(folder) if p.startswith(".")]
