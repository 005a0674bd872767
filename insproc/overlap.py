"""Work that does not depend on what the main thread computes meanwhile, run beside it.

``solve`` has a few independent pieces (the modules and kernels it will need while the log is
read, the GNSS error model identified from the fixes alone while the IMU is aligned, the input's
hash while the filter runs): on a second core they cost no wall time. Numpy, hashlib, pandas'
parser and zstd release the GIL in their loops, so a second Python thread gets real parallelism
there. Results are the same as run in line: each piece reads its inputs only, and its result
(or its exception) is taken where the in-line call used to be.

The pieces run one after another on one daemon thread: a thread of its own for each would
give each its own malloc arena (about 25 MB more peak memory in a 1-hour solve), and a daemon
lets an error or Ctrl-C on the main thread end the process at once.
"""

from __future__ import annotations

import queue
import threading
from concurrent.futures import Future

_jobs: queue.SimpleQueue = queue.SimpleQueue()
_worker: threading.Thread | None = None
_start_lock = threading.Lock()


def _work() -> None:
    while True:
        done, function, args, kwargs = _jobs.get()
        if not done.set_running_or_notify_cancel():
            continue
        try:
            done.set_result(function(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - raised again by .result()
            done.set_exception(exc)


def beside(function, *args, **kwargs) -> Future:
    """``function(*args, **kwargs)`` queued for the helper thread (after the jobs queued
    before it); its result or exception from ``.result()``. A job must not wait for another
    one (there is one helper thread)."""
    global _worker
    done: Future = Future()
    with _start_lock:
        if _worker is None or not _worker.is_alive():
            _worker = threading.Thread(target=_work, name="insproc-beside", daemon=True)
            _worker.start()
    _jobs.put((done, function, args, kwargs))
    return done
