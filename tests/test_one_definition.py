"""One definition of the degree (review leftover of session 6, from `duplicates`: six modules
each defined ``DEG = pi / 180``): ``insproc.config.DEG``, imported where it is needed.
``estimation/stationary.py`` still has its own; another branch owns that file this session."""

import math
import re
from pathlib import Path

from insproc.config import DEG

PACKAGE = Path(__file__).resolve().parents[1] / "insproc"
LEFT_THIS_SESSION = ["estimation/stationary.py"]


def test_the_degree_is_defined_once():
    assert DEG == math.radians(1.0) == math.pi / 180.0
    defining = sorted(p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
                      if re.search(r"^DEG\s*=", p.read_text(), re.M))
    assert defining == sorted(["config.py", *LEFT_THIS_SESSION])
