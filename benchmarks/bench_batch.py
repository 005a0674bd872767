"""Benchmark of `insproc batch` and of one long log.

    python benchmarks/bench_batch.py                   # both parts, defaults below
    python benchmarks/bench_batch.py --logs 4 --minutes 10 --workers 1,2   # fleet part only
    python benchmarks/bench_batch.py --logs 0 --long-hours 1,3,10          # long-log part only

Fleet part: simulates ``--logs`` racetrack logs of ``--minutes`` each (200 Hz IMU, 10 Hz GNSS,
different seeds; kept in ``--workdir`` for the next run), then solves and diagnoses the folder
with :func:`insproc.batch.run_batch` locally with each worker count of ``--workers`` (every
log solved again), and prints logs per minute, the peak memory of each log's solver process
and of the batch process, and the per-log cost that a cluster estimate needs.

Long-log part: simulates one log of each of ``--long-hours`` hours at 400 Hz (10 Hz GNSS) and
runs the whole path in a fresh process per log, as `insproc batch` does: reading, alignment
and set-up, forward filter, smoother, writing the run folder, diagnose (report included),
printing the wall and CPU time, the resident memory at the start of each stage and its peak (sampled
every 20 ms), and the peak of its anonymous part (without the page cache of memmapped files),
so growth with the log's length shows stage by stage. ``--long-tune on`` (the default, as
`insproc solve`) lets the solve align and identify the noise model itself (its alignment is
then inside the set-up stage); ``off`` aligns first, as stage "align", and solves with the preset.

numba kernels are compiled (once per source version) by an untimed warm-up solve first.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def simulate(folder: Path, seconds: float, imu_rate: float, seed: int) -> Path:
    """An insproc CSV log folder of a racetrack drive (reused when already there)."""
    from insproc import sim
    from insproc.config import preset_imu
    from insproc.writers.csv_log import write_csv_log

    if (folder / "imu.csv").is_file() and (folder / "gnss.csv").is_file():
        return folder
    log = sim.simulate(sim.racetrack(seconds), preset_imu("consumer"), imu_rate_hz=imu_rate,
                       gnss_rate_hz=10.0, seed=seed)
    write_csv_log(log, folder, force=True, truth_stride=max(1, int(imu_rate // 10)))
    return folder


def warm_up(workdir: Path) -> None:
    log = simulate(workdir / "warmup", 60.0, 200.0, 99)
    subprocess.run([sys.executable, "-m", "insproc", "solve", str(log), "-o",
                    str(workdir / "warmup-out"), "--force", "-q"], check=True, cwd=ROOT)


def fleet(workdir: Path, n_logs: int, minutes: float, workers: list[int]) -> None:
    from insproc.batch import run_batch

    folder = workdir / f"fleet-{n_logs}x{minutes:g}min"
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n_logs):
        simulate(folder / f"drive-{i:03d}", minutes * 60.0, 200.0, i)
    print(f"fleet: {n_logs} simulated racetrack logs of {minutes:g} min (200 Hz IMU, 10 Hz GNSS)")
    for n in workers:
        t0 = time.perf_counter()
        rows = run_batch([str(folder)], workdir / f"runs-{n}", {}, jobs=n, force=True,
                         quiet=True)
        wall = time.perf_counter() - t0
        ok = [r for r in rows if r["status"] == "ok"]
        per_log = sum(r["wall_s"] for r in ok) / max(len(ok), 1)
        cpu = sum(r["cpu_s"] or 0.0 for r in ok) / max(len(ok), 1)
        rss = max((r["peak_rss_mb"] or 0 for r in rows), default=0)
        self_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        disk = sum(f.stat().st_size for r in ok for f in (workdir / f"runs-{n}" / r["run"])
                   .iterdir()) / max(len(ok), 1) / 2**20
        print(f"  {n} worker(s): {len(ok)}/{len(rows)} solved in {wall:.1f} s = "
              f"{60 * len(rows) / wall:.2f} logs/min; per log {per_log:.1f} s wall "
              f"(solve+diagnose, child process), {cpu:.1f} CPU s per log, peak RSS per log "
              f"{rss:.0f} MB, batch process {self_rss:.0f} MB, run folder {disk:.1f} MB", flush=True)


class StageMeter:
    """Wall time and resident memory per named stage, sampled by a thread every 20 ms: the
    resident set at the stage's start and its peak, and the peak of its anonymous part (the
    resident set less the file-backed pages of memmaps, which the kernel can write back and
    reclaim)."""

    def __init__(self):
        self.stage, self.t_stage = None, time.perf_counter()
        self.rows: dict[str, list[float]] = {}
        self.peak_anon = 0.0
        self._stop = threading.Event()
        self._page = os.sysconf("SC_PAGE_SIZE")
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _rss(self) -> tuple[float, float]:
        """(resident, resident anonymous) in MB."""
        with open("/proc/self/statm") as fh:
            fields = fh.read().split()
        resident, shared = int(fields[1]), int(fields[2])
        return resident * self._page / 2**20, (resident - shared) * self._page / 2**20

    def _sample(self):
        while not self._stop.wait(0.02):
            if self.stage is not None:
                row = self.rows[self.stage]
                rss, anon = self._rss()
                row[1], row[3] = max(row[1], rss), max(row[3], anon)

    def enter(self, stage: str) -> None:
        now = time.perf_counter()
        if self.stage is not None:
            self.rows[self.stage][0] += now - self.t_stage
        self.stage, self.t_stage = stage, now
        rss, anon = self._rss()
        self.rows.setdefault(stage, [0.0, rss, rss, anon])

    def progress(self, stage: str, fraction: float) -> None:
        if stage != self.stage:
            self.enter(stage)

    def close(self) -> dict:
        self.enter("done")
        self._stop.set()
        self.rows.pop("done")
        return {k: {"wall_s": round(v[0], 2), "peak_rss_mb": round(v[1]),
                    "start_rss_mb": round(v[2]), "peak_anon_mb": round(v[3])}
                for k, v in self.rows.items()}


def one_long(log_dir: str, out_dir: str, tune: str = "off") -> None:
    """The path of one log through batch's stages in this process; prints JSON."""
    from insproc.config import load_config
    from insproc.diagnostics import diagnose
    from insproc.estimation.align import align
    from insproc.pipeline import SolveOptions, solve
    from insproc.readers import read_log
    from insproc.writers.report import write_report
    from insproc.writers.run import load_reference, load_run, write_run

    meter = StageMeter()
    meter.enter("read")
    log = read_log(log_dir)
    n = len(log.imu)
    config = load_config(None, None, None)
    alignment = None
    if tune == "off":
        meter.enter("align")
        alignment = align(log, config.imu)
    meter.enter("setup")  # aiding set-up (stationary detection, ...) until the forward pass
    result = solve(log, config, SolveOptions(alignment=alignment, progress=meter.progress,
                                             tune=tune == "on"))
    meter.enter("write run")
    write_run(result, log, out_dir, force=True, config_dict=config.as_dict(),
              input_path=log_dir)
    del result, log
    meter.enter("diagnose")
    run = load_run(out_dir)
    ref, truth = load_reference(out_dir, "reference"), load_reference(out_dir, "truth")
    d = diagnose(run, ref, truth)
    write_report(run, d, Path(out_dir) / "report.html", ref, truth)
    stages = meter.close()
    # the forward stage holds every forward pass and the smoother: their own timers
    inner = {k: round(run.stats.get(k) or 0.0, 2) for k in ("forward_wall_s", "smoother_wall_s")}
    print(json.dumps({"imu_samples": n, "stages": stages, "inside_forward": inner,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "peak_anon_mb": max(v["peak_anon_mb"] for v in stages.values())}))


