"""The atomic whole-file write lives in the lowest layer (``insproc.fileio``), so the kernel
cache, which sits below the writers, no longer imports ``insproc.writers`` (review leftover of
session 6); there is one way to write a file atomically."""

import ast
from pathlib import Path

import insproc.writers.atomic as writers_atomic

PACKAGE = Path(__file__).resolve().parents[1] / "insproc"


def _insproc_imports(path: Path) -> set[str]:
    """The insproc modules ``path`` imports (relative imports resolved), at any depth."""
    package = ["insproc", *path.relative_to(PACKAGE).parent.parts]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            name = ".".join(base + ([node.module] if node.module else []))
            found.update([name] if node.module else [f"{name}.{a.name}" for a in node.names])
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return {n for n in found if n == "insproc" or n.startswith("insproc.")}


def test_kernel_cache_does_not_reach_up_into_the_writers():
    imports = _insproc_imports(PACKAGE / "kernel_cache.py")
    assert "insproc.fileio" in imports
    assert not any(n.startswith("insproc.writers") for n in imports)


def test_fileio_is_the_lowest_layer_and_the_one_atomic_file():
    assert _insproc_imports(PACKAGE / "fileio.py") == set()
    assert "insproc.fileio" in _insproc_imports(PACKAGE / "writers" / "atomic.py")
    assert not hasattr(writers_atomic, "atomic_file")
    defining = [p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
                if "def atomic_file(" in p.read_text()]
    assert defining == ["fileio.py"]
