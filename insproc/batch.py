"""``insproc batch``: solve and diagnose many logs into one folder of runs, with a fleet table.

Each log is solved in a child process of its own (a fresh interpreter running
:func:`child_main`), so a log that hangs, crashes the interpreter or exhausts memory is killed
and recorded while the batch goes on. The child writes into a private staging folder that
becomes ``RUNS/<name>/`` only when solve and diagnose have both finished: nothing a failed
log wrote is left behind, and an earlier run of the same log is replaced only by a complete one.

``RUNS/`` holds:

* ``<name>/``: one log's run folder, as ``insproc solve -o`` writes it, plus
  ``diagnosis.json`` (what ``insproc diagnose --json`` prints) and ``report.html``
  (``diagnose --html``);
* ``fleet.parquet`` and ``fleet.csv``: one row per log, columns :data:`FLEET_COLUMNS`;
* ``index.html``: the same rows as a page linking each report, failures first;
* ``.batch/<name>.json``: what resume reads (input SHA-256, insproc version, options, row);
* ``.staging/``: work in progress, removed as each log ends.

Where the work runs: locally, one thread per concurrent log supervises that log's child
process (the children do the work, so ``jobs`` logs are solved in parallel); with a Dask
scheduler every log is one task whose worker runs the same supervisor (:func:`process_log`),
so isolation, timeout, memory limit and retries are the same on a cluster. Cluster workers need
insproc installed, and the logs and ``RUNS/`` on a filesystem shared with this machine.

Compiled kernels: numba compiles a kernel at its first call and saves it in the kernel cache
folder. Children compiling into one fresh folder at once race (one loads a callee that another
has just saved, then cannot save its own caller: "no compiled object yet for Library"), so the
first compile is serialised: see :func:`warm_kernel_cache`.

Test hook: the environment variable ``INSPROC_BATCH_FAULT`` (``KIND:NAME[,KIND:NAME...]``,
KIND ``crash`` / ``crash-once`` / ``hang`` / ``kill-worker`` / ``kill-worker-once``) makes the
child for the run NAME kill itself with SIGKILL (every attempt, or only the first), hang, or
kill the process that supervises it (a Dask worker: every time, or only the first time for
that log in this runs folder), so the tests can check recovery.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import html
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .errors import FilterDivergedError, InsprocError

#: suffixes of the files a folder is searched for (a folder with imu.csv is itself a log)
LOG_SUFFIXES = (".bin", ".tlog", ".ulg", ".mcap", ".csv")
STATE_DIR = ".batch"
STAGING_DIR = ".staging"
LOCK_FILE = ".batch.lock"
FAULT_ENV = "INSPROC_BATCH_FAULT"
#: how often a supervisor looks at its child (exit, timeout, memory), s
POLL_S = 0.1
#: in the kernel cache folder: what the warm-up compiled (JSON), and the lock it holds
WARM_MARKER = ".insproc-batch-warm.json"
WARM_LOCK = ".insproc-batch-warm.lock"

#: statuses of a log; the deterministic failures are not retried when the batch is rerun
OK, ERROR, DIVERGED, TIMEOUT, OUT_OF_MEMORY, CRASHED = (
    "ok", "error", "diverged", "timeout", "out of memory", "crashed")
DETERMINISTIC = (OK, ERROR, DIVERGED)
#: order of rows in index.html: failed logs first, then diagnose verdicts fail, warn, pass
SEVERITY = {ERROR: 0, DIVERGED: 0, TIMEOUT: 0, OUT_OF_MEMORY: 0, CRASHED: 0,
            "fail": 1, "warn": 2, "pass": 3}

#: columns of fleet.parquet / fleet.csv, with their pandas dtypes
FLEET_COLUMNS = {
    "run": "string", "source": "string", "status": "string", "error": "string",
    "format": "string", "vehicle": "string",
    "duration_s": "float64", "distance_m": "float64",
    "imu_rate_hz": "float64", "gnss_rate_hz": "float64",
    "gnss_fixes": "Int64", "gnss_used": "Int64", "gnss_rejected": "Int64",
    "gnss_vel_used": "Int64", "gnss_vel_rejected": "Int64",
    "align_heading_source": "string", "align_roll_sigma_deg": "float64",
    "align_pitch_sigma_deg": "float64", "align_heading_sigma_deg": "float64",
    "noise_model": "string",
    "solution": "string",
    "final_sigma_n_m": "float64", "final_sigma_e_m": "float64", "final_sigma_d_m": "float64",
    "final_sigma_vn_m_s": "float64", "final_sigma_ve_m_s": "float64",
    "final_sigma_vd_m_s": "float64", "final_sigma_roll_deg": "float64",
    "final_sigma_pitch_deg": "float64", "final_sigma_yaw_deg": "float64",
    "verdict": "string", "checks_pass": "Int64", "checks_warn": "Int64", "checks_fail": "Int64",
    "failing_checks": "string",
    "onboard": "string", "onboard_horizontal_rms_m": "float64",
    "onboard_vertical_rms_m": "float64", "onboard_speed_rms_m_s": "float64",
    "onboard_yaw_rms_deg": "float64",
    "warnings": "Int64", "solve_wall_s": "float64", "wall_s": "float64",
    "cpu_s": "float64", "peak_rss_mb": "float64", "attempts": "Int64", "resumed": "boolean",
    "input_sha256": "string", "insproc_version": "string",
}


# ---- finding the logs ---------------------------------------------------------------------------

def find_logs(inputs: Iterable[str], exclude: Iterable[str | Path] = ()) -> list[Path]:
    """The logs named by ``inputs`` (files, folders, glob patterns), in order, each once.

    A folder is a log when it has ``imu.csv`` (insproc's CSV folder); otherwise it is searched,
    subfolders included, for files ending in :data:`LOG_SUFFIXES` and CSV log folders, leaving
    out hidden entries, run folders (with summary.json) and ``exclude`` (the output folder).
    A file named explicitly is taken whatever its name; it fails later if it is not a log.
    """
    skip = {Path(p).resolve() for p in exclude}
    found: list[Path] = []
    for text in inputs:
        path = Path(text)
        if path.exists():
            matches = [path]
        elif any(c in text for c in "*?["):
            import glob

            matches = [Path(m) for m in sorted(glob.glob(text, recursive=True))]
            if not matches:
                raise InsprocError(f"{text}: no file or folder matches this pattern")
        else:
            raise InsprocError(f"{text}: no such file or folder")
        for m in matches:
            if m.is_dir() and not _is_log_folder(m):
                found += _logs_in_folder(m, skip)
            elif m.resolve() not in skip:
                found.append(m)
    seen, out = set(), []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def _is_log_folder(path: Path) -> bool:
    return (path / "imu.csv").is_file()


def _logs_in_folder(folder: Path, skip: set[Path]) -> list[Path]:
    out = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or entry.resolve() in skip:
            continue
        if entry.is_dir():
            if _is_log_folder(entry):
                out.append(entry)
            elif not (entry / "summary.json").is_file():
                out += _logs_in_folder(entry, skip)
        elif entry.suffix.lower() in LOG_SUFFIXES:
            out.append(entry)
    return out


def run_names(logs: list[Path]) -> list[str]:
    """A run-folder name per log: its name without the suffix; names that two logs share get
    a short hash of the log's absolute path appended, so they stay the same on a rerun."""
    stems = [(p.name if p.is_dir() else p.stem) or "log" for p in logs]
    stems = ["_" + s[1:] if s.startswith(".") else s for s in stems]
    counts: dict[str, int] = {}
    for s in stems:
        counts[s] = counts.get(s, 0) + 1
    return [s if counts[s] == 1 else
            f"{s}-{hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:8]}"
            for s, p in zip(stems, logs)]


# ---- options --------------------------------------------------------------------------------------

def parse_size(text: str | None) -> int | None:
    """Bytes from ``2GB``, ``1.5G``, ``512MB``, ``800M`` (powers of 1024) or a plain number."""
    if text is None:
        return None
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(t[-1:], 1)
    try:
        value = float(t[:-1] if scale > 1 else t) * scale
    except ValueError:
        value = -1.0
    if not value > 0:
        raise InsprocError(f"--memory-limit '{text}': give a size such as 2GB or 800MB")
    return int(value)


#: parameters of the `solve` command that batch sets itself
SOLVE_OWN_PARAMS = ("log_path", "outdir", "force", "quiet")


def solve_params_with_defaults(solve_params: dict) -> dict:
    """Every parameter of the `solve` command: its defaults, updated with ``solve_params``."""
    from .cli import solve as solve_command

    with solve_command.make_context("solve", ["LOG"]) as ctx:
        params = {k: v for k, v in ctx.params.items() if k not in SOLVE_OWN_PARAMS}
    unknown = sorted(set(solve_params) - set(params))
    if unknown:
        raise InsprocError(f"not options of solve: {', '.join(unknown)}")
    return {**params, **solve_params}


def solve_options_key(solve_params: dict) -> tuple[dict, str]:
    """The solve options with file arguments made absolute (a cluster worker runs elsewhere),
    and a SHA-256 over the options that names a file by its content, not its path."""
    params, canon = {}, {}
    for name, value in sorted(solve_params.items()):
        if isinstance(value, tuple):
            value = list(value)
        if isinstance(value, str) and os.path.isfile(value):
            from .writers.run import sha256_file

            params[name] = os.path.abspath(value)
            canon[name] = {"file_sha256": sha256_file(value)}
        else:
            params[name] = value
            canon[name] = value
    key = hashlib.sha256(json.dumps(canon, sort_keys=True, default=str).encode()).hexdigest()
    return params, key


# ---- one log ----------------------------------------------------------------------------------------

@dataclass
class BatchSettings:
    """What every log of one batch shares."""

    runs_dir: str
    solve_params: dict  #: the `solve` command's parameters, as click parsed them
    options_key: str  #: :func:`solve_options_key`
    timeout_s: float | None = None
    memory_limit_bytes: int | None = None
    retries: int = 1  #: extra attempts after the child process died (not after an error)
    force: bool = False  #: solve again even when the run is up to date
    #: children call :func:`warm_kernel_cache` first (when logs run in parallel)
    warm_in_child: bool = True


@dataclass
class LogJob:
    source: str  #: absolute path of the log
    name: str  #: its run folder under runs_dir
    settings: BatchSettings


#: set to make the local supervisors kill their children (Ctrl-C)
_STOP = threading.Event()


def process_log(job: LogJob) -> dict:
    """Solve and diagnose one log in a child process; return its fleet-table row.

    Never raises for a problem of the log: those are the row's ``status`` and ``error``.
    A run that is up to date (same input SHA-256, insproc version and options) is not solved
    again; its recorded row comes back with ``resumed`` true.
    """
    st = job.settings
    runs = Path(st.runs_dir)
    wall0 = time.perf_counter()
    from .writers.run import sha256_file

    try:
        sha = sha256_file(job.source)
    except OSError as exc:
        return _row(job, ERROR, f"{job.source}: cannot read it ({exc.strerror})", wall0)
    record_path = runs / STATE_DIR / f"{job.name}.json"
    if not st.force:
        previous = _up_to_date(record_path, runs / job.name, sha, st.options_key)
        if previous is not None:
            return {**previous, "resumed": True}
    (runs / STAGING_DIR).mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f"{job.name}-", dir=runs / STAGING_DIR))
    try:
        attempts = 0
        while True:
            attempts += 1
            status, error, facts, rss, cpu = _run_child(job, stage, attempts)
            if status != CRASHED or attempts > st.retries or _STOP.is_set():
                break
            shutil.rmtree(stage / "run", ignore_errors=True)
        row = _row(job, status, error, wall0, facts, attempts, rss, sha, cpu)
        if row["format"] is None:
            row["format"] = _log_format(job.source)
        if status == OK:
            _replace_dir(stage / "run", runs / job.name, stage / "replaced")
        if status in DETERMINISTIC or status == OK:
            _write_json(record_path, {"input_sha256": sha, "insproc_version": __version__,
                                      "options_sha256": st.options_key,
                                      "options": st.solve_params, "row": row})
        else:
            record_path.unlink(missing_ok=True)
        return row
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _up_to_date(record_path: Path, run_dir: Path, sha: str, options_key: str) -> dict | None:
    """The recorded row when the last attempt at this log is still valid, else None."""
    try:
        rec = json.loads(record_path.read_text())
    except (OSError, ValueError):
        return None
    if (rec.get("input_sha256") != sha or rec.get("insproc_version") != __version__
            or rec.get("options_sha256") != options_key):
        return None
    row = rec.get("row") or {}
    if row.get("status") == OK:
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
        except (OSError, ValueError):
            return None
        if ((summary.get("input") or {}).get("sha256") != sha
                or summary.get("insproc_version") != __version__
                or not (run_dir / "diagnosis.json").is_file()):
            return None
    elif row.get("status") not in DETERMINISTIC:
        return None
    return row


