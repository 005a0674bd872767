"""The fuzz campaign of issue 15 as reusable pieces: generators of bad calls (damaged logs,
damaged CSV folders, TOML configs and option values of random type and range, damaged solve
outputs for ``diagnose``) and the invariant every call must keep.

Used by ``tests/test_fuzz.py`` (a short, bounded run in CI) and ``benchmarks/fuzz_campaign.py``
(the long run). Every call runs the CLI in-process (click's CliRunner) under a timeout.

The invariant: exit 0 with plausible outputs, or exit 2 with exactly one stderr line; never a
traceback, never a hang, never an input changed or deleted, never a partial output folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .bad_files import MUTATIONS
from .badinput_helpers import invoke, is_clean, stderr_lines

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
#: real logs of every format, small enough for a fuzz call each
READER_LOGS = ["plane-3.8-truncated.bin", "sitl-events.ulg", "husky-ros2-imu-navsatfix.zstd.mcap",
               "px4-ecl-iris-gps.csv", "sitl-stationary.tlog", "copter-3.3-log171.bin",
               "vtol-cubeorange-short.ulg"]


class Hang(BaseException):
    """A call ran past its time limit (BaseException: no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def time_limit(seconds: float):
    def fire(signum, frame):
        raise Hang(f"no answer within {seconds:g} s")
    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@dataclass
class Call:
    """One CLI call of the campaign; ``inputs`` must be unchanged after it, ``outdir`` (when
    given) is either complete or absent."""

    label: str
    args: list
    inputs: list = field(default_factory=list)
    outdir: Path | None = None


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    paths = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in paths:
        h.update(str(p).encode())
        try:
            h.update(p.read_bytes())
        except OSError:
            h.update(b"<unreadable>")
    return h.hexdigest()


def solution_problems(outdir: Path) -> list[str]:
    """What is physically wrong with a solve output folder written as a success."""
    problems = []
    for name in ("summary.json", "solution.csv"):
        if not (outdir / name).is_file():
            problems.append(f"{name} missing")
    if problems:
        return problems
    sol = pd.read_csv(outdir / "solution.csv", comment="#")
    lat, lon = sol["lat_deg"].to_numpy(), sol["lon_deg"].to_numpy()
    speed = np.linalg.norm(sol[["vn_m_s", "ve_m_s", "vd_m_s"]].to_numpy(), axis=1)
    if not len(sol):
        problems.append("no rows")
    if not (np.all(np.isfinite(lat)) and np.all(np.abs(lat) <= 90)):
        problems.append("latitude off the globe")
    if not (np.all(np.isfinite(lon)) and np.all(np.abs(lon) <= 180)):
        problems.append("longitude off the globe")
    if not np.all(np.abs(sol["alt_m"].to_numpy()) < 1e5):
        problems.append("height outside the envelope")
    if not np.all(speed < 1500):
        problems.append("speed no vehicle reaches")
    return problems


def run_call(call: Call, timeout_s: float = 60.0) -> tuple[str, str]:
    """(outcome, detail): outcome is "ok", "flagged" (exit 0, implausible stretch reported),
    "error" (exit 2, one line), or a violation: "traceback", "hang", "stderr", "input",
    "partial", "implausible"."""
    before = {str(p): _digest(Path(p)) for p in call.inputs}
    parent = call.outdir.parent if call.outdir is not None else None
    debris_before = set(os.listdir(parent)) if parent is not None and parent.exists() else set()
    try:
        with time_limit(timeout_s):
            result = invoke(*call.args)
    except Hang as exc:
        return "hang", str(exc)
    for p, digest in before.items():
        if not Path(p).exists() or _digest(Path(p)) != digest:
            return "input", f"{p} changed or deleted"
    if parent is not None and parent.exists():
        new = {n for n in set(os.listdir(parent)) - debris_before if n.startswith(".")}
        if new:
            return "partial", f"left {sorted(new)}"
    if not is_clean(result):
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            import traceback

            tb = traceback.extract_tb(result.exc_info[2])[-1]
            return "traceback", (f"{type(result.exception).__name__}: "
                                 f"{str(result.exception)[:120]} at "
                                 f"{Path(tb.filename).name}:{tb.lineno}")
        return "stderr", f"exit {result.exit_code}: {stderr_lines(result)[:3]}"
    if result.exit_code == 2:
        if call.outdir is not None and call.outdir.exists() and not any(call.outdir.iterdir()):
            pass  # an empty folder the user made before is theirs
        return "error", stderr_lines(result)[0]
    if call.outdir is not None and (call.outdir / "summary.json").exists():
        problems = solution_problems(call.outdir)
        if problems:
            return "implausible", "; ".join(problems)
        if "IMPLAUSIBLE" in (call.outdir / "summary.json").read_text():
            return "flagged", ""
    return "ok", ""


# ---- generators -------------------------------------------------------------------------------

def reader_calls(rng, work: Path, per_log: int, logs=READER_LOGS, solve_every: int = 0,
                 prefix: dict | None = None):
    """Each real log damaged by each mutation in turn; ``insproc info`` on it (and ``solve``
    on every ``solve_every``-th one). ``prefix`` maps a log name to the number of its first
    bytes to use (short runs: a slow format read in full takes seconds)."""
    k = 0
    for name in logs:
        data = (DATA / name).read_bytes()
        if prefix and name in prefix:
            data = data[:prefix[name]]
        for i in range(per_log):
            kind = list(MUTATIONS)[i % len(MUTATIONS)]
            path = work / f"{kind}{i}-{name}"
            path.write_bytes(MUTATIONS[kind](data, rng))
            k += 1
            if solve_every and k % solve_every == 0:
                out = work / f"out-{path.name}"
                yield Call(f"solve {kind} {name}", ["solve", path, "-o", out, "-q"], [path], out)
            else:
                yield Call(f"info {kind} {name}", ["info", path], [path])


def csv_folder_mutations(rng, folder: Path) -> str:
    """Damage one file of a CSV log folder in one of the ways the campaign found; return what."""
    target = folder / ("imu.csv" if rng.random() < 0.6 else "gnss.csv")
    lines = target.read_text().splitlines()
    kind = str(rng.choice(["text", "cut", "nan", "inf", "lat", "lon", "alt", "clock", "column",
                           "bytes", "empty-rows"]))
    header, rows = lines[0], lines[1:]
    cols = header.split(",")
    i = int(rng.integers(0, len(rows)))
    cells = rows[i].split(",")
    if kind == "text":
        cells[int(rng.integers(0, len(cells)))] = "garbage"
        rows[i] = ",".join(cells)
    elif kind == "cut":
        rows = rows[:i] + [rows[i][: int(rng.integers(1, max(2, len(rows[i]))))]]
    elif kind in ("nan", "inf"):
        cells[int(rng.integers(1, len(cells)))] = kind
        rows[i] = ",".join(cells)
    elif kind in ("lat", "lon", "alt") and f"{kind}_deg" in cols or kind == "alt" and "alt_m" in cols:
        j = cols.index("alt_m" if kind == "alt" else f"{kind}_deg")
        shift = {"lat": 47.6, "lon": 400.0, "alt": 1e9}[kind]
        for r in range(i, len(rows)):
            c = rows[r].split(",")
            c[j] = repr(float(c[j]) + shift)
            rows[r] = ",".join(c)
    elif kind == "clock":
        cells[0] = repr(float(cells[0]) + float(rng.choice([3000.0, -3000.0, 1e9])))
        rows[i] = ",".join(cells)
    elif kind == "column":
        header += ",note"
        rows = [r + ",x" for r in rows]
    elif kind == "bytes":
        target.write_bytes(MUTATIONS[str(rng.choice(list(MUTATIONS)))](target.read_bytes(), rng))
        return f"{target.name} {kind}"
    elif kind == "empty-rows":
        rows[i:i] = [","] * int(rng.integers(1, 5))
    target.write_text("\n".join([header, *rows]) + "\n")
    return f"{target.name} {kind}"


def csv_calls(rng, source: Path, work: Path, count: int):
    """``solve`` on a copy of the CSV log folder ``source`` with one file damaged."""
    for i in range(count):
        folder = work / f"csv{i}"
        shutil.copytree(source, folder)
        what = csv_folder_mutations(rng, folder)
        out = work / f"out-csv{i}"
        yield Call(f"solve csv {what}", ["solve", folder, "-o", out, "-q", "--rate", "2"],
                   [folder], out)


def random_value(rng):
    """A TOML value of a random type and range."""
    return rng.choice([
        lambda: 0, lambda: -1, lambda: 2, lambda: 1e9, lambda: -1e-9, lambda: "fast",
        lambda: "nan", lambda: "inf", lambda: "-inf", lambda: "true", lambda: "[1, 2, 3]",
        lambda: "[]", lambda: '["x", 1, 2]', lambda: "{a = 1}", lambda: f"{rng.normal():.3g}",
        lambda: str(int(rng.integers(0, 100))), lambda: "1979-05-27",
    ])()


def toml_text(rng) -> str:
    """A config with one to three keys of the schema, each given a random value."""
    from insproc.config import _AIDING_KEYS, _FILTER_KEYS, _GNSS_KEYS, _IMU_KEYS

    sections = {"imu": _IMU_KEYS, "gnss": _GNSS_KEYS, "filter": _FILTER_KEYS,
                "aiding": _AIDING_KEYS}
    lines = []
    for _ in range(int(rng.integers(1, 4))):
        sec = str(rng.choice(list(sections)))
        key = str(rng.choice(list(sections[sec])))
        value = random_value(rng)
        lines += [f"[{sec}]", f"{key} = {value}"]
    if rng.random() < 0.1:
        lines.insert(0, str(rng.choice(["imu = 3", 'preset = "x"', "preset = 1", "junk = 1",
                                        "[[filter]]"])))
    return "\n".join(lines) + "\n"


OPTION_VALUES = ["0", "-1", "-5", "1e9", "inf", "-inf", "nan", "1e-300", "0.5", "10", "fast",
                 "1,2", "nan,10", "10,nan", "1,2,3", "0,0,inf", ""]
NUMERIC_OPTIONS = ["--rate", "--gnss-latency", "--initial-yaw", "--initial-yaw-sigma",
                   "--imu", "--window", "--gnss-outage", "--lever-arm", "--nhc-lever-arm",
                   "--imu-rotation"]


def option_args(rng) -> list[str]:
    args = []
    for _ in range(int(rng.integers(1, 3))):
        args += [str(rng.choice(NUMERIC_OPTIONS)), str(rng.choice(OPTION_VALUES))]
    return args


def diagnose_damage(rng, run: Path) -> str:
    """Damage one file of a solve output folder."""
    names = sorted(p.name for p in run.iterdir() if p.is_file())
    name = str(rng.choice(names))
    path = run / name
    kind = str(rng.choice(["empty", "list", "binary", "header", "truncate", "flip", "garbage"]))
    data = path.read_bytes()
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "list":
        path.write_text("[]")
    elif kind == "binary":
        path.write_bytes(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
    elif kind == "header":
        path.write_bytes(data.split(b"\n")[0] + b"\n")
    elif kind == "truncate":
        path.write_bytes(MUTATIONS["truncate"](data, rng))
    elif kind == "flip":
        path.write_bytes(MUTATIONS["flip"](data, rng))
    else:
        path.write_text("time_s,lat_deg\nfoo,bar\n1,2,3,4\n")
    return f"{name} {kind}"


def diagnose_calls(rng, good_run: Path, work: Path, count: int):
    for i in range(count):
        run = work / f"run{i}"
        shutil.copytree(good_run, run)
        what = diagnose_damage(rng, run)
        yield Call(f"diagnose {what}", ["diagnose", run, "--json"], [])
