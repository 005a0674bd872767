"""Start-up cases of issue 10, end to end: coverage and accuracy of ``solve`` with no option,
against the same data solved from the true initial state.

    python benchmarks/startup_coverage.py [--scenario NAME ...] [--seeds 0,1,2,3]
    python benchmarks/startup_coverage.py --backward-check

For each start-up scenario of ``insproc simulate`` (consumer IMU, 200 Hz IMU, 10 Hz GNSS, the
scenario's own vibration, as ``insproc simulate --scenario NAME`` writes it) the log goes
through a CSV log folder and the CSV reader, exactly as a user's run does, and is solved twice:

* ``default``: no option (the alignment anywhere + backward pass + forward filter + smoother);
* ``true init``: the filter started at the first IMU+GNSS epoch from the truth's attitude and
  velocity (sigmas 0.1 deg level, 0.5 deg yaw, 0.05 m/s), biases unknown (preset sigmas).

Printed per scenario and run: coverage of the IMU+GNSS span, RMS of the smoothed position
(horizontal, vertical), velocity, level and yaw errors against the truth, and the fraction of
epochs where each component's error lies within 2 sigma (n, e, d, vn, ve, vd, roll, pitch,
yaw; about 95 % is consistent, the issue asks 85-99.5 %), then the same pooled over the seeds.

``--true-yaw-sigma DEG`` widens the true start's yaw sigma. With 0.5 deg the true start
holds a heading the data may not: the pedestrian's in-motion heading needs about 35 s of
walking, and the default run starts there with about 5 deg. With that sigma (4.77 deg) the
true start gives the default run's figures (seed 1: yaw RMS 2.26 vs 2.35 deg, the first 10 s
4.65 vs 5.01 deg at the same 2.3 deg sigma), so the gap to the 0.5 deg run is information,
not the start-up path; the over-confident stretches (seed 1 the first 10 s, seed 0 after
57 s) are the filter's in-motion heading on a walker.

One realisation says little about consistency: its errors wander slowly, so the fraction of
its epochs within 2 sigma is a handful of independent samples. Seed 0 of the pedestrian
(72 % of yaw within 2 sigma) and of the hovering copter (58 %) are such draws: the run from
the true initial state gives the same fractions there (70 %, 58 %), while seeds 1-3 give
86-100 %. The pooled rows are the consistency figure; the per-seed rows compare the default
run with the true-initial-state run on the same data.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insproc import sim  # noqa: E402
from insproc.config import load_config, preset_imu  # noqa: E402
from insproc.nav.attitude import wrap_angle  # noqa: E402
from insproc.nav.earth import A  # noqa: E402

COMPONENTS = ("n", "e", "d", "vn", "ve", "vd", "roll", "pitch", "yaw")
TRUE_LEVEL_SIGMA = math.radians(0.1)
TRUE_YAW_SIGMA = math.radians(0.5)
TRUE_VEL_SIGMA = 0.05
#: noise identification in both runs (--tune; default the CLI's default)
TUNE = False


def cli_tune_default() -> str:
    """The default of ``insproc solve --tune`` in this tree."""
    from insproc.cli import solve as solve_cmd

    return str(next((p.default for p in solve_cmd.params if p.name == "tune"), "off"))


def simulated_log(name: str, seed: int, workdir: Path):
    """The scenario as ``insproc simulate`` writes it, read back by the CSV reader."""
    from insproc.api import read_log
    from insproc.writers.csv_log import write_csv_log

    duration = sim.STARTUP_SCENARIOS[name]
    traj = sim.SCENARIOS[name](duration)
    log = sim.simulate(traj, preset_imu("consumer"), imu_rate_hz=200.0, gnss_rate_hz=10.0,
                       seed=seed, gnss=sim.GnssModel(), **sim.SCENARIO_OPTIONS.get(name, {}))
    folder = workdir / name
    write_csv_log(log, folder, force=True)
    return read_log(folder), log.truth


def true_alignment(log, truth):
    """An Alignment at the first IMU+GNSS epoch holding the truth's attitude and velocity."""
    from insproc.estimation.align import Alignment

    cfg = load_config(None, None, None)
    t0 = max(float(log.imu.time_s[0]), float(log.gnss.time_s[log.gnss.usable()][0]))
    k = int(np.searchsorted(truth.time_s, t0))
    imu = cfg.imu
    return Alignment(
        time_s=float(truth.time_s[k]), euler=truth.euler[k].copy(),
        euler_sigma=np.array([TRUE_LEVEL_SIGMA, TRUE_LEVEL_SIGMA, TRUE_YAW_SIGMA]),
        heading_source="truth", stationary_periods=[], window=None,
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3),
        gyro_bias_sigma=np.full(3, imu.gyro_bias_sigma),
        accel_bias_sigma=np.full(3, imu.accel_bias_sigma), gyro_arw_rad_sqrt_s=None,
        accel_vrw_m_s_sqrt_s=None, stationary=False, vel_ned=truth.vel_ned[k].copy(),
        lla=truth.lla[k].copy())