def _row(job: LogJob, status: str, error: str | None, wall0: float, facts: dict | None = None,
         attempts: int = 0, peak_rss: int | None = None, sha: str | None = None,
         cpu_s: float | None = None) -> dict:
    row = dict.fromkeys(FLEET_COLUMNS)
    row.update(facts or {})
    row.update(run=job.name, source=job.source, status=status, error=error,
               wall_s=round(time.perf_counter() - wall0, 3), attempts=attempts,
               cpu_s=None if cpu_s is None else round(cpu_s, 3),
               peak_rss_mb=None if peak_rss is None else round(peak_rss / 2**20, 1),
               resumed=False, input_sha256=sha, insproc_version=__version__)
    return row


def _replace_dir(new: Path, final: Path, aside: Path) -> None:
    """Move the finished run ``new`` to ``final``; an older ``final`` goes to ``aside`` first
    (a folder cannot be renamed over a non-empty one) and is removed with the staging."""
    if final.is_dir():
        os.rename(final, aside)
    elif final.exists():
        raise InsprocError(f"{final}: exists and is not a run folder; move it away")
    os.rename(new, final)


def _write_json(path: Path, obj) -> None:
    from .fileio import atomic_file

    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n")


def _child_command(job_file: Path) -> tuple[list[str], dict]:
    code = "import sys; from insproc.batch import child_main; sys.exit(child_main(sys.argv[1]))"
    env = dict(os.environ)
    # the package this process runs, also when it is a source checkout rather than installed
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return [sys.executable, "-c", code, str(job_file)], env


