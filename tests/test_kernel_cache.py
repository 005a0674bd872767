"""Compiled kernels cannot go stale: the cache folder follows a hash of all the sources.

numba's own cache=True keeps a caller's machine code when a callee in another file changes;
these tests rebuild that case in a throw-away package and check that the package's cache
set-up (insproc.kernel_cache) compiles the edited callee, and compiles the reverted one again.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from insproc import kernel_cache

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "insproc"

CALLER = """
from numba import njit
from .callee import value

@njit(cache=True)
def caller():
    return value() * 10
"""


def _write_package(root: Path, callee_value: int, keyed: bool) -> None:
    pkg = root / "fakekernels"
    pkg.mkdir(exist_ok=True)
    init = ""
    if keyed:
        init = textwrap.dedent("""
            from pathlib import Path
            from insproc.kernel_cache import use_source_keyed_cache
            use_source_keyed_cache(Path(__file__).parent)
        """)
    (pkg / "__init__.py").write_text(init)
    (pkg / "caller.py").write_text(CALLER)
    (pkg / "callee.py").write_text(
        f"from numba import njit\n\n@njit(cache=True)\ndef value():\n    return {callee_value}\n")


def _run(root: Path, cache_dir: Path) -> int:
    env = dict(os.environ)
    env["INSPROC_CACHE_DIR"] = str(cache_dir)
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(REPO)])
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", "from fakekernels.caller import caller; print(caller())"],
        cwd=root, env=env, capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


def test_plain_numba_cache_goes_stale_across_files(tmp_path):
    """The failure this module exists for: without the keyed folder, an edit is not seen."""
    _write_package(tmp_path, 1, keyed=False)
    assert _run(tmp_path, tmp_path / "cache") == 10
    _write_package(tmp_path, 2, keyed=False)  # only the callee's file changes
    assert _run(tmp_path, tmp_path / "cache") == 10  # numba still runs the old callee


def test_source_keyed_cache_follows_edits_and_reverts(tmp_path):
    _write_package(tmp_path, 1, keyed=True)
    assert _run(tmp_path, tmp_path / "cache") == 10
    _write_package(tmp_path, 2, keyed=True)
    assert _run(tmp_path, tmp_path / "cache") == 20
    _write_package(tmp_path, 1, keyed=True)  # reverting must not bring back the edited one
    assert _run(tmp_path, tmp_path / "cache") == 10
    # one folder with compiled entries per source version (insproc's own folder, empty, beside)
    compiled = [p for p in (tmp_path / "cache").iterdir() if any(p.rglob("*.nbi"))]
    assert len(compiled) == 2


def test_digest_follows_kernel_files_and_what_they_import(tmp_path):
    pkg = tmp_path / "p"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "k.py").write_text("from numba import njit\nfrom .sub.b import Y\n\n"
                              "@njit(cache=True)\ndef f():\n    return Y\n")
    (pkg / "sub" / "b.py").write_text("from ..c import Z\nY = 1\n")  # imported by the kernel
    (pkg / "c.py").write_text("Z = 1\n")  # imported by an import of the kernel
    (pkg / "cli.py").write_text("from .k import f\nprint(f())\n")  # imports kernels, not imported by them
    first = kernel_cache.source_digest(pkg)
    assert kernel_cache.source_digest(pkg) == first
    assert {p.name for p in kernel_cache.kernel_sources(pkg)} == {"k.py", "b.py", "c.py"}
    for edited in (pkg / "sub" / "b.py", pkg / "c.py", pkg / "k.py"):
        before = edited.read_text()
        edited.write_text(before + "W = 2\n")
        assert kernel_cache.source_digest(pkg) != first, edited.name
        edited.write_text(before)
        assert kernel_cache.source_digest(pkg) == first
    (pkg / "cli.py").write_text("print('edited')\n")  # no kernel can see this file
    assert kernel_cache.source_digest(pkg) == first
    (pkg / "k2.py").write_text("import numba\n\n@numba.njit\ndef g():\n    return 0\n")
    assert kernel_cache.source_digest(pkg) != first  # a new kernel file


def test_insproc_kernel_sources_leave_out_the_edges():
    sources = {p.relative_to(PKG).as_posix() for p in kernel_cache.kernel_sources(PKG)}
    assert {"estimation/ekf.py", "estimation/error_model.py", "nav/strapdown.py",
            "estimation/state_index.py", "readers/dataflash_decode.py"} <= sources
    # the command line, the pipeline and the reports cannot change compiled code
    assert not {"cli.py", "pipeline.py", "diagnostics.py", "batch.py"} & sources


def test_insproc_kernels_use_the_keyed_folder():
    from numba.core import config as numba_config

    import insproc.nav.strapdown  # noqa: F401  (decorates kernels)

    assert Path(numba_config.CACHE_DIR) == insproc.KERNEL_CACHE_DIR
    assert insproc.KERNEL_CACHE_DIR.name == kernel_cache.source_digest(Path(insproc.__file__).parent)
    # nothing is cached next to the sources any more
    assert not list(Path(insproc.__file__).parent.rglob("*.nbi"))


def test_old_versions_are_pruned(tmp_path, monkeypatch):
    from numba.core import config as numba_config

    # the call below re-points numba: restore the package's folder afterwards
    monkeypatch.setattr(numba_config, "CACHE_DIR", numba_config.CACHE_DIR)
    monkeypatch.setenv("NUMBA_CACHE_DIR", os.environ["NUMBA_CACHE_DIR"])
    monkeypatch.setenv("INSPROC_CACHE_DIR", str(tmp_path))
    for i in range(kernel_cache.KEEP_OTHER_VERSIONS + 3):
        d = tmp_path / f"old{i}"
        d.mkdir()
        os.utime(d, (1000 + i, 1000 + i))
    busy = tmp_path / "in-use-elsewhere"  # old by rank, but used a minute ago: kept
    busy.mkdir()
    os.utime(busy, (1000, 1000))
    recent = time.time() - 60
    os.utime(busy, (recent, recent))
    for i in range(3):  # rank it below the kept ones
        d = tmp_path / f"new{i}"
        d.mkdir()
    pkg = tmp_path.parent / (tmp_path.name + "-pkg")
    pkg.mkdir()
    (pkg / "m.py").write_text("")
    current = kernel_cache.use_source_keyed_cache(pkg)
    left = sorted(p.name for p in tmp_path.iterdir() if p.is_dir() and p != current)
    assert "old0" not in left and f"old{kernel_cache.KEEP_OTHER_VERSIONS + 2}" in left
    assert "in-use-elsewhere" in left and all(f"new{i}" in left for i in range(3))


def test_remembered_digest_is_the_digest_and_follows_edits(tmp_path):
    """The memo of the digest (it saves walking the imports at every start) gives what
    source_digest gives, before and after edits anywhere, and after a revert."""
    pkg = tmp_path / "p"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "k.py").write_text("from numba import njit\nfrom .c import X\n\n@njit(cache=True)\n"
                              "def f():\n    return X\n")
    (pkg / "c.py").write_text("X = 1\n")
    (pkg / "cli.py").write_text("print('hello')\n")
    root = tmp_path / "cache"
    root.mkdir()
    first = kernel_cache.source_digest(pkg)
    assert kernel_cache.remembered_digest(pkg, root) == first
    assert kernel_cache.remembered_digest(pkg, root) == first  # from the memo
    assert len(list(root.glob(".digest-*"))) == 1
    (pkg / "c.py").write_text("X = 2\n")  # what a kernel imports
    assert kernel_cache.remembered_digest(pkg, root) == kernel_cache.source_digest(pkg) != first
    (pkg / "c.py").write_text("X = 1\n")
    assert kernel_cache.remembered_digest(pkg, root) == first
    (pkg / "cli.py").write_text("print('bye')\n")  # a new memo key, the same digest
    assert kernel_cache.remembered_digest(pkg, root) == first
    assert len(list(root.glob(".digest-*"))) == 3
    (root / next(p.name for p in root.glob(".digest-*"))).write_text("damaged")
    for p in root.glob(".digest-*"):
        p.write_text("not a digest\n")
    assert kernel_cache.remembered_digest(pkg, root) == first  # a bad memo is not trusted
