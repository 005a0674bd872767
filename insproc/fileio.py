"""Whole-file writes for every layer: a crash or Ctrl-C never leaves a half-written file under
its final name. The lowest layer (no insproc import), so the kernel cache below the writers can
use it too; output folders, locks and the checks before a run stay in
:mod:`insproc.writers.atomic`."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def current_umask() -> int:
    """The process's file-creation mask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Context manager yielding a temporary path next to ``path``; on success it replaces
    ``path`` (os.replace) with the permissions of a normally created file, on any exception
    (KeyboardInterrupt included) it is deleted."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