def _rss_bytes(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def _run_child(job: LogJob, stage: Path, attempt: int):
    """Run one attempt; return (status, error, facts, peak RSS in bytes, CPU seconds)."""
    st = job.settings
    job_file = stage / "job.json"
    result_file = stage / "result.json"
    result_file.unlink(missing_ok=True)
    job_file.write_text(json.dumps({"source": job.source, "name": job.name,
                                    "run_dir": str(stage / "run"), "runs_dir": st.runs_dir,
                                    "attempt": attempt, "warm": st.warm_in_child,
                                    "solve_params": st.solve_params}))
    cmd, env = _child_command(job_file)
    log_path = stage / "child.log"
    with open(log_path, "wb") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env,
                                start_new_session=True)
    t0 = time.monotonic()
    killed = None
    peak = 0
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        rss = _rss_bytes(proc.pid) or 0
        peak = max(peak, rss)
        if killed is None:
            if st.timeout_s is not None and time.monotonic() - t0 > st.timeout_s:
                killed = TIMEOUT
            elif st.memory_limit_bytes is not None and rss > st.memory_limit_bytes:
                killed = OUT_OF_MEMORY
            elif _STOP.is_set():
                killed = "interrupted"
            if killed is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
        time.sleep(POLL_S)
    proc.returncode = os.waitstatus_to_exitcode(status)
    peak = max(peak, usage.ru_maxrss * 1024)  # ru_maxrss is in KiB on Linux
    cpu = usage.ru_utime + usage.ru_stime
    src = job.source
    if killed == TIMEOUT:
        return (TIMEOUT, f"{src}: not finished after --timeout {st.timeout_s:g} s, killed; give "
                         "a longer --timeout for long logs", None, peak, cpu)
    if killed == OUT_OF_MEMORY:
        return (OUT_OF_MEMORY, f"{src}: used more than --memory-limit "
                f"{st.memory_limit_bytes / 2**20:.0f} MB, killed; give a larger limit or fewer "
                "--jobs", None, peak, cpu)
    if killed is not None:
        return CRASHED, f"{src}: interrupted", None, peak, cpu
    try:
        result = json.loads(result_file.read_text())
    except (OSError, ValueError):
        code = proc.returncode
        how = (f"was killed by {signal.Signals(-code).name}" if code < 0
               else f"exited with status {code}")
        hint = (" (out of memory? the kernel's OOM killer sends SIGKILL)"
                if code == -signal.SIGKILL else "")
        last = _last_line(log_path)
        return (CRASHED, f"{src}: the solver process {how} without a result{hint}"
                + (f"; its last words: {last}" if last else ""), None, peak, cpu)
    return result["status"], result.get("error"), result.get("facts"), peak, cpu