def errors_against_truth(sol, truth) -> dict:
    """RMS and 2-sigma fractions of a NavSolution against the truth (interpolated)."""
    t = sol.time_s
    inside = (t >= truth.time_s[0]) & (t <= truth.time_s[-1])
    t = t[inside]

    def at(x):
        return np.column_stack([np.interp(t, truth.time_s, x[:, i]) for i in range(3)])

    lla, vel = at(truth.lla), at(truth.vel_ned)
    eul_t = np.column_stack([np.interp(t, truth.time_s, np.unwrap(truth.euler[:, i]))
                             for i in range(3)])
    d_pos = np.column_stack([(sol.lla[inside, 0] - lla[:, 0]) * A,
                             (sol.lla[inside, 1] - lla[:, 1]) * A * np.cos(lla[:, 0]),
                             -(sol.lla[inside, 2] - lla[:, 2])])
    d_vel = sol.vel_ned[inside] - vel
    d_att = wrap_angle(sol.euler[inside] - eul_t)
    err = np.column_stack([d_pos, d_vel, d_att])
    sig = np.column_stack([sol.pos_sigma_ned[inside], sol.vel_sigma_ned[inside],
                           sol.euler_sigma[inside]])
    return {
        "horizontal_m": float(np.sqrt(np.mean(d_pos[:, 0] ** 2 + d_pos[:, 1] ** 2))),
        "vertical_m": float(np.sqrt(np.mean(d_pos[:, 2] ** 2))),
        "velocity_m_s": float(np.sqrt(np.mean(np.sum(d_vel ** 2, axis=1)))),
        "level_deg": float(np.degrees(np.sqrt(np.mean(d_att[:, 0] ** 2 + d_att[:, 1] ** 2)))),
        "yaw_deg": float(np.degrees(np.sqrt(np.mean(d_att[:, 2] ** 2)))),
        "within_2sigma": {c: float(np.mean(np.abs(err[:, i]) <= 2.0 * sig[:, i]))
                          for i, c in enumerate(COMPONENTS)},
    }


def pooled(rows: list[dict]) -> dict:
    """Rows of several seeds combined: RMS over all epochs, fractions averaged."""
    out = dict(rows[0], seed="all")
    for k in ("horizontal_m", "vertical_m", "velocity_m_s", "level_deg", "yaw_deg"):
        out[k] = float(np.sqrt(np.mean([r[k] ** 2 for r in rows])))
    out["coverage"] = min(r["coverage"] for r in rows)
    out["alignment_s"] = float("nan")
    out["within_2sigma"] = {c: float(np.mean([r["within_2sigma"][c] for r in rows]))
                            for c in COMPONENTS}
    return out


def run_case(name: str, seed: int, workdir: Path) -> list[dict]:
    from insproc.pipeline import SolveOptions, solve

    log, truth = simulated_log(name, seed, workdir)
    rows = []
    for label, options in (("default", SolveOptions(tune=TUNE)),
                           ("true init", SolveOptions(alignment=true_alignment(log, truth),
                                                      tune=TUNE))):
        wall = time.perf_counter()
        result = solve(log, load_config(None, None, None), options)
        cov = result.stats["coverage"]
        rows.append({"scenario": name, "run": label, "seed": seed, "coverage": cov["fraction_covered"],
                     "alignment_s": cov["alignment_time_s"],
                     "wall_s": time.perf_counter() - wall,
                     **errors_against_truth(result.best, truth)})
    return rows


