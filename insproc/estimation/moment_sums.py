"""Running sums of deviations and of their squares, read at chosen rows, in one compiled pass:
the window statistics of stationary detection (:func:`.stationary.window_stats_rows`) without
the block-sized temporaries (deviations, squares, their stack, the cumulative sums) that
``np.cumsum`` over a block needs, which took most of that detector's 0.6-0.9 CPU-s per call on
a 1-hour 400 Hz log.

No imports from the package, so that editing the detector does not recompile the kernels.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def add_block(block, ref, first_row, ends, q, sums, out):
    """Add the rows of ``block`` (k columns; rows ``first_row ..`` of the stream) to the
    running ``sums`` (2k,): columns ``0..k-1`` the deviations ``block - ref``, ``k..2k-1``
    their squares, each column added in row order, the additions ``np.cumsum`` makes (so the
    same numbers). Before the row numbered ``ends[q]`` is added, the sums so far (of the rows
    before it) go to ``out[q]``, for the sorted ``ends`` from index ``q`` on; returns the next
    ``q``."""
    n, k = block.shape
    m = len(ends)
    for i in range(n):
        row = first_row + i
        while q < m and ends[q] == row:
            for j in range(2 * k):
                out[q, j] = sums[j]
            q += 1
        for j in range(k):
            d = block[i, j] - ref[j]
            sums[j] += d
            sums[k + j] += d * d
    return q