def _last_line(path: Path) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


# ---- the child process ----------------------------------------------------------------------------

def child_main(job_file: str) -> int:
    """Entry point of the child process: solve and diagnose one log, write result.json."""
    job_path = Path(job_file)
    job = json.loads(job_path.read_text())
    src = job["source"]
    _fault_hook(job["name"], job["attempt"], job.get("runs_dir", ""))
    if job.get("warm", True):
        with contextlib.suppress(OSError):  # a read-only cache folder: compile as we go
            warm_kernel_cache([src])  # at once when warm; else waits, or compiles first
    try:
        facts = solve_and_diagnose(src, Path(job["run_dir"]), job["name"], job["solve_params"])
        result = {"status": OK, "facts": facts}
    except FilterDivergedError as exc:
        result = {"status": DIVERGED, "error": _one_line(exc)}
    except InsprocError as exc:
        result = {"status": ERROR, "error": _one_line(exc)}
    except MemoryError:
        result = {"status": OUT_OF_MEMORY, "error": f"{src}: out of memory while solving"}
    except SystemExit as exc:
        result = {"status": ERROR, "error": f"{src}: solve stopped with exit status {exc.code}"}
    except Exception as exc:  # a bug in insproc: recorded with its traceback in the log
        import traceback

        traceback.print_exc()
        result = {"status": ERROR, "error": f"{src}: internal error ({type(exc).__name__}: "
                                            f"{_one_line(exc)}); please report it with this log"}
    _write_json(job_path.parent / "result.json", result)
    return 0


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _fault_hook(name: str, attempt: int, runs_dir: str) -> None:
    for item in filter(None, os.environ.get(FAULT_ENV, "").split(",")):
        kind, _, target = item.partition(":")
        if target != name:
            continue
        if kind == "crash" or (kind == "crash-once" and attempt == 1):
            os.kill(os.getpid(), signal.SIGKILL)
        if kind == "hang":
            time.sleep(1e6)
        if kind in ("kill-worker", "kill-worker-once"):
            # the supervisor (a Dask worker process) dies; the first time only, for -once: a
            # retry runs in a new worker process, so the mark is a file
            mark = Path(runs_dir) / STATE_DIR / f"{name}.worker-killed"
            if kind == "kill-worker" or not mark.exists():
                mark.parent.mkdir(parents=True, exist_ok=True)
                mark.touch()
                os.kill(os.getppid(), signal.SIGKILL)
                os._exit(1)


# ---- the kernel cache, warmed once before children compile in parallel ---------------------

def _log_format(path: str) -> str | None:
    """The format detected from the first bytes, or None (a failed log's row still says what
    it is; the warm-up reads one log of each format)."""
    from .readers.detect import detect_format

    try:
        return detect_format(Path(path))
    except (InsprocError, OSError):
        return None


