"""Fuzz suite of issue 15: property-based (hypothesis) and mutation-based (truncate, flip,
splice, zero) over every reader, the CSV log folder, the TOML config, the options and
``diagnose`` on damaged runs. Each call must exit 0 with plausible outputs, or exit 2 with
exactly one stderr line; never a traceback, a hang, a changed input or a partial output.

The default run is bounded for CI (well under a minute on a loaded 2-core machine, the CLI in
process). The long campaign is ``python benchmarks/fuzz_campaign.py`` (exit 1 on any violation).
"""

import math
import os
import string
import tempfile

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from insproc.config import OPTION_SPECS, check_option, load_config
from insproc.errors import InsprocError

from . import fuzz_cases as fc
from .badinput_helpers import SIM, describe, invoke, is_clean, stderr_lines

FAST = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

# ---- property-based: TOML config --------------------------------------------------------------

scalars = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True),
                    st.booleans(), st.text(string.printable, max_size=8))
values = st.one_of(scalars, st.lists(scalars, max_size=4))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else
                                            "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") \
            .replace("\r", "\\r").replace("\t", "\\t").replace("\x0b", "\\u000b") \
            .replace("\x0c", "\\f") + '"'
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def _all_keys():
    from insproc.config import _AIDING_KEYS, _FILTER_KEYS, _GNSS_KEYS, _IMU_KEYS

    return [(sec, key, spec[2]) for sec, keys in
            (("imu", _IMU_KEYS), ("gnss", _GNSS_KEYS), ("filter", _FILTER_KEYS),
             ("aiding", _AIDING_KEYS)) for key, spec in keys.items()]


KEYS = _all_keys()


@FAST
@given(st.lists(st.tuples(st.sampled_from(KEYS), values), min_size=1, max_size=4))
def test_any_toml_value_is_accepted_in_range_or_refused_in_one_line(entries):
    sections: dict = {}
    for (sec, key, _), v in entries:
        sections.setdefault(sec, {})[key] = v
    text = "".join(f"[{sec}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in kv.items())
                   for sec, kv in sections.items())
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
        fh.write(text)
    try:
        try:
            load_config(fh.name)
        except InsprocError as exc:
            msg = str(exc)
            assert "\n" not in msg and fh.name in msg
            return
        # accepted: then every value was of the right type and inside its range
        for (sec, key, spec), v in entries:
            spec.check(sections[sec][key], key)
    finally:
        os.unlink(fh.name)


@FAST
@given(st.sampled_from(sorted(OPTION_SPECS)), st.floats(allow_nan=True, allow_infinity=True))
def test_any_option_value_is_in_range_or_refused(option, value):
    spec = OPTION_SPECS[option]
    if spec.kind == "int":
        value = int(value) if math.isfinite(value) and abs(value) < 1e6 else value
    try:
        checked = check_option(option, value)
    except InsprocError as exc:
        assert str(exc).startswith(option) and "\n" not in str(exc)
        return
    assert math.isfinite(checked) and spec.lo <= checked <= spec.hi


OPTION_TEXT = st.one_of(st.sampled_from(fc.OPTION_VALUES),
                        st.text(string.digits + ",.-eEinfa", max_size=12))


@FAST
@given(st.sampled_from(fc.NUMERIC_OPTIONS), OPTION_TEXT)
def test_options_through_the_cli_are_checked_before_the_log(tmp_path, option, text):
    """A log that does not exist: any option value gives exit 2 and one line, naming the
    option when its value is wrong and the log otherwise (nothing is read or solved)."""
    result = invoke("solve", tmp_path / "missing.bin", "-o", tmp_path / "o", option, text)
    assert result.exit_code == 2 and is_clean(result), describe(result)
    assert not (tmp_path / "o").exists()


# ---- property-based: CSV log folder -----------------------------------------------------------

cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
                  st.sampled_from(["", "x", "nan", "inf", "1e400", "--", "\x00", "1,2", "é"]))


@FAST
@given(st.lists(st.tuples(st.integers(0, 399), st.integers(0, 6), cells), min_size=1,
                max_size=12),
       st.lists(st.tuples(st.integers(0, 39), st.integers(0, 3), cells), max_size=6))
