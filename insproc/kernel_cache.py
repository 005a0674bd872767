"""Where numba keeps insproc's compiled kernels, so that a cached kernel never outlives its source.

numba's own cache (``@njit(cache=True)``) is keyed by the time stamp of the file that holds the
decorated function only. A kernel that calls a kernel in another file keeps its cached machine
code when the callee changes, so tests can pass on code that is no longer there (and reverting
an edit can bring back the edited version). Here the cache folder is named after a hash of
every source file a kernel can depend on (each file that decorates a kernel and every package
file it imports, transitively) and the numba and Python versions: an edit to any of them gives
a fresh folder, so every kernel is compiled from the sources as they are, while an edit to the
command line or a writer does not cost a recompile.

This must run before the first ``@njit(cache=True)`` decorator of the package is executed: numba
chooses a function's cache location when the function is decorated. ``insproc/__init__.py``
calls :func:`use_source_keyed_cache` first thing.
"""

from __future__ import annotations

import ast
import hashlib
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

#: Cache folders of other source versions kept beside the current one (most recently used).
KEEP_OTHER_VERSIONS = 6
#: A folder used this recently is never pruned: another process (another checkout, a second
#: installed version) may be compiling into it right now, s.
PRUNE_MIN_AGE_S = 24 * 3600.0


#: A source file that decorates a numba kernel (cache=True) matches this.
_KERNEL_DECORATOR = re.compile(r"@(numba\.)?(njit|jit|vectorize|guvectorize)\b|=\s*(numba\.)?njit\(")


def _imported_modules(path: Path, package_dir: Path) -> set[Path]:
    """The package's own source files that ``path`` imports (absolute or relative), anywhere
    in the file (imports inside functions included)."""
    try:
        tree = ast.parse(path.read_bytes(), filename=str(path))
    except SyntaxError:  # the import will fail anyway; hash the file alone
        return set()
    rel_parts = path.relative_to(package_dir).with_suffix("").parts
    here = list(rel_parts[:-1]) if rel_parts[-1] != "__init__" else list(rel_parts[:-1])
    found: set[Path] = set()

    def module_file(parts: list[str]) -> Path | None:
        stem = package_dir.joinpath(*parts)
        for cand in (stem.with_suffix(".py") if parts else None, stem / "__init__.py"):
            if cand is not None and cand.is_file():
                return cand
        return None

    def add(parts: list[str]) -> None:
        # The module whose names are read. Ancestor __init__ files also run on import, but a
        # kernel's globals come from the modules it names, so they are not followed.
        found_file = module_file(parts)
        if found_file is not None:
            found.add(found_file)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == package_dir.name:
                    add(parts[1:])
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)] if node.level > 1 else list(here)
                parts = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == package_dir.name:
                parts = node.module.split(".")[1:]
            else:
                continue
            submodules = [alias.name for alias in node.names
                          if module_file(parts + [alias.name]) is not None
                          and (package_dir.joinpath(*parts, alias.name).with_suffix(".py").is_file()
                               or package_dir.joinpath(*parts, alias.name).is_dir())]
            for name in submodules:  # `from . import x` naming a submodule
                add(parts + [name])
            if len(submodules) < len(node.names):  # names defined in the module itself
                add(parts)
    return found


def kernel_sources(package_dir: Path) -> list[Path]:
    """Every source file a compiled kernel can depend on: the files that decorate kernels and,
    transitively, every package file they import (sorted).

    numba reads a kernel's globals (constants, called kernels) from the modules the kernel's
    file imports, so an edit elsewhere (the command line, the writers, the reports) cannot
    change compiled code and does not need a fresh compile.
    """
    todo = [p for p in sorted(package_dir.rglob("*.py"))
            if _KERNEL_DECORATOR.search(p.read_text(encoding="utf-8", errors="replace"))]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        todo.extend(_imported_modules(path, package_dir) - seen)
    return sorted(seen)


def _versions_hash():
    """A sha256 object fed with the numba and Python versions."""
    h = hashlib.sha256()
    try:
        import importlib.metadata as md
        h.update(md.version("numba").encode())
    except Exception:  # numba not installed as a distribution: its version is unknown here
        h.update(b"numba-unknown")
    h.update(sys.version.encode())
    return h


