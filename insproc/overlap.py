"""Work that does not depend on what the main thread computes meanwhile, run beside it.

``solve`` has a few independent pieces (the GNSS error model identified from the fixes alone
while the IMU is aligned; the input's hash while the filter runs): on a second core they cost
no wall time. Numpy, hashlib and zstd release the GIL in their loops, so a second Python thread
gets real parallelism there. Results are the same as run in line: each piece reads its inputs
only, and its result (or its exception) is taken where the in-line call used to be.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future


def beside(function, *args, **kwargs) -> Future:
    """``function(*args, **kwargs)`` started on a daemon thread; its result or exception from
    ``.result()``. A daemon, so that an error or Ctrl-C on the main thread leaves at once."""
    done: Future = Future()

    def run() -> None:
        try:
            done.set_result(function(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - raised again by .result()
            done.set_exception(exc)

    threading.Thread(target=run, name=f"insproc-{getattr(function, '__name__', 'job')}",
                     daemon=True).start()
    return done