def warm_kernel_cache(logs: Iterable[str] = (), folder: str | Path | None = None,
                      say: Callable[[str], None] | None = None) -> bool:
    """Compile, in this process, the kernels that solving and diagnosing ``logs`` needs, unless
    the kernel cache folder (``folder``, default the package's) already holds them; return
    whether this call compiled anything.

    The first process to find the folder without them takes an exclusive lock on it, solves and
    diagnoses a short simulated drive (the kernels of alignment, filter, smoother, diagnostics
    and writers) and reads each of ``logs`` whose format no warm-up has read yet (the readers'
    decoders); it lists what it did in :data:`WARM_MARKER`. Every other process waits on the
    lock, then finds the list and compiles nothing: no two processes compile into one fresh
    folder at the same moment. A failure of the warm-up is listed too, and not retried (the
    logs then compile as they run, as without a warm-up)."""
    if folder is None:
        from . import KERNEL_CACHE_DIR as folder
    folder = Path(folder)
    wanted = {f"read {f}" for f in map(_log_format, logs) if f is not None}
    wanted.add("solve")

    def done() -> dict:
        try:
            return json.loads((folder / WARM_MARKER).read_text())
        except (OSError, ValueError):
            return {}

    if wanted <= set(done()):
        return False
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / WARM_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be compiling: wait for it
        record = done()
        todo = sorted(wanted - set(record))
        if not todo:
            return False
        if say is not None:
            from .startup import COLD_COMPILE_ESTIMATE

            say(f"compiling insproc's numerical kernels once before the logs run in parallel "
                f"({COLD_COMPILE_ESTIMATE} on a 2-core machine; cached in {folder})")
        sources = {f"read {_log_format(p)}": p for p in logs}
        for item in todo:
            t0 = time.perf_counter()
            try:
                if item == "solve":
                    _solve_simulated_drive()
                else:
                    from .readers import read_log

                    read_log(sources[item])
                outcome = "ok"
            except Exception as exc:  # a broken log still compiled what its reading reached
                outcome = f"failed: {_one_line(exc)}"
            record[item] = {"outcome": outcome, "wall_s": round(time.perf_counter() - t0, 1)}
        from .fileio import atomic_file

        with atomic_file(folder / WARM_MARKER) as tmp:
            tmp.write_text(json.dumps(record, indent=1) + "\n")
    return True


def _solve_simulated_drive() -> None:
    """The first run's warm-up (:func:`insproc.startup.warm_kernels`: every reader's kernels and
    a whole solve of a short simulated drive), so that a batch and a single ``solve`` share one
    warm-up and one stamp instead of compiling twice."""
    from .startup import warm_kernels

    warm_kernels()


def _warm_in_child(logs: list[str], quiet: bool) -> None:
    """:func:`warm_kernel_cache` in a child process (this one stays small), before a local
    batch starts its children; its failure is not the batch's."""
    code = ("import sys, json; from insproc.batch import warm_kernel_cache; "
            "warm_kernel_cache(json.loads(sys.argv[1]), say=None if sys.argv[2] == 'q' else "
            "lambda t: print(t, file=sys.stderr, flush=True))")
    _, env = _child_command(Path("-"))
    subprocess.run([sys.executable, "-c", code, json.dumps(logs), "q" if quiet else "v"],
                   env=env, stdin=subprocess.DEVNULL, check=False)


def solve_and_diagnose(source: str, run_dir: Path, name: str, solve_params: dict) -> dict:
    """What ``insproc solve SOURCE -o RUN_DIR`` and ``insproc diagnose RUN_DIR --json --html
    RUN_DIR/report.html`` do, in this process; return the log's facts for the fleet table.

    The solve step is the `solve` command's own code, called with the batch's options, so a
    batch run is exactly what `insproc solve` gives for the same log and options.
    """
    from .cli import solve as solve_command
    from .diagnostics import diagnose
    from .jsonable import to_json
    from .writers.report import write_report
    from .writers.run import load_reference, load_run, load_summary

    params = {k: tuple(v) if isinstance(v, list) else v for k, v in solve_params.items()}
    solve_command.callback(log_path=source, outdir=str(run_dir), force=True, quiet=True,
                           **params)
    result = load_run(run_dir)
    reference, truth = load_reference(run_dir, "reference"), load_reference(run_dir, "truth")
    d = diagnose(result, reference, truth)
    write_report(result, d, run_dir / "report.html", reference, truth,
                 title=f"insproc diagnosis: {name}")
    (run_dir / "diagnosis.json").write_text(json.dumps(to_json(d), indent=1, allow_nan=False))
    return to_json(run_facts(load_summary(run_dir), d, result))


