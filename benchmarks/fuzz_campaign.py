"""Long fuzz campaign over insproc's inputs (issue 15): damaged logs of every format, damaged
CSV folders, random TOML configs and option values, damaged solve outputs for ``diagnose``.

    python benchmarks/fuzz_campaign.py [--seed 0] [--scale 1]

Prints the number of calls per outcome (ok, flagged, clean error, and the violations:
traceback, hang, stderr, input, partial, implausible) and each violation. Exit status 1 when
there is any violation. ``tests/test_fuzz.py`` runs a short version of the same in CI; this
is the benchmark-style run (minutes).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import fuzz_cases as fc  # noqa: E402

VIOLATIONS = ("traceback", "hang", "stderr", "input", "partial", "implausible")


def make_small_log(folder: Path, duration: float = 60.0) -> Path:
    """The first ``duration`` seconds of the bundled simulated drive as a CSV log folder:
    enough rest and motion to align and solve in a few seconds."""
    source = ROOT / "sample_logs" / "sim-racetrack"
    folder.mkdir(parents=True)
    for name in ("imu.csv", "gnss.csv", "truth.csv"):
        lines = (source / name).read_text().splitlines()
        keep = [ln for ln in lines[1:] if float(ln.split(",", 1)[0]) <= duration]
        (folder / name).write_text("\n".join([lines[0], *keep]) + "\n")
    return folder


def campaign(work: Path, seed: int = 0, scale: float = 1.0, timeout_s: float = 120.0,
             echo=print):
    """Run the campaign in ``work``; return (counts, violations)."""
    rng = np.random.default_rng(seed)
    n = lambda k: max(1, int(round(k * scale)))  # noqa: E731
    small = make_small_log(work / "small")
    good = work / "good-run"
    outcome, detail = fc.run_call(fc.Call("solve good", ["solve", small, "-o", good, "-q",
                                                         "--rate", "2"], [small], good), 900)
    assert outcome == "ok", detail
    calls = []
    calls += list(fc.reader_calls(rng, work, n(6), solve_every=3))
    calls += list(fc.csv_calls(rng, small, work, n(40)))
    for i in range(n(60)):
        cfg = work / f"c{i}.toml"
        cfg.write_text(fc.toml_text(rng))
        out = work / f"out-toml{i}"
        calls.append(fc.Call(f"solve --config {cfg.read_text()!r}",
                             ["solve", small, "-o", out, "-q", "--rate", "2", "--config", cfg],
                             [small, cfg], out))
    for i in range(n(60)):
        args = fc.option_args(rng)
        out = work / f"out-opt{i}"
        calls.append(fc.Call(f"solve {' '.join(args)}",
                             ["solve", small, "-o", out, "-q", "--rate", "2", *args], [small],
                             out))
    calls += list(fc.diagnose_calls(rng, good, work, n(40)))
    counts = collections.Counter()
    violations = []
    t0 = time.perf_counter()
    verbose = bool(os.environ.get("INSPROC_FUZZ_VERBOSE"))
    for call in calls:
        if verbose:
            echo(f"call: {call.label}")
        outcome, detail = fc.run_call(call, timeout_s)
        counts[outcome] += 1
        if outcome in VIOLATIONS:
            violations.append((call.label, outcome, detail))
            echo(f"VIOLATION {outcome}: {call.label}: {detail}")
    counts["calls"] = len(calls) + 1
    counts["wall_s"] = round(time.perf_counter() - t0, 1)
    return counts, violations


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale", type=float, default=1.0, help="multiplies every case count")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="insproc-fuzz-") as tmp:
        counts, violations = campaign(Path(tmp), args.seed, args.scale)
    print(" ".join(f"{k}={v}" for k, v in sorted(counts.items())))
    sys.exit(1 if violations else 0)


if __name__ == "__main__":
    main()
