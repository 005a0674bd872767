"""Real logs with no option (issue 10): coverage of the IMU+GNSS span and disagreement with the
onboard estimator, optionally before and after a revision.

    python benchmarks/real_log_accuracy.py [--logs DIR] [--tune on|off] [--before REV]

Every log under ``--logs`` (default ``../shared/logs`` beside the repository, else
``/work/shared/logs``) is read and solved as ``insproc solve LOG`` does with no option (the
vehicle profile and rotation hint the log shows, the IMU that fits the GNSS best; ``--tune``
as given, default the CLI's default). Printed per log:

* coverage: the solution's share of the IMU+GNSS span, and that span;
* against the onboard estimator (EKF2/EKF3/NKF/XKF, the tlog's GLOBAL_POSITION_INT+ATTITUDE,
  as the reader names it) at the solution epochs inside its span: RMS of the horizontal
  position difference, of the velocity difference (3-D), and of the yaw difference; a log
  without an onboard estimator shows "-";
* against the simulator's truth when the log carries one (the SITL tlog's SIMSTATE);
* against the GNSS fixes: RMS of our velocity minus the fix's and of the onboard estimator's
  minus it, and the comparison with the onboard estimator again over the epochs where its
  velocity agrees with the fixes (an onboard filter that has diverged is no reference);
* or why the log is refused (no IMU, no GNSS, too little overlap): a refusal is the right
  answer for those, and is printed as such.

``--before REV`` also runs the same script on ``git archive REV`` of this repository (in a
temporary folder, its own kernel cache directory) and prints the two tables together: the
"before" column is REV, the "after" one the working tree. The onboard estimator is not the
truth: a difference of a metre or a few degrees of yaw is its error as much as ours (the
onboard filters start from a magnetometer heading; ours may not trust it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SUFFIXES = (".bin", ".tlog", ".ulg", ".csv", ".mcap")


def default_logs() -> Path:
    for p in (ROOT.parent / "shared" / "logs", Path("/work/shared/logs")):
        if p.is_dir():
            return p
    return ROOT.parent / "shared" / "logs"


def cli_tune_default() -> str:
    """The default of ``insproc solve --tune`` in this tree."""
    from insproc.cli import solve as solve_cmd

    for p in solve_cmd.params:
        if p.name == "tune":
            return str(p.default)
    return "off"


def _rms(x) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if len(x) else None


def against(sol, traj) -> dict | None:
    """RMS horizontal position (m), velocity (m/s) and yaw (deg) of ``sol`` minus ``traj``."""
    from insproc.diagnostics import reference_differences

    if traj is None:
        return None
    dd = reference_differences(sol, traj)
    if dd is None:
        return None
    out = {"name": traj.name, "overlap_s": float(dd["time_s"][-1] - dd["time_s"][0])}
    p, v, a = dd["position"], dd["velocity"], dd["attitude"]
    out["horizontal_m"] = None if p is None else _rms(np.hypot(p[:, 0], p[:, 1]))
    out["velocity_m_s"] = None if v is None else _rms(np.linalg.norm(v, axis=1))
    out["yaw_deg"] = None if a is None else _rms(np.degrees(a[:, 2]))
    return out


#: the onboard estimator is taken as a reference only where its velocity lies within this many
#: of the fix's velocity sigmas (and at least ONBOARD_MIN_M_S) of the GNSS velocity: an onboard
#: filter that has diverged (the sample copter's EKF1 after its flip: 7 m/s north and 13 m/s
#: down while the fixes and the IMU show it lying still) is not a reference there
ONBOARD_GATE_SIGMAS = 5.0
ONBOARD_MIN_M_S = 1.0


def against_gnss(sol, traj, gnss, latency_s: float = 0.0) -> dict | None:
    """RMS (3-D, m/s) of our velocity minus the GNSS velocity and of the onboard estimator's
    minus it, at the fixes (each at its time minus the GNSS latency the run used) inside both
    spans, and the RMS against the onboard estimator (horizontal m, velocity m/s, yaw deg) over
    the solution epochs within 0.5 s of a fix where the onboard velocity agrees with GNSS (see
    ONBOARD_GATE_SIGMAS), with the share of those epochs."""
    from insproc.diagnostics import reference_differences

    if traj is None or traj.vel_ned is None or gnss is None or gnss.vel_ned is None:
        return None
    dd = reference_differences(sol, traj)
    if dd is None or dd["velocity"] is None:
        return None
    ok = np.isfinite(gnss.vel_ned).all(axis=1) & gnss.usable()
    tg = gnss.time_s[ok] - latency_s
    inside = (tg >= max(sol.time_s[0], traj.time_s[0])) & (tg <= min(sol.time_s[-1],
                                                                     traj.time_s[-1]))
    tg, vg = tg[inside], gnss.vel_ned[ok][inside]
    if len(tg) < 2:
        return None
    sg = (np.nanmax(gnss.vel_sigma_ned[ok][inside], axis=1) if gnss.vel_sigma_ned is not None
          else np.zeros(len(tg)))

    def at(t, v):
        return np.column_stack([np.interp(tg, t, v[:, k]) for k in range(3)])

    ours = np.linalg.norm(at(sol.time_s, sol.vel_ned) - vg, axis=1)
    onboard = np.linalg.norm(at(traj.time_s, traj.vel_ned) - vg, axis=1)
    agree_fix = np.isfinite(onboard) & (
        onboard < np.maximum(ONBOARD_GATE_SIGMAS * np.nan_to_num(sg), ONBOARD_MIN_M_S))
    t = dd["time_s"]
    j = np.clip(np.searchsorted(tg, t), 1, len(tg) - 1)
    j = np.where(np.abs(tg[j - 1] - t) < np.abs(tg[j] - t), j - 1, j)
    agree = agree_fix[j] & (np.abs(tg[j] - t) <= 0.5)
    out = {"ours_vs_gnss_m_s": _rms(ours), "onboard_vs_gnss_m_s": _rms(onboard),
           "agree_fraction": float(agree.mean())}
    p, v, a = dd["position"], dd["velocity"], dd["attitude"]
    out["agree_horizontal_m"] = None if p is None else _rms(np.hypot(p[agree, 0], p[agree, 1]))
    out["agree_velocity_m_s"] = _rms(np.linalg.norm(v[agree], axis=1))
    out["agree_yaw_deg"] = None if a is None else _rms(np.degrees(a[agree, 2]))
    return out


def one_log(path: Path, tune: bool) -> dict:
    from insproc.config import load_config
    from insproc.errors import InsprocError
    from insproc.pipeline import SolveOptions, solve
    from insproc.readers import read_log

    row = {"log": str(path.relative_to(path.parents[1]))}
    cpu = time.process_time()
    try:
        log = read_log(str(path))
        result = solve(log, load_config(None, None, None),
                       SolveOptions(choose_imu=True, tune=tune))
    except InsprocError as exc:
        row["refused"] = str(exc).splitlines()[0]
        row["cpu_s"] = time.process_time() - cpu
        return row
    cov = result.stats["coverage"]
    row.update(coverage=cov["fraction_covered"], span_s=cov["imu_gnss_span_s"],
               solution_span_s=cov["solution_span_s"],
               not_navigated=cov.get("imu_only", {}).get("not_navigated_s"),
               reference=against(result.best, log.reference),
               truth=against(result.best, log.truth),
               gnss=against_gnss(result.best, log.reference, log.gnss,
                                 result.stats.get("gnss_latency_s_used", 0.0)),
               cpu_s=time.process_time() - cpu)
    return row


def run_all(logs: Path, tune: bool) -> list[dict]:
    rows = []
    for path in sorted(p for p in logs.rglob("*") if p.suffix.lower() in SUFFIXES):
        rows.append(one_log(path, tune))
        print(f"{rows[-1]['log']}: done in {rows[-1]['cpu_s']:.0f} s CPU", file=sys.stderr)
    return rows


def run_revision(rev: str, logs: Path, tune: str) -> list[dict]:
    """This script run on ``git archive REV`` (the same options), its rows."""
    with tempfile.TemporaryDirectory(prefix="real-log-accuracy-") as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        script = Path(tmp) / "benchmarks" / Path(__file__).name
        script.parent.mkdir(exist_ok=True)
        script.write_text(Path(__file__).read_text())
        out = Path(tmp) / "rows.json"
        subprocess.run([sys.executable, str(script), "--logs", str(logs), "--tune", tune,
                        "--json", str(out)], check=True, env=dict(os.environ))
        return json.loads(out.read_text())


def _f(x, fmt) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def cells(row: dict | None) -> list[str]:
    if row is None:
        return ["?"] * 7
    if "refused" in row:
        return ["refused"] + [""] * 6
    ref, tru = row.get("reference") or {}, row.get("truth") or {}
    return [f"{100 * row['coverage']:.1f}%", _f(ref.get("horizontal_m"), ".2f"),
            _f(ref.get("velocity_m_s"), ".3f"), _f(ref.get("yaw_deg"), ".1f"),
            _f(tru.get("horizontal_m"), ".2f"), _f(tru.get("velocity_m_s"), ".3f"),
            _f(tru.get("yaw_deg"), ".1f")]


def gnss_cells(row: dict | None) -> list[str]:
    g = (row or {}).get("gnss")
    if not g:
        return ["-"] * 6
    return [_f(g.get("ours_vs_gnss_m_s"), ".3f"), _f(g.get("onboard_vs_gnss_m_s"), ".3f"),
            f"{100 * g['agree_fraction']:.1f}%", _f(g.get("agree_horizontal_m"), ".2f"),
            _f(g.get("agree_velocity_m_s"), ".3f"), _f(g.get("agree_yaw_deg"), ".1f")]


def print_table(after: list[dict], before: list[dict] | None, rev: str | None) -> None:
    heads = ["cover", "hor m", "vel m/s", "yaw deg", "T hor", "T vel", "T yaw"]
    by_log = {r["log"]: r for r in before or []}
    print("onboard estimator (hor/vel/yaw: RMS of ours minus it); T: against the simulator "
          "truth, where the log has one")
    line = f"{'log':40s} " + " ".join(f"{h:>8s}" for h in heads)
    if before is not None:
        print(f"{'':40s} {'after (working tree)':^62s} | {'before (' + rev + ')':^62s}")
        line += " | " + " ".join(f"{h:>8s}" for h in heads)
    print(line)
    for r in after:
        text = f"{r['log']:40s} " + " ".join(f"{c:>8s}" for c in cells(r))
        if before is not None:
            text += " | " + " ".join(f"{c:>8s}" for c in cells(by_log.get(r["log"])))
        print(text)
    print()
    print("velocity against the GNSS fixes (ours / the onboard's, RMS m/s), and against the "
          f"onboard estimator where its velocity agrees with GNSS (within "
          f"{ONBOARD_GATE_SIGMAS:g} sigma, at least {ONBOARD_MIN_M_S:g} m/s): share, hor/vel/yaw")
    heads2 = ["ours-G", "onb-G", "agree", "hor m", "vel m/s", "yaw deg"]
    line = f"{'log':40s} " + " ".join(f"{h:>8s}" for h in heads2)
    if before is not None:
        line += " | " + " ".join(f"{h:>8s}" for h in heads2)
    print(line)
    for r in after:
        if not r.get("gnss"):
            continue
        text = f"{r['log']:40s} " + " ".join(f"{c:>8s}" for c in gnss_cells(r))
        if before is not None:
            text += " | " + " ".join(f"{c:>8s}" for c in gnss_cells(by_log.get(r["log"])))
        print(text)
    print()
    for r in after:
        b = by_log.get(r["log"], {})
        for label, x in (("after", r), ("before", b if before is not None else None)):
            if not x:
                continue
            if "refused" in x:
                print(f"{r['log']} ({label}): refused: {x['refused']}")
            else:
                s0, s1 = x["span_s"]
                a0, a1 = x["solution_span_s"]
                extra = (f"; IMU only, not navigated {x['not_navigated'][0]:.1f}-"
                         f"{x['not_navigated'][1]:.1f} s" if x.get("not_navigated") else "")
                ref = x.get("reference") or {}
                print(f"{r['log']} ({label}): span {s0:.2f}-{s1:.2f} s, solution {a0:.2f}-"
                      f"{a1:.2f} s{extra}; onboard: {ref.get('name', 'none')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", type=Path, default=default_logs(), help="folder of real logs")
    ap.add_argument("--tune", choices=("on", "off"), default=None,
                    help="noise identification (default: the CLI's default in this tree)")
    ap.add_argument("--before", metavar="REV", default=None,
                    help="also run git revision REV (e.g. 9130e75) and print both")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    tune = args.tune or cli_tune_default()
    print(f"--tune {tune}" + ("" if args.tune else " (the CLI's default)"), file=sys.stderr)
    before = run_revision(args.before, args.logs, tune) if args.before else None
    after = run_all(args.logs, tune == "on")
    if args.json:
        args.json.write_text(json.dumps(after, indent=1))
        return 0
    print(f"real logs in {args.logs}, solved with no option, --tune {tune}")
    print_table(after, before, args.before)
    return 0


if __name__ == "__main__":
    sys.exit(main())
