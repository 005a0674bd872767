"""What the first run says before it goes quiet: numba compiles insproc's kernels once per
version of the sources (:mod:`insproc.kernel_cache`), which takes a minute or two on a small
machine; the commands say so before they start, instead of seeming to hang."""

from __future__ import annotations

from pathlib import Path

#: cold-cache compile time of a full `solve` (readers, alignment, filter, smoother, writers)
#: measured on the project's 2-core CI machine; see the README's "First run" notes
COLD_COMPILE_ESTIMATE = "about 1-4 minutes"


def cached_kernel_count(folder: str | Path | None = None) -> int:
    """Index files (``*.nbi``, one per compiled function) in the kernel cache folder."""
    if folder is None:
        from . import KERNEL_CACHE_DIR as folder
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    return sum(1 for _ in folder.rglob("*.nbi"))


def cache_is_cold(folder: str | Path | None = None) -> bool:
    """True when no kernel of this version of the sources has been compiled yet."""
    return cached_kernel_count(folder) == 0


def announce_compilation(say, folder: str | Path | None = None) -> bool:
    """Tell the user (``say(text)``) that this first run compiles the kernels, and for about how
    long, when the cache is cold; return whether it was."""
    if folder is None:
        from . import KERNEL_CACHE_DIR as folder
    if not cache_is_cold(folder):
        return False
    say(f"first run of this insproc version: compiling its numerical kernels (numba), "
        f"{COLD_COMPILE_ESTIMATE} on a 2-core machine; they are cached in {folder}, so later "
        "runs start at once")
    return True
