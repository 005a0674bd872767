"""Atomic output: a crash or Ctrl-C never leaves a half-written output under its final name.

An output folder is built in a hidden temporary sibling (same filesystem, so the final move is
a rename) and moved into place only when everything in it has been written. A single file:
:func:`insproc.fileio.atomic_file` (a lower layer, shared with the kernel cache).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import InsprocError
from ..fileio import current_umask


def prepare_output_dir(outdir: str | Path, force: bool = False, inputs=(),
                       lock: bool = False) -> Path:
    """Check that ``outdir`` may be written; return it as a Path.

    An existing non-empty folder is refused unless ``force``, and even with ``force`` when it
    is, or contains, one of ``inputs`` (the log, the config, the alignment file: replacing the
    folder would delete them). Nothing is changed on disk, so a command can call this before a
    long computation and fail early. With ``lock`` the folder is also locked for this process
    (:func:`lock_output`), so that a second run into it is refused instead of replacing it.
    """
    outdir = Path(outdir)
    _refuse_inputs(outdir, inputs)
    if outdir.exists() and not outdir.is_dir():
        raise InsprocError(f"{outdir}: exists and is not a folder; choose another output folder")
    if outdir.is_dir() and any(outdir.iterdir()) and not force:
        raise InsprocError(
            f"{outdir}: output folder exists and is not empty; choose another one or pass "
            f"--force to replace it")
    check_writable_parent(outdir)
    if lock:
        lock_output(outdir)
    return outdir


def _refuse_inputs(outdir: Path, inputs) -> None:
    out = Path(os.path.realpath(outdir))
    for given in inputs:
        if given is None:
            continue
        real = Path(os.path.realpath(given))
        if real == out or out in real.parents:
            raise InsprocError(
                f"{outdir}: output folder is or contains the input {given}; writing there would "
                "delete it (also with --force); choose another output folder")


#: output folders this process holds a lock on: real path -> (lock file, open descriptor)
_LOCKS: dict[str, tuple[Path, int]] = {}


def _lock_path(outdir: Path) -> Path:
    """The lock file of ``outdir``: in its nearest existing ancestor (no folder is created
    before the work), named after the folder's full path."""
    import hashlib

    real = os.path.realpath(outdir)
    ancestor = Path(real).parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    digest = hashlib.sha256(real.encode()).hexdigest()[:16]
    return ancestor / f".insproc-lock-{digest}"


def lock_output(outdir: str | Path) -> None:
    """Lock ``outdir`` for this process until :func:`release_output_locks` or exit.

    An advisory ``flock`` on a lock file: the kernel drops it when the process dies, so a
    crashed run never leaves a stale lock. A folder another run holds is refused at once."""
    import fcntl

    real = os.path.realpath(outdir)
    if real in _LOCKS:
        return
    path = _lock_path(Path(outdir))
    while True:
        try:
            fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
        except OSError as exc:
            raise InsprocError(f"{outdir}: cannot create the lock file {path} "
                               f"({exc.strerror}); choose a writable output location") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise InsprocError(f"{outdir}: another insproc run is writing to this output folder "
                               "now; wait for it to finish or choose another one") from None
        # the holder before us may have removed the file after we opened it: then our lock
        # is on a file nobody else sees, so take the lock again on the current one
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            _LOCKS[real] = (path, fd)
            return
        os.close(fd)


def release_output_locks() -> None:
    """Release (and remove) every output lock this process holds."""
    for path, fd in _LOCKS.values():
        try:
            path.unlink(missing_ok=True)  # while still holding it: see lock_output
        except OSError:
            pass
        os.close(fd)
    _LOCKS.clear()


def prepare_output_file(path: str | Path) -> Path:
    """Check that the file ``path`` can be written (an existing file is replaced); nothing is
    changed on disk, so a command can call this before its work and fail early."""
    path = Path(path)
    if path.is_dir():
        raise InsprocError(f"{path}: is a folder; give a file name for the output, e.g. "
                           f"{path / 'out.json'}")
    if path.exists() and not path.is_file():
        raise InsprocError(f"{path}: exists and is not a regular file; choose another output file")
    check_writable_parent(path)
    return path


def check_writable_parent(path: Path) -> None:
    """The folder that will hold ``path`` (created with its parents when missing) can take new
    entries: probed with a temporary folder in the nearest existing ancestor, removed at once.
    Refuses a file where a folder is needed (``/dev/null/out``) and read-only or pseudo file
    systems (``/proc/x``)."""
    ancestor = Path(os.path.abspath(path)).parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InsprocError(f"{path}: cannot be created: {ancestor} is not a folder; choose "
                           "another output location")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".insproc-probe-", dir=ancestor))
    except OSError as exc:
        raise InsprocError(f"{path}: cannot be created in {ancestor} ({exc.strerror}); choose "
                           "a writable output location") from None


@contextlib.contextmanager
def output_dir(outdir: str | Path, force: bool = False) -> Iterator[Path]:
    """Context manager yielding a temporary folder; on success it becomes ``outdir``.

    Any exception (KeyboardInterrupt included) removes the temporary folder and leaves an
    existing ``outdir`` untouched. With ``force`` an existing ``outdir`` is replaced as a whole:
    old files that the new run does not write do not linger.
    """
    outdir = prepare_output_dir(outdir, force)
    outdir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.tmp-", dir=outdir.parent))
    try:
        yield tmp
        _commit_dir(tmp, outdir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _commit_dir(tmp: Path, outdir: Path) -> None:
    # mkdtemp/mkstemp create private (0700/0600) entries; give the results normal permissions.
    os.chmod(tmp, 0o777 & ~current_umask())
    old = None
    if outdir.exists():
        # Move the old folder aside first: rename cannot replace a non-empty folder. If we are
        # killed between the two renames the old results survive under the hidden name.
        old = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.old-", dir=outdir.parent))
        os.rmdir(old)
        os.rename(outdir, old)
    os.rename(tmp, outdir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)