def run_facts(summary: dict, diagnosis: dict, result) -> dict:
    """The fleet-table columns that one finished run gives (see :data:`FLEET_COLUMNS`)."""
    import numpy as np

    from .jsonable import to_json
    from .nav.earth import lla_difference_ned

    st = summary.get("stats") or {}
    updates = summary.get("updates") or {}
    al = summary.get("alignment") or {}
    best = result.best
    sig = (summary.get("final_sigmas") or {}).get(best.label) or {}
    pos, vel, att = (sig.get(k) or [None] * 3
                     for k in ("position_ned_m", "velocity_ned_m_s", "attitude_deg"))
    distance = None
    if len(best) > 1:
        step = lla_difference_ned(best.lla[1:], best.lla[:-1])
        distance = float(np.sum(np.hypot(step[:, 0], step[:, 1])))
    gnss_rate = None
    pos_rec = result.innovations.get("gnss_pos")
    if pos_rec is not None and len(pos_rec) > 2:
        dt = np.diff(np.asarray(pos_rec.time_s))
        dt = dt[dt > 0]
        gnss_rate = float(1.0 / np.median(dt)) if len(dt) else None
    noise = st.get("noise_model")
    checks = diagnosis.get("checks") or []
    ref = diagnosis.get("reference") or {}

    def rms(*keys):
        node = ref
        for k in keys:
            node = node.get(k) if isinstance(node, dict) else None
        return node

    return {
        "format": (summary.get("input") or {}).get("format"),
        "vehicle": ((summary.get("configuration") or {}).get("aiding") or {}).get("vehicle"),
        "duration_s": st.get("duration_s"), "distance_m": distance,
        "imu_rate_hz": st.get("imu_rate_hz"), "gnss_rate_hz": gnss_rate,
        "gnss_fixes": (st.get("gnss_quality") or {}).get("fixes"),
        "gnss_used": (updates.get("gnss_pos") or {}).get("used"),
        "gnss_rejected": (updates.get("gnss_pos") or {}).get("rejected"),
        "gnss_vel_used": (updates.get("gnss_vel") or {}).get("used"),
        "gnss_vel_rejected": (updates.get("gnss_vel") or {}).get("rejected"),
        "align_heading_source": al.get("heading_source"),
        "align_roll_sigma_deg": al.get("sigma_roll_deg"),
        "align_pitch_sigma_deg": al.get("sigma_pitch_deg"),
        "align_heading_sigma_deg": al.get("sigma_yaw_deg"),
        "noise_model": (None if noise is None else
                        json.dumps(to_json(noise), sort_keys=True, allow_nan=False)),
        "solution": best.label,
        "final_sigma_n_m": pos[0], "final_sigma_e_m": pos[1], "final_sigma_d_m": pos[2],
        "final_sigma_vn_m_s": vel[0], "final_sigma_ve_m_s": vel[1], "final_sigma_vd_m_s": vel[2],
        "final_sigma_roll_deg": att[0], "final_sigma_pitch_deg": att[1],
        "final_sigma_yaw_deg": att[2],
        "verdict": diagnosis.get("verdict"),
        "checks_pass": (diagnosis.get("counts") or {}).get("pass"),
        "checks_warn": (diagnosis.get("counts") or {}).get("warn"),
        "checks_fail": (diagnosis.get("counts") or {}).get("fail"),
        "failing_checks": "; ".join(f"{c['section']}: {c['name']}" for c in checks
                                    if c.get("verdict") == "fail"),
        "onboard": ref.get("name"),
        "onboard_horizontal_rms_m": rms("horizontal_m", "rms"),
        "onboard_vertical_rms_m": rms("position_m", "down", "rms"),
        "onboard_speed_rms_m_s": rms("horizontal_speed_m_s", "rms"),
        "onboard_yaw_rms_deg": rms("attitude_deg", "yaw", "rms"),
        "warnings": len(summary.get("warnings") or []),
        "solve_wall_s": st.get("total_wall_s"),
    }


# ---- the batch ---------------------------------------------------------------------------------------

class BatchProgress:
    """One line per finished log on a stream (stderr): done / failed / remaining, throughput."""

    def __init__(self, total: int, stream=None, enabled: bool = True):
        self.total, self.stream, self.enabled = total, stream or sys.stderr, enabled
        self.done = self.failed = self.resumed = 0
        self.t0 = time.perf_counter()

    def start(self, where: str) -> None:
        self._print(f"batch: {self.total} logs, {where}")

    def __call__(self, row: dict) -> None:
        if row["status"] == OK:
            self.done += 1
        else:
            self.failed += 1
        self.resumed += bool(row.get("resumed"))
        finished = self.done + self.failed
        solved = finished - self.resumed
        minutes = (time.perf_counter() - self.t0) / 60.0
        rate = f"{solved / minutes:.1f} logs/min" if solved and minutes > 0 else "-"
        what = ("up to date" if row.get("resumed") else
                f"{row['status']} in {row['wall_s']:.1f} s")
        err = f": {row['error']}" if row["status"] != OK and row.get("error") else ""
        self._print(f"[{finished}/{self.total}] {row['run']}: {what}{err} | {self.done} done, "
                    f"{self.failed} failed, {self.total - finished} remaining, {rate}")

    def _print(self, line: str) -> None:
        if self.enabled:
            print(line, file=self.stream, flush=True)


@contextlib.contextmanager
def _batch_lock(runs: Path) -> Iterator[None]:
    """One batch at a time per RUNS folder (they would share staging and records)."""
    with open(runs / LOCK_FILE, "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise InsprocError(f"{runs}: another insproc batch is writing into this folder; "
                               "wait for it or choose another -o") from None
        yield