def backward_check() -> None:
    """The backward part on its own (issue 10): the simulated drive of
    ``tests/backward_scenario.py`` (industrial IMU, 1 m GNSS, rest only at the end) aligned on
    its final rest only, so its first half is processed backwards from there; its first half
    against the truth and against the run started from the true state at the first fix."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import backward_scenario as bsc

    from insproc.pipeline import SolveOptions, solve

    log = bsc.drive()
    cfg = bsc.config()
    t_end = float(log.imu.time_s[-1])
    win = (t_end - bsc.END_REST_S + 2.0, t_end - 1.0)
    end_opts = dict(align_window=win, initial_yaw=bsc.yaw_at(log, win[0]),
                    initial_yaw_sigma=math.radians(1.0))
    runs = {"aligned at the end only": solve(log, cfg, SolveOptions(**end_opts)),
            "true state at the start": solve(log, cfg, SolveOptions(
                alignment=bsc.true_alignment(log, float(log.gnss.time_s[0])))),
            "end only, no backward pass": solve(log, cfg, SolveOptions(**end_opts,
                                                                       whole_log=False))}
    mid = 0.5 * (log.imu.time_s[0] + log.imu.time_s[-1])
    print("backward part: drive aligned on its final rest; first half (smoothed) against truth")
    print(f"{'run':28s} {'cover':>6s} {'pos m':>6s} {'vel m/s':>8s} {'lvl deg':>8s} "
          f"{'yaw deg':>8s} {'2-sigma %':>9s}")
    for name, res in runs.items():
        sol = res.smoothed
        first = sol.time_s < mid
        cover = res.stats["coverage"]["fraction_covered"]
        if not first.any():
            print(f"{name:28s} {100 * cover:5.1f}%  (no solution in the first half)")
            continue
        e_pos, e_vel, e_att = bsc.errors(log, sol, first)
        inside = np.concatenate([np.abs(e_pos) < 2 * sol.pos_sigma_ned[first],
                                 np.abs(e_vel) < 2 * sol.vel_sigma_ned[first],
                                 np.abs(e_att) < 2 * sol.euler_sigma[first]], axis=1)
        print(f"{name:28s} {100 * cover:5.1f}% {bsc.rms(e_pos):6.3f} {bsc.rms(e_vel):8.4f} "
              f"{np.degrees(bsc.rms(e_att[:, :2])):8.3f} {np.degrees(bsc.rms(e_att[:, 2:])):8.3f} "
              f"{100 * inside.mean():9.1f}")


def print_table(rows: list[dict]) -> None:
    head = (f"{'scenario':15s} {'seed':>4s} {'run':9s} {'cover':>6s} {'align':>6s} {'hor m':>6s} "
            f"{'ver m':>6s} {'vel':>6s} {'lvl deg':>7s} {'yaw deg':>7s}  "
            + " ".join(f"{c:>5s}" for c in COMPONENTS) + "  (% within 2 sigma)")
    print(head)
    for r in rows:
        w = r["within_2sigma"]
        flag = " !" if min(w.values()) < 0.85 or max(w.values()) > 0.995 else ""
        print(f"{r['scenario']:15s} {r['seed']!s:>4s} {r['run']:9s} {100 * r['coverage']:5.1f}% "
              f"{r['alignment_s']:6.1f} {r['horizontal_m']:6.2f} {r['vertical_m']:6.2f} "
              f"{r['velocity_m_s']:6.3f} {r['level_deg']:7.3f} {r['yaw_deg']:7.3f}  "
              + " ".join(f"{100 * w[c]:5.1f}" for c in COMPONENTS) + flag)
        sys.stdout.flush()


def main(argv=None) -> int:
    global TRUE_YAW_SIGMA, TUNE
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", action="append", choices=sorted(sim.STARTUP_SCENARIOS),
                    help="scenario to run (repeatable; default: all six)")
    ap.add_argument("--seeds", default="0,1,2,3", help="simulation seeds, comma-separated")
    ap.add_argument("--true-yaw-sigma", type=float, default=math.degrees(TRUE_YAW_SIGMA),
                    metavar="DEG", help="yaw sigma of the true-initial-state run (default "
                    "%(default)g deg; the default run's start sigma, about 5 deg on the "
                    "pedestrian, compares like with like)")
    ap.add_argument("--tune", choices=("on", "off"), default=None,
                    help="noise identification in both runs (default: the CLI's default)")
    ap.add_argument("--backward-check", action="store_true",
                    help="only the backward-part check (a drive aligned at its end only)")
    args = ap.parse_args(argv)
    TRUE_YAW_SIGMA = math.radians(args.true_yaw_sigma)
    TUNE = (args.tune or cli_tune_default()) == "on"
    print(f"--tune {'on' if TUNE else 'off'}; true-initial-state yaw sigma "
          f"{args.true_yaw_sigma:g} deg")
    if args.backward_check:
        backward_check()
        return 0
    names = args.scenario or list(sim.STARTUP_SCENARIOS)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows, pools = [], []
    with tempfile.TemporaryDirectory(prefix="startup-coverage-") as tmp:
        for name in names:
            mine = []
            for seed in seeds:
                new = run_case(name, seed, Path(tmp))
                mine += new
                for r in new:
                    print(f"{name} seed {seed}: {r['run']} done in {r['wall_s']:.0f} s",
                          file=sys.stderr)
            rows += mine
            pools += [pooled([r for r in mine if r["run"] == run])
                      for run in ("default", "true init")]
    print_table(rows)
    print()
    print("pooled over seeds " + args.seeds)
    print_table(pools)
    print("'!': a component outside 85-99.5 % within 2 sigma")
    return 0


if __name__ == "__main__":
    sys.exit(main())
