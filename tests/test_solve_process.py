"""What a ``solve`` process loads and how it asks for memory (issue 12's 8 s target): a whole
solve of the sample log, in a process of its own as a user runs it, never imports scipy.stats
(about a second of start-up) and runs numpy with ordinary pages instead of transparent huge
pages, unless the user chose them."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sample_logs" / "sim-racetrack"

_SOLVE_THEN_REPORT = """
import sys
from insproc.cli import main
sys.argv = ["insproc", "solve", sys.argv[1], "-o", sys.argv[2], "--force", "-q", "--tune", "off"]
try:
    main()
except SystemExit as exc:
    assert not exc.code, exc.code
import numpy
print("scipy.stats" in sys.modules, numpy._core.multiarray._get_madvise_hugepage())
"""


def _solve(tmp_path, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", _SOLVE_THEN_REPORT, str(SIM),
                          str(tmp_path / "out")], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()[-2:]


def test_solve_imports_no_scipy_stats_and_uses_ordinary_pages(tmp_path):
    assert _solve(tmp_path) == ["False", "False"]


def test_the_users_hugepage_choice_is_kept():
    code = ("import os; os.environ['NUMPY_MADVISE_HUGEPAGE'] = '1'; import insproc.cli, numpy; "
            "print(numpy._core.multiarray._get_madvise_hugepage())")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "True"
