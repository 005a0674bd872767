"""What a ``solve`` process loads and how it asks for memory (issue 12's 8 s target): a whole
solve of the sample log, in a process of its own as a user runs it, never imports scipy.stats
(about a second of start-up) and runs numpy with ordinary pages instead of transparent huge
pages, unless the user chose them; the kernels it calls are loaded beside the read (insproc.preload)."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sample_logs" / "sim-racetrack"

_SOLVE_THEN_REPORT = """
import atexit
import sys
from insproc.cli import main
sys.argv = ["insproc", "solve", sys.argv[1], "-o", sys.argv[2], "--force", "-q", "--tune", "off"]


@atexit.register  # the CLI ends a successful run with os._exit after the atexit handlers
def report():
    from numba.core.registry import CPUDispatcher
    # the kernels loaded from the on-disk cache (none when the run compiled them), module:name
    loaded = sorted(f"{name}:{k}" for name, mod in list(sys.modules.items())
                    if name.startswith("insproc") and mod is not None
                    for k, v in vars(mod).items()
                    if isinstance(v, CPUDispatcher) and v.__module__ == name
                    and sum(v._cache_hits.values()))
    print(",".join(loaded) or "-")
    import numpy
    print("scipy.stats" in sys.modules, numpy._core.multiarray._get_madvise_hugepage())


main()
raise AssertionError("main() returned: a successful run ends the process")
"""


def _solve(tmp_path, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", _SOLVE_THEN_REPORT, str(SIM),
                          str(tmp_path / "out")], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()[-3:]


def test_solve_imports_no_scipy_stats_and_uses_ordinary_pages(tmp_path):
    assert _solve(tmp_path)[1:] == ["False", "False"]


def test_every_kernel_a_solve_loads_is_preloaded_beside_the_read(tmp_path):
    # insproc.preload loads the cached kernels of SOLVE_KERNELS while the log is read; a kernel
    # the solve calls from Python that is not listed there would be loaded later, on the main
    # thread (0.02-0.3 CPU-s each)
    from insproc.preload import SOLVE_KERNELS

    loaded = _solve(tmp_path)[0]
    if loaded != "-":  # a cold cache compiles instead: nothing to check
        assert set(loaded.split(",")) <= set(SOLVE_KERNELS), \
            set(loaded.split(",")) - set(SOLVE_KERNELS)


def test_preload_names_real_kernels_and_loads_only_what_is_cached():
    from numba.core.registry import CPUDispatcher

    from insproc import preload

    for name in preload.SOLVE_KERNELS:
        module, function = name.split(":")
        kernel = getattr(importlib.import_module(module), function)
        assert isinstance(kernel, CPUDispatcher), name
        # every listed signature is one the cache can load (no compilation on that thread)
        for sig in preload.cached_signatures(kernel):
            assert kernel._cache.load_overload(sig, kernel.targetctx) is not None, (name, sig)
    # an import that fails on the thread is left to the code that needs the module
    preload.Preload(modules=["insproc._no_such_module"], warm_kernels=False).wait()


def test_input_hash_in_background_is_the_writers_hash(tmp_path):
    from insproc.writers.run import hash_in_background, sha256_file

    (tmp_path / "a.csv").write_bytes(b"time_s\n" + b"1.0\n" * 300_000)
    (tmp_path / "b.csv").write_bytes(b"x")
    for path in (tmp_path, tmp_path / "a.csv"):
        assert hash_in_background(path).result(timeout=60) == sha256_file(path)
    assert hash_in_background(tmp_path / "missing").result(timeout=60) is None


def test_the_users_hugepage_choice_is_kept():
    code = ("import os; os.environ['NUMPY_MADVISE_HUGEPAGE'] = '1'; import insproc.cli, numpy; "
            "print(numpy._core.multiarray._get_madvise_hugepage())")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "True"


def test_a_successful_command_ends_at_once_with_its_output_flushed():
    # insproc.cli.main leaves with os._exit(0) after the atexit handlers: the summary printed
    # to a pipe must still arrive whole, and the status must be 0
    code = ("import atexit, sys; from insproc.cli import main; "
            "atexit.register(lambda: print('atexit ran')); "
            f"sys.argv = ['insproc', 'info', {str(SIM)!r}]; main()")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "imu" in out.stdout.lower() and out.stdout.rstrip().endswith("atexit ran")