def long_logs(workdir: Path, hours: list[float], tune: str) -> None:
    print(f"long logs: racetrack, 400 Hz IMU, 10 Hz GNSS, each in a fresh process, --tune {tune}")
    for h in hours:
        log = simulate(workdir / f"long-{h:g}h", h * 3600.0, 400.0, 7)
        t0 = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run([sys.executable, __file__, "--one-long", str(log),
                              str(workdir / f"long-{h:g}h-out"), "--long-tune", tune], check=True, cwd=ROOT,
                             capture_output=True, text=True).stdout
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
        res = json.loads(out.strip().splitlines()[-1])
        stages = ", ".join(f"{k} {v['wall_s']:.1f} s / {v['start_rss_mb']}->{v['peak_rss_mb']} MB"
                           for k, v in res["stages"].items())
        inner = res["inside_forward"]
        print(f"  {h:g} h ({res['imu_samples']} IMU samples): {wall:.1f} s in all, "
              f"{cpu:.1f} CPU-s "
              f"({res['imu_samples'] / wall / 1e3:.1f} k samples/s), peak RSS "
              f"{res['peak_rss_mb']:.0f} MB (anonymous {res['peak_anon_mb']:.0f} MB, the rest "
              f"memmapped file pages); per stage (wall / RSS at start->peak): {stages} "
              f"(forward: last forward pass {inner['forward_wall_s']:.1f} s, smoother "
              f"{inner['smoother_wall_s']:.1f} s)", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=4, help="simulated logs in the fleet part")
    ap.add_argument("--minutes", type=float, default=10.0, help="length of each, minutes")
    ap.add_argument("--workers", default="1,2", help="local worker counts to compare")
    ap.add_argument("--long-hours", default="1,2", help="long-log lengths, hours ('' = none)")
    ap.add_argument("--workdir", default=str(Path(tempfile.gettempdir()) / "insproc-bench-batch"))
    ap.add_argument("--long-tune", choices=("on", "off"), default="on",
                    help="noise identification on the long logs (default on, as solve)")
    ap.add_argument("--one-long", nargs=2, metavar=("LOG", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_long:
        one_long(*args.one_long, tune=args.long_tune)
        return
    workdir = Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    warm_up(workdir)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}", flush=True)
    if args.logs > 0:
        fleet(workdir, args.logs, args.minutes, [int(x) for x in args.workers.split(",")])
    hours = [float(x) for x in args.long_hours.split(",") if x.strip()]
    if hours:
        long_logs(workdir, hours, args.long_tune)


if __name__ == "__main__":
    main()
