"""Only regular files are read: a FIFO, a socket, a device or a kernel pseudo-file is refused at
once (reading one would hang, fail half-way or read forever)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from ..errors import InsprocError

#: pseudo-filesystems whose "files" are not data (sizes of 0, reads that fail or never end)
PSEUDO_ROOTS = ("/proc", "/sys", "/dev")


def special_kind(path: str | Path) -> str | None:
    """What ``path`` is when it is not a regular file or folder ("a FIFO", ...), else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    real = os.path.realpath(path)
    if any(real == root or real.startswith(root + "/") for root in PSEUDO_ROOTS):
        return "a kernel pseudo-file"
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        return "not a regular file"
    return None


def require_regular_file(path: str | Path, what: str = "file", folder_ok: bool = False) -> Path:
    """``path`` as a Path when it is a regular file (or a folder with ``folder_ok``), else a
    one-line error naming it; never opens it, so a FIFO cannot block."""
    path = Path(path)
    if not path.exists():
        raise InsprocError(f"{path}: no such {what}")
    kind = special_kind(path)
    if kind:
        raise InsprocError(f"{path}: is {kind}, not a regular file; give the {what} itself "
                           "(copy it to a file first)")
    if path.is_dir() and not folder_ok:
        raise InsprocError(f"{path}: is a folder; give the {what} inside it")
    return path