def run_batch(inputs: Iterable[str], runs_dir: str | Path, solve_params: dict | None = None, *,
              jobs: int | None = None, scheduler: str | None = None,
              timeout_s: float | None = None, memory_limit: str | None = None,
              retries: int = 1, force: bool = False,
              progress: Callable[[dict], None] | None = None, quiet: bool = False) -> list[dict]:
    """Solve and diagnose every log ``inputs`` name into ``runs_dir``; write the fleet table and
    index page; return the rows (failures first, as in index.html)."""
    runs = Path(runs_dir)
    if runs.exists() and not runs.is_dir():
        raise InsprocError(f"{runs}: exists and is not a folder; choose another -o")
    if jobs is not None and jobs < 1:
        raise InsprocError(f"--jobs {jobs}: give 1 or more")
    if timeout_s is not None and not timeout_s > 0:
        raise InsprocError(f"--timeout {timeout_s:g}: give a positive number of seconds")
    if jobs is not None and scheduler is not None:
        raise InsprocError("--jobs and --scheduler: give one of them; on a Dask cluster the "
                           "workers' threads decide how many logs run at once")
    if retries < 0:
        raise InsprocError(f"--retries {retries}: give 0 or more")
    logs = find_logs(inputs, exclude=[runs])
    if not logs:
        raise InsprocError(f"no logs found in {' '.join(inputs)} (looked for "
                           f"{', '.join(LOG_SUFFIXES)} files and CSV log folders)")
    params, key = solve_options_key(solve_params_with_defaults(solve_params or {}))
    settings = BatchSettings(str(runs.resolve()), params, key, timeout_s,
                             parse_size(memory_limit), retries, force)
    job_list = [LogJob(str(p.resolve()), n, settings) for p, n in zip(logs, run_names(logs))]
    runs.mkdir(parents=True, exist_ok=True)
    report = BatchProgress(len(job_list), enabled=not quiet)
    rows: list[dict] = []
    with _batch_lock(runs):
        shutil.rmtree(runs / STAGING_DIR, ignore_errors=True)  # left by a killed batch
        if scheduler is None:
            n = jobs or os.cpu_count() or 1
            settings.warm_in_child = n > 1 and len(job_list) > 1
            if settings.warm_in_child:
                # the smallest log of each format, so its reader compiles here too
                by_format: dict = {}
                for p in sorted(logs, key=_input_size):
                    by_format.setdefault(_log_format(str(p)), str(p.resolve()))
                _warm_in_child([v for k, v in by_format.items() if k is not None], quiet)
            report.start(f"{min(n, len(job_list))} at a time on this machine")
            results = _run_local(job_list, n)
        else:
            report.start(f"on the Dask cluster at {scheduler}")
            results = _run_dask(job_list, scheduler)
        try:
            for row in results:
                rows.append(row)
                report(row)
                if progress is not None:
                    progress(row)
        finally:
            # also after Ctrl-C: the table holds every log that finished
            rows = sort_rows(rows)
            if rows:
                write_fleet(rows, runs)
            if len(rows) == len(job_list):
                # every log has its row: what is left is from supervisors that died (a killed
                # Dask worker's attempt), nothing is still being written
                shutil.rmtree(runs / STAGING_DIR, ignore_errors=True)
            with contextlib.suppress(OSError):
                (runs / STAGING_DIR).rmdir()  # empty unless a log is still being written
    return rows


def _input_size(path: Path) -> int:
    try:
        return sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() \
            else path.stat().st_size
    except OSError:
        return 0


def _run_local(job_list: list[LogJob], n: int) -> Iterator[dict]:
    from concurrent.futures import ThreadPoolExecutor, as_completed

    _STOP.clear()
    pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="insproc-batch")
    try:
        futures = [pool.submit(process_log, j) for j in job_list]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        _STOP.set()  # a Ctrl-C here kills the children of the logs still running
        pool.shutdown(wait=True, cancel_futures=True)
        _STOP.clear()


def _run_dask(job_list: list[LogJob], address: str) -> Iterator[dict]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InsprocError("--scheduler needs Dask: pip install 'insproc[dask]'") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InsprocError(f"--scheduler {address}: cannot connect to a Dask scheduler there "
                           f"({_one_line(exc)}); start one with `dask scheduler` and workers "
                           "with `dask worker ADDRESS`") from None
    with client:
        futures = client.map(process_log, job_list, pure=False,
                             key=[f"insproc-batch-{j.name}-{os.getpid()}-{time.time_ns()}"
                                  for j in job_list])
        by_key = {f.key: j for f, j in zip(futures, job_list)}
        try:
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:  # the worker died, repeatedly (KilledWorker), or so
                    job = by_key[fut.key]
                    yield _row(job, CRASHED, f"{job.source}: the Dask worker running it failed "
                               f"({type(exc).__name__}: {_one_line(exc)})", time.perf_counter())
        finally:
            client.cancel([f for f in futures if not f.done()])


def sort_rows(rows: list[dict]) -> list[dict]:
    """Failed logs first, then diagnose verdicts fail, warn, pass; by name within each."""
    def rank(r):
        sev = SEVERITY.get(r["status"], 0) if r["status"] != OK else SEVERITY.get(
            r.get("verdict") or "", 0)
        return sev, r["run"]

    return sorted(rows, key=rank)


# ---- fleet table and index page ----------------------------------------------------------------

def fleet_frame(rows: list[dict]):
    """The rows as a pandas DataFrame with the columns and dtypes of :data:`FLEET_COLUMNS`."""
    import pandas as pd

    df = pd.DataFrame([{c: r.get(c) for c in FLEET_COLUMNS} for r in rows],
                      columns=list(FLEET_COLUMNS))
    for col, dtype in FLEET_COLUMNS.items():
        if dtype in ("float64",):
            df[col] = pd.to_numeric(df[col], errors="coerce").astype(dtype)
        else:
            df[col] = df[col].astype(dtype)
    return df


def write_fleet(rows: list[dict], runs: Path) -> list[Path]:
    """fleet.parquet, fleet.csv and index.html in ``runs``, each written atomically."""
    from .fileio import atomic_file

    df = fleet_frame(rows)
    paths = [runs / "fleet.parquet", runs / "fleet.csv", runs / "index.html"]
    with atomic_file(paths[0]) as tmp:
        df.to_parquet(tmp, index=False, engine="pyarrow")
    with atomic_file(paths[1]) as tmp:
        df.to_csv(tmp, index=False)
    with atomic_file(paths[2]) as tmp:
        tmp.write_text(index_html(rows, runs), encoding="utf-8")
    return paths


