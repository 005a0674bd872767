"""Long logs on disk instead of in memory: the IMU increments of a long log, and the pages
of file-backed arrays handed back once a pass has used them.

A 10-hour 400 Hz log holds 14.4 million samples: its rates (as read) and its increments (what
the filter integrates) are 0.8 GB each in float64. The increments are only ever read in order,
one filter pass after another, so above :data:`SPILL_THRESHOLD_BYTES` they are written to an
unlinked temporary file and mapped: the data live in the page cache, which the kernel writes
back and reclaims under pressure, and :func:`release_pages` drops them from the process's
resident memory after each block of a pass. The file has no name from the moment it is
mapped, so no run (not even a killed one) leaves it behind.
"""

from __future__ import annotations

import mmap
import os
import tempfile

import numpy as np

from ..nav.strapdown import imu_increments, increments_from_rates

#: increments (dt, dtheta, dvel) larger than this go to disk: about 3 h of a 400 Hz log
SPILL_THRESHOLD_BYTES = 2**28
#: samples converted at a time
BLOCK = 1 << 20


def release_pages(*arrays) -> None:
    """Hand the pages of file-backed arrays (numpy memmaps) back to the kernel: the data stay
    in the file and the page cache, and come back on the next access, but no longer count in
    the process's resident memory. Arrays in memory are left alone."""
    for arr in arrays:
        mm = getattr(arr, "_mmap", None)
        if mm is not None and hasattr(mm, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
            mm.madvise(mmap.MADV_DONTNEED)


def unlinked_memmap(shape: tuple[int, ...]) -> np.memmap | None:
    """A writable float64 array mapped from a temporary file that is already deleted (its
    blocks are reserved first, so a full disk is an error here, not a crash later), or None
    where that is not possible (not POSIX, no space): then the caller keeps it in memory."""
    if os.name != "posix" or not hasattr(os, "posix_fallocate"):
        return None
    nbytes = int(np.prod(shape)) * 8
    fd, path = tempfile.mkstemp(prefix="insproc-imu-")
    try:
        os.posix_fallocate(fd, 0, max(nbytes, 1))
        return np.memmap(path, dtype=np.float64, mode="r+", shape=shape)
    except OSError:
        return None
    finally:
        os.close(fd)
        os.unlink(path)


def imu_increments_for_filter(imu):
    """``(time_s, dt, dtheta, dvel)`` as :func:`insproc.nav.strapdown.imu_increments` gives
    them, the same numbers; for a long log of rates, converted a block at a time into arrays
    on disk (see the module's docstring), so the rates and the increments are not both held
    in memory."""
    n = len(imu) - 1
    if imu.increments or n * 7 * 8 <= SPILL_THRESHOLD_BYTES:
        return imu_increments(imu)
    arrays = [unlinked_memmap(shape) for shape in ((n,), (n, 3), (n, 3))]
    if any(a is None for a in arrays):
        return imu_increments(imu)
    dt, dtheta, dvel = arrays
    for a in range(0, n, BLOCK):
        b = min(a + BLOCK, n)
        _, dt[a:b], dtheta[a:b], dvel[a:b] = increments_from_rates(
            imu.time_s[a:b + 1], imu.gyro[a:b + 1], imu.accel[a:b + 1])
        release_pages(dt, dtheta, dvel)
    return imu.time_s[1:], dt, dtheta, dvel
