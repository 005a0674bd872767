"""The modules of ``solve`` imported on a second thread while the main thread reads the log.

Importing the estimator and the writers (numba, scipy.spatial, the estimation package: about
1.5 CPU-s on the project's 2-core machine) is Python code holding the GIL; reading a CSV log is
mostly pandas' tokenizer and number conversion, which release it. Started just before the read,
the imports run beside the parsing instead of before it. When the kernel cache is warm, the
same thread then loads the cached machine code of the kernels a solve calls (0.8-1.0 CPU-s on
the first calls otherwise, 0.3-0.4 of it numba's typing and target registries).

Nothing here changes what a run computes: a module is the same module whichever thread
imported it first (the import system's per-module locks make the other thread wait for it),
and a failed import is left to the ``import`` statement of the code that needs it, which then
raises the same error where it always did.
"""

from __future__ import annotations

import importlib

#: what ``insproc solve`` imports after reading the log, heaviest chains first
SOLVE_MODULES = (
    "insproc.pipeline",
    "insproc.estimation.align",
    "insproc.estimation.backward",
    "insproc.log_hints",
    "insproc.plausibility",
    "insproc.writers.run",
    "insproc.writers.export",
)


#: the kernels a solve calls from Python (the ones they call are compiled into them), in the
#: order it calls them; listed here so that their cached machine code is loaded beside the read
SOLVE_KERNELS = (
    "insproc.estimation.moment_sums:add_block",
    "insproc.nav.earth:radii",
    "insproc.nav.earth:gravity",
    "insproc.nav.earth:earth_rate_ned",
    "insproc.nav.attitude:quat_to_dcm",
    "insproc.estimation.yaw_bank:_gsf_kernel",
    "insproc.estimation.ekf:_forward_epochs",
    "insproc.estimation.smoother:rts_backward",
    "insproc.estimation.smoother:_smoothed_states",
    "insproc.writers.textfmt:_render",
    "insproc.writers.mcap_container:_message_headers",
    "insproc.writers.mcap_container:_copy_payloads",
)


def cached_signatures(kernel) -> list:
    """The argument types of every compiled version of the numba dispatcher ``kernel`` that
    its on-disk cache holds for this machine (numba's cache index; empty when it cannot be
    read)."""
    try:
        index = kernel._cache._cache_file._load_index()
        magic = kernel.targetctx.codegen().magic_tuple()
    except (AttributeError, OSError, ValueError, TypeError):  # another numba's internals
        return []
    return [key[0] for key in index if len(key) > 1 and key[1] == magic]


def load_cached_kernels(names=SOLVE_KERNELS) -> int:
    """Load the cached machine code of the kernels ``names`` ("module:function"), every
    version the cache holds, as a first call would (the first one also loads numba's typing
    and target registries); return how many versions were loaded. Only what is cached is
    loaded: nothing is compiled here."""
    loaded = 0
    for name in names:
        module, function = name.split(":")
        kernel = getattr(importlib.import_module(module), function)
        for signature in cached_signatures(kernel):
            kernel.compile(signature)
            loaded += 1
    return loaded


class Preload:
    """Imports ``modules`` (and, with ``warm_kernels``, loads the cached kernels
    :data:`SOLVE_KERNELS`) on the helper thread of :func:`insproc.overlap.beside`; :meth:`wait`
    joins it. Errors are not raised here (see the module docstring)."""

    def __init__(self, modules=SOLVE_MODULES, warm_kernels: bool = True):
        from .overlap import beside

        self._modules = tuple(modules)
        self._warm = warm_kernels
        self._done = beside(self._run)

    def _run(self) -> None:
        try:
            for name in self._modules:
                importlib.import_module(name)
            if self._warm:
                load_cached_kernels()
        except Exception:  # noqa: BLE001 - raised again by the importer that needs it
            pass

    def wait(self) -> None:
        self._done.result()
