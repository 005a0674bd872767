"""The first run: every kernel compiled once, in one go, after saying so.

numba compiles insproc's kernels once per version of the sources (:mod:`insproc.kernel_cache`).
Left to itself it compiles each kernel when a log first reaches it, so the first run is quiet for
minutes and every new log format compiles again later. Instead, the first ``solve`` or ``align``
of a version calls :func:`ensure_kernels`: it says what is about to happen and for about how
long, then :func:`warm_kernels` compiles everything a solve of any log format uses (each
reader's decoders, the alignment, the filter, the smoother, the writers), by running the
readers' kernels on small inputs and solving a short simulated log end to end. Every reader
hands the estimator arrays of one layout (:func:`insproc.log._one_layout`), so the same compiled
code then serves every format, and later runs start at once.

A stamp file in the cache folder records a complete warm-up; a lock file makes a second process
that starts meanwhile (a batch worker, another terminal) wait for the first instead of compiling
the same kernels into the same folder at the same time.
"""

from __future__ import annotations

import contextlib
import hashlib
import tempfile
import time
from pathlib import Path

#: cold-cache warm-up time (every kernel of every reader and of a solve, and the short solve
#: that compiles them): 81 s of CPU on the project's 2-core machine (one core compiles), 6.5 min
#: of wall time when ten other jobs shared it; see the README's set-up notes
COLD_COMPILE_ESTIMATE = "about 1.5-3 minutes"
#: the file in the cache folder that says the warm-up finished (its text: seconds it took);
#: one per installed copy of the package, since numba files its cache by source path
WARM_STAMP = "warm-up-complete"
_LOCK = ".warm-up.lock"

_warming = False  # set while warm_kernels runs: the solve inside it must not warm up again


def _folder(folder) -> Path:
    if folder is None:
        from . import KERNEL_CACHE_DIR as folder
    return Path(folder)


def cached_kernel_count(folder: str | Path | None = None) -> int:
    """Index files (``*.nbi``, one per compiled function) in the kernel cache folder."""
    folder = _folder(folder)
    if not folder.is_dir():
        return 0
    return sum(1 for _ in folder.rglob("*.nbi"))


def compiled_variant_count(folder: str | Path | None = None) -> int:
    """Compiled specialisations (``*.nbc``, one per kernel and argument types) in the cache."""
    folder = _folder(folder)
    if not folder.is_dir():
        return 0
    return sum(1 for _ in folder.rglob("*.nbc"))


def stamp_path(folder: str | Path | None = None) -> Path:
    """The warm-up stamp of this copy of the package in the cache folder ``folder``."""
    where = hashlib.sha1(str(Path(__file__).resolve().parent).encode()).hexdigest()[:8]
    return _folder(folder) / f"{WARM_STAMP}-{where}"


def cache_is_cold(folder: str | Path | None = None) -> bool:
    """True until :func:`warm_kernels` has completed for this version of the sources."""
    return not stamp_path(folder).is_file()


def announce_compilation(say, folder: str | Path | None = None) -> bool:
    """Tell the user (``say(text)``) that this first run compiles the kernels, and for about how
    long, when the cache is cold; return whether it was."""
    folder = _folder(folder)
    if _warming or not cache_is_cold(folder):
        return False
    say(f"first run of this insproc version: compiling its numerical kernels (numba) for "
        f"every log format at once, {COLD_COMPILE_ESTIMATE} (more on a busy machine); they "
        f"are cached in {folder}, so later runs of any log start at once")
    return True


@contextlib.contextmanager
def _exclusive(folder: Path):
    """Hold the warm-up lock of ``folder`` (waits while another process holds it)."""
    folder.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, numba's own cache writes are atomic renames
        yield
        return
    with open(folder / _LOCK, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def ensure_kernels(say, folder: str | Path | None = None, announce: bool = True) -> bool:
    """Before the first run's work: when the warm-up has not been done for this version of the
    sources, say so (:func:`announce_compilation`, unless ``announce`` is false because the
    caller already did) and do it (:func:`warm_kernels`); return whether it ran. Later calls
    cost one file check."""
    if _warming or not cache_is_cold(folder):
        return False
    if announce:
        announce_compilation(say, folder)
    seconds = warm_kernels(folder)
    if seconds is not None:
        say(f"kernels compiled in {seconds:.0f} s")
    return True


def warm_kernels(folder: str | Path | None = None) -> float | None:
    """Compile (or load from the cache) every kernel a solve of any log format uses; return the
    seconds it took, or None when another process had just done it.

    Meant to be called once before parallel work (``insproc batch`` before its workers start),
    so that the workers load compiled code instead of each compiling it. Safe to call from
    several processes at once: they wait for each other. The kernels are compiled into the
    cache of this process (``insproc.KERNEL_CACHE_DIR``); ``folder`` only says where the stamp
    and lock go (tests).
    """
    global _warming
    folder = _folder(folder)
    with _exclusive(folder):
        if not cache_is_cold(folder):
            return None
        t0 = time.perf_counter()
        _warming = True
        try:
            _warm_readers()
            _warm_solve()
        finally:
            _warming = False
        seconds = time.perf_counter() - t0
        stamp_path(folder).write_text(f"{seconds:.1f}\n")
        return seconds


def _warm_readers() -> None:
    """Each reader's own kernels, on inputs of the types the readers give them: bytes of a file
    (read-only uint8: ``np.memmap(mode="r")`` / ``np.frombuffer``) and int64 offsets."""
    import numpy as np

    from .readers import dataflash_decode, mcap, ulog

    buf = np.frombuffer(bytes(32), np.uint8)
    offsets = np.zeros(1, np.int64)
    dataflash_decode.scan_records(buf)
    dataflash_decode.gather_payloads(buf, offsets, 3)
    ulog._walk_messages(buf, 16)
    mcap._scan_records(buf, 8, len(buf))
    mcap.gather_rows(buf, offsets, 4)
    # a kernel that Python code calls on whatever latitude it holds: a number, one, a column
    from .nav.earth import radii

    lat = np.zeros((2, 3))
    for value in (0.5, lat[0, 0:1].reshape(()), lat[0].copy(), lat[:, 0]):
        radii(value)


def _warm_solve() -> None:
    """``insproc solve`` of a short simulated drive with baro and magnetometer, the GNSS
    latency estimated, exported as KML, GPX and GeoJSON: the alignment, the IMU choice and
    latency passes, the filter, the smoother and the writers, each compiled once."""
    from . import sim
    from .cli import cli
    from .config import preset_imu
    from .writers.csv_log import write_csv_log

    log = sim.simulate(sim.racetrack(40.0), preset_imu("consumer"), imu_rate_hz=50.0,
                       gnss_rate_hz=5.0, seed=0, baro_rate_hz=10.0, mag_rate_hz=10.0)
    with tempfile.TemporaryDirectory(prefix="insproc-warm-up-") as tmp:
        write_csv_log(log, Path(tmp) / "log")
        for flavor in ("foxglove", "ros2"):
            cli.main(["solve", str(Path(tmp) / "log"), "-o", str(Path(tmp) / flavor), "-q",
                      "--gnss-latency", "auto", "--mcap-flavor", flavor,
                      "--export", "kml,gpx,geojson"], standalone_mode=False)