def _cell(value, fmt: str = "{}") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    return html.escape(fmt.format(value))


_INDEX_COLUMNS = [  # (header, row key, number format or None for text)
    ("log", "run", None), ("status", "status", None), ("verdict", "verdict", None),
    ("fail", "checks_fail", "{}"), ("warn", "checks_warn", "{}"), ("pass", "checks_pass", "{}"),
    ("failing checks / error", None, None), ("format", "format", None),
    ("duration s", "duration_s", "{:.1f}"), ("distance m", "distance_m", "{:.0f}"),
    ("GNSS used/rejected", None, None),
    ("heading (sigma deg)", None, None),
    ("final sigma N/E m", None, None),
    ("vs onboard horiz. RMS m", "onboard_horizontal_rms_m", "{:.2f}"),
    ("wall s", "wall_s", "{:.1f}"),
]


def index_html(rows: list[dict], runs: Path) -> str:
    """A self-contained page (inline CSS and JS) with one row per log, failures first; a click
    on a column header sorts by it."""
    body = []
    for r in sort_rows(rows):
        ok = r["status"] == OK
        severity = SEVERITY.get(r["status"] if not ok else (r.get("verdict") or ""), 0)
        cells = []
        for header, key, fmt in _INDEX_COLUMNS:
            if header == "log":
                name = html.escape(r["run"])
                report = runs / r["run"] / "report.html"
                link = (f'<a href="{html.escape(r["run"])}/report.html">{name}</a>'
                        if ok and report.is_file() else name)
                cells.append(f'<td title="{html.escape(r["source"] or "")}">{link}</td>')
            elif header == "verdict":
                v = (r.get("verdict") if ok else r["status"]) or ""
                css = html.escape(v.split()[0] if v else "none")
                cells.append(f'<td data-sort="{severity}" class="v-{css}">{_cell(v)}</td>')
            elif key is not None:
                num = r.get(key)
                sort = "" if fmt is None or num is None else f' data-sort="{num}"'
                cells.append(f"<td{sort}>{_cell(num, fmt or '{}')}</td>")
            elif header.startswith("failing"):
                text = r.get("failing_checks") if ok else r.get("error")
                cells.append(f"<td class=detail>{_cell(text)}</td>")
            elif header.startswith("GNSS"):
                cells.append(f"<td>{_cell(r.get('gnss_used'))}/{_cell(r.get('gnss_rejected'))}</td>"
                             if ok else "<td></td>")
            elif header.startswith("heading"):
                cells.append(f"<td>{_cell(r.get('align_heading_source'))} "
                             f"({_cell(r.get('align_heading_sigma_deg'), '{:.1f}')})</td>"
                             if ok else "<td></td>")
            else:
                cells.append(f"<td>{_cell(r.get('final_sigma_n_m'), '{:.2f}')}/"
                             f"{_cell(r.get('final_sigma_e_m'), '{:.2f}')}</td>"
                             if ok else "<td></td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    n_ok = sum(r["status"] == OK for r in rows)
    counts = {v: sum(r["status"] == OK and r.get("verdict") == v for r in rows)
              for v in ("fail", "warn", "pass")}
    head = "".join(f"<th>{html.escape(h)}</th>" for h, _, _ in _INDEX_COLUMNS)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>insproc batch: {len(rows)} logs</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; }}
table {{ border-collapse: collapse; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.5em; vertical-align: top; }}
th {{ background: #eee; cursor: pointer; user-select: none; }}
td.detail {{ max-width: 40em; }}
.v-fail, .v-error, .v-diverged, .v-timeout, .v-out, .v-crashed {{ background: #f8c8c8; }}
.v-warn {{ background: #f8ecc0; }}
.v-pass {{ background: #cce8cc; }}
</style></head><body>
<h1>insproc batch: {len(rows)} logs</h1>
<p>{n_ok} solved ({counts['fail']} fail, {counts['warn']} warn, {counts['pass']} pass in
diagnose), {len(rows) - n_ok} failed; insproc {html.escape(__version__)}. Rows: failed logs
first, then by verdict; click a column header to sort by it. fleet.csv / fleet.parquet have
every column.</p>
<table id="fleet"><thead><tr>{head}</tr></thead>
<tbody>
{chr(10).join(body)}
</tbody></table>
<script>
document.querySelectorAll("#fleet th").forEach(function (th, col) {{
  th.addEventListener("click", function () {{
    var tbody = document.querySelector("#fleet tbody");
    var rows = Array.prototype.slice.call(tbody.rows);
    var up = th.dataset.dir !== "up";
    th.dataset.dir = up ? "up" : "down";
    function key(row) {{
      var td = row.cells[col];
      var s = td.dataset.sort !== undefined ? td.dataset.sort : td.textContent;
      var x = parseFloat(s);
      return isNaN(x) ? s.toLowerCase() : x;
    }}
    rows.sort(function (a, b) {{
      var ka = key(a), kb = key(b);
      var c = (typeof ka === typeof kb) ? (ka < kb ? -1 : ka > kb ? 1 : 0)
                                        : (typeof ka === "number" ? -1 : 1);
      return up ? c : -c;
    }});
    rows.forEach(function (r) {{ tbody.appendChild(r); }});
  }});
}});
</script>
</body></html>
"""