def _files_hash(package_dir: Path, paths) -> str:
    """Hash (hex) of the numba and Python versions and the name (relative to
    ``package_dir``) and bytes of each of ``paths``, in their order."""
    h = _versions_hash()
    for path in paths:
        h.update(path.relative_to(package_dir).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def source_digest(package_dir: Path) -> str:
    """Hash (hex, 16 characters) of :func:`kernel_sources`, names and bytes.

    The numba and Python versions are part of it, since their caches are not interchangeable.
    """
    return _files_hash(package_dir, kernel_sources(package_dir))[:16]


#: memo files of :func:`remembered_digest` kept in the cache root (most recently used)
KEEP_DIGEST_MEMOS = 50
_MEMO_PREFIX = ".digest-"


def remembered_digest(package_dir: Path, root: Path) -> str:
    """:func:`source_digest` of ``package_dir``, remembered in ``root`` under a hash of every
    source file of the package (names and bytes) and the versions.

    Finding the kernel files and walking their imports (``ast``) costs 0.2-0.4 s of CPU at
    every start; hashing every file's bytes costs a few milliseconds. The digest is a function
    of those bytes and versions alone, so a memo under their hash cannot go stale: any edit
    anywhere in the package gives another key, and the digest is worked out afresh."""
    memo = root / (_MEMO_PREFIX + _files_hash(package_dir, sorted(package_dir.rglob("*.py")))[:32])
    try:
        digest = memo.read_text().strip()
        if re.fullmatch(r"[0-9a-f]{16}", digest):
            os.utime(memo)
            return digest
    except OSError:
        pass
    digest = source_digest(package_dir)
    try:  # best effort: written whole or not at all (another process may read it now)
        from .fileio import atomic_file  # only when the memo is missing

        with atomic_file(memo) as tmp:
            tmp.write_text(digest + "\n")
        # the memos' names are their prefix and 32 hex digits (not a temporary file)
        memos = sorted(root.glob(_MEMO_PREFIX + "?" * 32), key=lambda p: p.stat().st_mtime,
                       reverse=True)
        for old in memos[KEEP_DIGEST_MEMOS:]:
            old.unlink(missing_ok=True)
    except OSError:
        pass
    return digest


def cache_root() -> Path:
    """The folder that holds one cache folder per source version.

    ``INSPROC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/insproc/kernels`` (``~/.cache/...``),
    else a folder in the temporary directory when the home folder cannot be written.
    """
    explicit = os.environ.get("INSPROC_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "insproc" / "kernels"


def _writable_root() -> Path:
    root = cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=root, prefix=".probe-", delete=True)
        probe.close()
        return root
    except OSError:
        fallback = Path(tempfile.gettempdir()) / f"insproc-kernels-{os.getuid()}"
        fallback.mkdir(parents=True, exist_ok=True)
        return fallback


def _prune(root: Path, current: Path) -> None:
    """Remove cache folders of old source versions beyond the most recent few, unless used
    within :data:`PRUNE_MIN_AGE_S` (best effort)."""
    try:
        now = time.time()
        others = [p for p in root.iterdir() if p.is_dir() and p != current]
        others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
        for old in others[KEEP_OTHER_VERSIONS:]:
            if now - old.stat().st_mtime > PRUNE_MIN_AGE_S:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        pass


def use_source_keyed_cache(package_dir: Path) -> Path:
    """Point numba's cache at the folder for the current sources of ``package_dir``; return it.

    Sets ``NUMBA_CACHE_DIR``, which numba reads when it is imported (numba is not imported
    here, so that commands that never compile start fast); when numba is already imported,
    its ``config.CACHE_DIR`` is set as well. Kernels decorated after this call cache there;
    numba then keys each entry by its file as usual.
    """
    root = _writable_root()
    folder = root / remembered_digest(package_dir, root)
    folder.mkdir(parents=True, exist_ok=True)
    os.utime(folder)  # most recently used: pruning keeps it
    _prune(folder.parent, folder)
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:
        numba_config.CACHE_DIR = str(folder)
    return folder