def test_any_damaged_csv_cells_are_dropped_or_refused(tmp_path, imu_edits, gnss_edits):
    from insproc.readers import read_log

    folder = tmp_path / "log"
    if not folder.exists():
        folder.mkdir()
    imu = pd.read_csv(SIM / "imu.csv", nrows=400).astype(object)
    gnss = pd.read_csv(SIM / "gnss.csv", nrows=40).astype(object)
    for table, edits in ((imu, imu_edits), (gnss, gnss_edits)):
        for row, col, value in edits:
            table.iat[row, col] = value
    imu.to_csv(folder / "imu.csv", index=False)
    gnss.to_csv(folder / "gnss.csv", index=False)
    try:
        log = read_log(folder)
    except InsprocError as exc:
        assert "\n" not in str(exc)
        return
    assert np.isfinite(log.imu.gyro).all() and np.isfinite(log.imu.accel).all()
    assert np.all(np.diff(log.imu.time_s) > 0)
    if log.gnss is not None and len(log.gnss):
        usable = log.gnss.usable()
        assert np.all(np.abs(log.gnss.lla[usable, 0]) <= np.pi / 2)
        assert np.all(np.abs(log.gnss.lla[usable, 1]) <= np.pi)


# ---- mutation-based: every reader, the CSV folder, diagnose -----------------------------------

def _run_all(calls, timeout_s=60.0):
    bad = []
    for call in calls:
        outcome, detail = fc.run_call(call, timeout_s)
        if outcome in ("traceback", "hang", "stderr", "input", "partial", "implausible"):
            bad.append(f"{outcome}: {call.label}: {detail}")
    return bad


def test_damaged_logs_of_every_format(tmp_path):
    rng = np.random.default_rng(15)
    calls = list(fc.reader_calls(rng, tmp_path, 4,
                                 prefix={"sitl-stationary.tlog": 300_000,
                                         "husky-ros2-imu-navsatfix.zstd.mcap": 400_000}))
    assert len(calls) == 4 * len(fc.READER_LOGS)
    assert _run_all(calls) == []


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    import sys

    sys.path.insert(0, str(fc.ROOT))
    from benchmarks.fuzz_campaign import make_small_log

    return make_small_log(tmp_path_factory.mktemp("fuzz") / "small", duration=60.0)


def test_damaged_csv_folders_solve_or_refuse(small_log, tmp_path):
    rng = np.random.default_rng(7)
    assert _run_all(fc.csv_calls(rng, small_log, tmp_path, 3), timeout_s=600) == []


def test_damaged_runs_for_diagnose(small_log, tmp_path):
    good = tmp_path / "good"
    outcome, detail = fc.run_call(fc.Call("solve", ["solve", small_log, "-o", good, "-q",
                                                    "--rate", "2"], [small_log], good), 600)
    assert outcome == "ok", detail
    rng = np.random.default_rng(3)
    assert _run_all(fc.diagnose_calls(rng, good, tmp_path, 16)) == []


def test_random_toml_files_through_the_cli(tmp_path):
    """Random configs through `solve` on a log that does not exist: a bad config is refused
    naming the file before the log is looked at."""
    rng = np.random.default_rng(11)
    for i in range(40):
        cfg = tmp_path / f"c{i}.toml"
        cfg.write_text(fc.toml_text(rng))
        result = invoke("solve", tmp_path / "missing.bin", "-o", tmp_path / "o", "--config", cfg)
        assert result.exit_code == 2 and is_clean(result), describe(result)
        line = stderr_lines(result)[0]
        assert str(cfg) in line or "missing.bin" in line, line


def test_startup_interrupt_is_one_line(tmp_path):
    """Ctrl-C while the CLI's modules load: one line and exit 130, no traceback."""
    import subprocess
    import sys

    code = ("import builtins, os, signal\n"
            "real = builtins.__import__\n"
            "def imp(name, *a, **k):\n"
            "    if name == 'click':\n"
            "        os.kill(os.getpid(), signal.SIGINT)\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = imp\n"
            "from insproc.cli import main\n"
            "main()\n")
    proc = subprocess.run([sys.executable, "-c", code, "info", "x"], capture_output=True,
                          text=True, cwd=fc.ROOT, timeout=120)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.strip() == "insproc: interrupted"


def test_usage_and_config_errors_are_one_line_in_a_real_process(tmp_path):
    """Nothing else on stderr: no usage block, no numpy warnings."""
    import subprocess
    import sys

    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\ngate_probability = 2\n")
    for args in (["solve", "--bogus"], ["solve", str(SIM), "-o", str(tmp_path / "o"),
                                        "--config", str(cfg)]):
        proc = subprocess.run([sys.executable, "-m", "insproc", *args], capture_output=True,
                              text=True, cwd=fc.ROOT, timeout=300)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("insproc: error: "), proc.stderr
