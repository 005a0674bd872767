"""insproc batch: many logs, good and broken, through a Dask cluster and locally; fault
isolation (a failing, crashing, hanging or memory-hungry log is a row and the batch goes on),
resume, the fleet table and the index page."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from insproc import batch, sim
from insproc.cli import cli
from insproc.config import preset_imu
from insproc.errors import InsprocError
from insproc.writers.csv_log import write_csv_log

DATA = Path(__file__).parent / "data"
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "logs"
GOOD = ["vtol-cubeorange-short.ulg"]
#: logs that must fail, and words of their one-line errors (the truncated plane log, 0.97 s,
#: has neither a rest period nor GNSS motion to align on)
BAD = {"plane-4.2-no-imu.bin": "no IMU samples", "auav-x21-no-gps.ulg": "no usable GNSS",
       "plane-3.8-truncated.bin": "plane-3.8-truncated.bin",
       "garbage.bin": "not a log format"}
#: how each bad log fails: the truncated log (0.97 s) now aligns (alignment anywhere) and
#: the filter then cannot navigate it
BAD_STATUS = {"plane-3.8-truncated.bin": ("error", "diverged")}
FAILED = ("error", "diverged", "timeout", "out of memory", "crashed")


def _real(name: str) -> Path:
    """The shared copy when there (CI has ../shared/logs), else the one in tests/data."""
    hits = list(SHARED.rglob(name)) if SHARED.is_dir() else []
    return hits[0] if hits else DATA / name


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory) -> Path:
    """A folder of real logs that solve, real ones that must fail, a file of garbage and a
    simulated drive (an insproc CSV log folder, one level down)."""
    root = tmp_path_factory.mktemp("fleet") / "logs"
    root.mkdir()
    for name in GOOD + [n for n in BAD if n != "garbage.bin"]:
        shutil.copy(_real(name), root / name)
    (root / "garbage.bin").write_bytes(bytes(range(256)) * 40)
    (root / "notes.txt").write_text("not a log: no log suffix, so not picked up\n")
    log = sim.simulate(sim.racetrack(60.0), preset_imu("consumer"), imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=3)
    write_csv_log(log, root / "drives" / "sim-drive", force=True, truth_stride=10)
    return root


@pytest.fixture(scope="module")
def dask_batch(fleet_dir, tmp_path_factory):
    """The fleet folder through a 2-worker Dask LocalCluster (the --scheduler path)."""
    distributed = pytest.importorskip("distributed")
    runs = tmp_path_factory.mktemp("runs") / "RUNS"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        t0 = time.perf_counter()
        rows = batch.run_batch([str(fleet_dir)], runs, {}, scheduler=cluster.scheduler_address,
                               quiet=True)
        wall = time.perf_counter() - t0
    return runs, rows, wall


def test_dask_cluster_solves_good_logs_and_records_bad_ones(dask_batch):
    runs, rows, _ = dask_batch
    by_run = {r["run"]: r for r in rows}
    assert set(by_run) == {"vtol-cubeorange-short", "sim-drive", "plane-4.2-no-imu",
                           "auav-x21-no-gps", "plane-3.8-truncated", "garbage"}
    for name in ("vtol-cubeorange-short", "sim-drive"):
        r = by_run[name]
        assert r["status"] == "ok", r["error"]
        assert r["verdict"] in ("pass", "warn", "fail")
        assert r["checks_pass"] + r["checks_warn"] + r["checks_fail"] > 5
        assert r["cpu_s"] > 0.5 and r["peak_rss_mb"] > 50  # measured on the child process
        for f in ("summary.json", "solution.csv", "diagnosis.json", "report.html"):
            assert (runs / name / f).is_file(), f
        summary = json.loads((runs / name / "summary.json").read_text())
        assert summary["input"]["sha256"] == r["input_sha256"]
    drive = by_run["sim-drive"]
    assert drive["format"].lower().startswith("insproc csv") or "csv" in drive["format"].lower()
    assert drive["imu_rate_hz"] == pytest.approx(100.0, rel=0.01)
    assert drive["gnss_rate_hz"] == pytest.approx(5.0, rel=0.05)
    assert drive["distance_m"] > 50.0  # the racetrack drive moves
    assert by_run["vtol-cubeorange-short"]["onboard"] is not None  # vs the PX4 EKF2
    for name, words in BAD.items():
        r = by_run[Path(name).stem]
        assert r["status"] in BAD_STATUS.get(name, ("error",)), (name, r["status"], r["error"])
        assert words in r["error"] and "\n" not in r["error"]
        assert not (runs / Path(name).stem).exists()  # nothing of a failed log is left
    assert not any((runs / ".staging").glob("*"))
    assert sorted(p.name for p in runs.iterdir() if not p.name.startswith(".")) == sorted(
        ["fleet.parquet", "fleet.csv", "index.html", "vtol-cubeorange-short", "sim-drive"])


def test_fleet_table_loads_in_pandas(dask_batch):
    runs, rows, _ = dask_batch
    for df in (pd.read_parquet(runs / "fleet.parquet"), pd.read_csv(runs / "fleet.csv")):
        assert len(df) == len(rows) == 6
        assert list(df.columns) == list(batch.FLEET_COLUMNS)
        assert (df["status"] == "ok").sum() == 2
        assert df.loc[df["status"] != "ok", "error"].str.len().min() > 20
        ok = df[df["status"] == "ok"]
        assert ok["final_sigma_n_m"].notna().all() and ok["duration_s"].gt(5).all()
        # failures first, then the diagnose verdicts fail, warn, pass
        assert all(st in FAILED for st in df["status"][:4])
    df = pd.read_parquet(runs / "fleet.parquet")
    assert str(df["gnss_used"].dtype) == "Int64" and df["duration_s"].dtype == float


def test_index_page_links_reports_failures_first(dask_batch):
    runs, rows, _ = dask_batch
    page = (runs / "index.html").read_text()
    assert 'href="vtol-cubeorange-short/report.html"' in page
    assert 'href="sim-drive/report.html"' in page
    assert "<script>" in page and "http" not in page.split("<script>")[1]  # no external assets
    body = page.split("<tbody>")[1]
    first_ok = min(body.index("vtol-cubeorange-short"), body.index("sim-drive"))
    assert all(body.index(n) < first_ok for n in ("garbage", "plane-4.2-no-imu"))


def test_resume_skips_finished_logs(dask_batch, fleet_dir):
    runs, first, _ = dask_batch
    stamp = (runs / "sim-drive" / "summary.json").stat().st_mtime_ns
    t0 = time.perf_counter()
    rows = batch.run_batch([str(fleet_dir)], runs, {}, jobs=2, quiet=True)  # locally now
    assert time.perf_counter() - t0 < 20
    assert all(r["resumed"] for r in rows)  # ok runs and deterministic failures alike
    assert {r["run"]: r["status"] for r in rows} == {r["run"]: r["status"] for r in first}
    assert (runs / "sim-drive" / "summary.json").stat().st_mtime_ns == stamp
    # other options: that run is not up to date any more (the garbage file fails fast)
    rows = batch.run_batch([str(fleet_dir / "garbage.bin")], runs, {"rate": 5.0}, quiet=True)
    assert not rows[0]["resumed"] and rows[0]["status"] == "error"
    # a failed attempt with other options leaves the earlier run of that log as it was
    vtol = runs / "vtol-cubeorange-short" / "summary.json"
    before = vtol.read_bytes()
    rows = batch.run_batch([str(fleet_dir / "vtol-cubeorange-short.ulg")], runs, {"rate": 5.0},
                           memory_limit="40MB", quiet=True)
    assert rows[0]["status"] == "out of memory" and vtol.read_bytes() == before


def test_crashed_child_is_retried_or_recorded(fleet_dir, tmp_path, monkeypatch):
    monkeypatch.setenv(batch.FAULT_ENV, "crash-once:garbage,crash:plane-4.2-no-imu")
    logs = [str(fleet_dir / "garbage.bin"), str(fleet_dir / "plane-4.2-no-imu.bin")]
    rows = {r["run"]: r for r in batch.run_batch(logs, tmp_path / "runs", {}, jobs=2,
                                                 retries=1, quiet=True)}
    retried = rows["garbage"]
    assert retried["attempts"] == 2 and retried["status"] == "error"  # its own error, 2nd time
    assert "not a log format" in retried["error"]
    dead = rows["plane-4.2-no-imu"]
    assert dead["status"] == "crashed" and dead["attempts"] == 2
    assert "SIGKILL" in dead["error"]
    # a crash is not remembered as final: the next run tries again
    monkeypatch.delenv(batch.FAULT_ENV)
    again = batch.run_batch(logs[1:], tmp_path / "runs", {}, quiet=True)[0]
    assert not again["resumed"] and again["status"] == "error" and again["attempts"] == 1


def test_timeout_and_memory_limit_kill_and_record(fleet_dir, tmp_path, monkeypatch):
    monkeypatch.setenv(batch.FAULT_ENV, "hang:garbage")
    t0 = time.perf_counter()
    rows = batch.run_batch([str(fleet_dir / "garbage.bin")], tmp_path / "runs", {},
                           timeout_s=2.0, quiet=True)
    assert time.perf_counter() - t0 < 15
    assert rows[0]["status"] == "timeout" and "--timeout 2 s" in rows[0]["error"]
    monkeypatch.delenv(batch.FAULT_ENV)
    # numpy and numba alone take more than 40 MB: the solver is killed, the batch goes on
    rows = batch.run_batch([str(fleet_dir / "vtol-cubeorange-short.ulg")], tmp_path / "runs",
                           {}, memory_limit="40MB", quiet=True)
    assert rows[0]["status"] == "out of memory" and "--memory-limit 40 MB" in rows[0]["error"]
    assert not (tmp_path / "runs" / "vtol-cubeorange-short").exists()


def test_cli_batch_exit_status_and_errors(fleet_dir, tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli, ["batch", str(tmp_path / "missing.bin"), "-o", str(tmp_path / "r")])
    assert res.exit_code == 2 and "no such file or folder" in res.output
    res = runner.invoke(cli, ["batch", str(fleet_dir / "garbage.bin"), "-o",
                              str(tmp_path / "r"), "--rate", "5", "--heading-source", "mag",
                              "--memory-limit", "lots"])
    assert res.exit_code == 2 and "--memory-limit 'lots'" in res.output
    res = runner.invoke(cli, ["batch", str(fleet_dir / "garbage.bin"), "-o",
                              str(tmp_path / "r"), "--rate", "5", "-q"])
    assert res.exit_code == 1  # a log failed
    assert pd.read_csv(tmp_path / "r" / "fleet.csv")["status"].tolist() == ["error"]


def test_find_logs_and_names(fleet_dir, tmp_path):
    logs = batch.find_logs([str(fleet_dir)])
    names = [p.name for p in logs]
    assert "sim-drive" in names and "notes.txt" not in names and "imu.csv" not in names
    assert batch.find_logs([str(fleet_dir / "*.bin")]) == sorted(fleet_dir.glob("*.bin"))
    with pytest.raises(InsprocError, match="no file or folder matches"):
        batch.find_logs([str(fleet_dir / "*.nothing")])
    a, b = tmp_path / "a" / "log.bin", tmp_path / "b" / "log.bin"
    for p in (a, b):
        p.parent.mkdir()
        p.write_bytes(b"x")
    n1, n2 = batch.run_names([a, b])
    assert n1 != n2 and n1.startswith("log-") and batch.run_names([a, b]) == [n1, n2]


def test_options_key_follows_file_contents(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\noutput_rate_hz = 5\n")
    params, k1 = batch.solve_options_key({"config_path": str(cfg), "rate": None})
    assert params["config_path"] == str(cfg.resolve())
    assert batch.solve_options_key({"config_path": str(cfg), "rate": None})[1] == k1
    cfg.write_text("[filter]\noutput_rate_hz = 20\n")
    assert batch.solve_options_key({"config_path": str(cfg), "rate": None})[1] != k1
    assert batch.parse_size("1.5GB") == int(1.5 * 2**30) and batch.parse_size("800M") == 800 << 20


def test_killed_dask_worker_process_log_is_retried_or_recorded(fleet_dir, tmp_path,
                                                               monkeypatch):
    """A log whose solver kills the Dask worker process running it (SIGKILL to the worker's
    pid): the scheduler gives the task to a new worker, where it runs to its own result; a log
    that kills every worker it lands on is a row with its error once Dask gives up on it; the
    other logs solve and the batch finishes with a fleet table."""
    distributed = pytest.importorskip("distributed")
    import dask

    monkeypatch.setenv(batch.FAULT_ENV, "kill-worker-once:garbage,kill-worker:plane-4.2-no-imu")
    runs = tmp_path / "runs"
    # one task per worker thread (no task queued behind the killer, blamed for its deaths);
    # a task is given up after its second worker death
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     dashboard_address=":0") as cluster:
        first = batch.run_batch([str(fleet_dir / "garbage.bin"),
                                 str(fleet_dir / "drives" / "sim-drive")], runs, {}, quiet=True,
                                scheduler=cluster.scheduler_address)
        # the log that kills every worker it lands on, on its own (two deaths at once would
        # count against a log that merely shared the moment)
        second = batch.run_batch([str(fleet_dir / "plane-4.2-no-imu.bin")], runs, {},
                                 quiet=True, scheduler=cluster.scheduler_address)
    rows = {r["run"]: r for r in first + second}
    assert (runs / ".batch" / "garbage.worker-killed").is_file()  # its first worker died
    retried = rows["garbage"]
    assert retried["status"] == "error" and "not a log format" in retried["error"], retried
    dead = rows["plane-4.2-no-imu"]
    assert dead["status"] == "crashed" and "Dask worker" in dead["error"], dead["error"]
    assert "\n" not in dead["error"]
    assert rows["sim-drive"]["status"] == "ok", rows["sim-drive"]["error"]
    assert len(pd.read_csv(runs / "fleet.csv")) == 1  # the last batch's table
    assert not (runs / ".staging").exists()  # the dead workers' attempts are cleared too
    assert sorted(p.name for p in runs.iterdir() if not p.name.startswith(".")) == sorted(
        ["fleet.parquet", "fleet.csv", "index.html", "sim-drive"])


def test_cold_kernel_cache_parallel_children_all_solve(tmp_path, monkeypatch):
    """A batch of 2 jobs started on an empty kernel cache folder: the kernels are compiled once
    before the children start (numba's cache, written by two processes at once, raced: "no
    compiled object yet for Library"), and every log solves."""
    cache = tmp_path / "kernels"
    monkeypatch.setenv("INSPROC_CACHE_DIR", str(cache))
    for seed in (1, 2):  # two children start at once; as the fleet's simulated drive
        log = sim.simulate(sim.racetrack(60.0), preset_imu("consumer"), imu_rate_hz=100.0,
                           gnss_rate_hz=5.0, seed=seed)
        write_csv_log(log, tmp_path / "logs" / f"drive-{seed}", force=True, truth_stride=10)
    rows = batch.run_batch([str(tmp_path / "logs")], tmp_path / "runs", {}, jobs=2, quiet=True)
    assert [r["status"] for r in rows] == ["ok"] * 2, [r["error"] for r in rows]
    markers = list(cache.rglob(batch.WARM_MARKER))
    assert len(markers) == 1  # one source version, warmed once
    done = json.loads(markers[0].read_text())
    assert done["solve"]["outcome"] == "ok" and done["read csv-folder"]["outcome"] == "ok"
    assert any(markers[0].parent.rglob("*.nbi"))  # the compiled kernels are there
    # a warm folder: nothing to compile, so the call returns at once
    assert not batch.warm_kernel_cache([str(tmp_path / "logs" / "drive-1")],
                                       folder=markers[0].parent)


def test_warm_up_runs_once_under_the_lock(tmp_path, monkeypatch):
    """Two processes that find one cache folder cold: the second waits for the first's lock
    and then compiles nothing (the first's list says it is done)."""
    calls = []
    monkeypatch.setattr(batch, "_solve_simulated_drive", lambda: calls.append("solve"))
    assert batch.warm_kernel_cache([], folder=tmp_path)
    assert not batch.warm_kernel_cache([], folder=tmp_path)
    assert calls == ["solve"]
    import fcntl
    import subprocess
    import sys

    # a holder of the lock keeps a second process waiting until it lets go
    (tmp_path / "b").mkdir()
    with open(tmp_path / "b" / batch.WARM_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        code = ("import sys; from insproc import batch; batch._solve_simulated_drive = "
                "lambda: None; print('ready', flush=True); "
                "print(batch.warm_kernel_cache([], folder=sys.argv[1]))")
        proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "b")],
                                stdout=subprocess.PIPE, text=True,
                                cwd=Path(__file__).resolve().parents[1])
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.0)
        assert proc.poll() is None  # waiting on the lock
        assert not (tmp_path / "b" / batch.WARM_MARKER).exists()
        fcntl.flock(lock, fcntl.LOCK_UN)
    assert proc.communicate(timeout=120)[0].strip() == "True"
    assert json.loads((tmp_path / "b" / batch.WARM_MARKER).read_text())["solve"]["outcome"] == "ok"
