"""First run and optional extras (issue 13): one array layout from every reader (so each kernel
compiles once), the warm-up that compiles everything after saying so (once, one process at a
time), the one-line error naming the extra a feature needs, and the outputs checked with the
readers and schemas users' tools rely on."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from insproc import startup
from insproc.cli import cli
from insproc.extras import MissingExtraError, require
from insproc.log import GnssData, ImuData, Log, Trajectory
from insproc.readers import read_log

from .output_checks import check_gpx, check_kml, check_mcap_time, check_pandas, check_ros2_tf
from .synthetic import make_reference, make_run

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"


def _arrays(log: Log):
    for stream in [log.imu, *log.other_imus, log.gnss, log.baro, log.mag, log.odometry,
                   log.reference, log.truth]:
        if stream is None:
            continue
        for name, value in vars(stream).items():
            if isinstance(value, np.ndarray):
                yield f"{stream.name}.{name}", value


def test_streams_take_one_layout_whatever_the_reader_hands_over():
    table = np.arange(70, dtype=np.float32).reshape(10, 7)  # a float32 table, sliced by column
    table[:, 0] = np.arange(10)
    imu = ImuData(table[:, 0], table[:, 1:4], table[:, 4:7])
    for a in (imu.time_s, imu.gyro, imu.accel):
        assert a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
    np.testing.assert_array_equal(imu.gyro, table[:, 1:4])
    fortran = np.asfortranarray(np.ones((10, 3)))
    ro = np.frombuffer(np.arange(10.0).tobytes())
    gnss = GnssData(ro, fortran, fix_type=np.full(10, 3)[::1])
    assert gnss.lla.flags.c_contiguous and gnss.time_s.flags.writeable
    assert gnss.fix_type.dtype.kind == "i"  # integers keep their type
    t = np.arange(10.0)
    traj = Trajectory(t, euler=np.zeros((10, 3)))
    assert traj.time_s is t  # already in the layout: no copy


@pytest.mark.parametrize("path", [ROOT / "sample_logs" / "copter-3.3-log171.bin",
                                  ROOT / "sample_logs" / "vtol-cubeorange-short.ulg",
                                  ROOT / "sample_logs" / "sim-racetrack"])
def test_every_reader_gives_c_contiguous_float64(path):
    # one layout: the filter's kernels compile once for all formats (before, the ULog, MCAP
    # and CSV readers' strided time columns cost a second compile of the forward filter)
    for name, a in _arrays(read_log(path)):
        assert a.flags.c_contiguous and a.flags.writeable, name
        assert a.dtype == np.float64 or a.dtype.kind in "iub", (name, a.dtype)


@pytest.fixture
def fake_warm_up(monkeypatch):
    calls = []

    def slow_solve():
        calls.append(time.monotonic())
        time.sleep(0.3)

    monkeypatch.setattr(startup, "_warm_readers", lambda: calls.append("readers"))
    monkeypatch.setattr(startup, "_warm_solve", slow_solve)
    return calls


def test_warm_up_says_so_first_runs_once_and_leaves_a_stamp(tmp_path, fake_warm_up):
    said = []
    assert startup.cache_is_cold(tmp_path)
    assert startup.ensure_kernels(said.append, tmp_path)
    assert len(fake_warm_up) == 2  # readers, then the solve
    assert startup.COLD_COMPILE_ESTIMATE in said[0] and "every log format" in said[0]
    assert said[1].startswith("kernels compiled in ")
    assert startup.stamp_path(tmp_path).is_file() and not startup.cache_is_cold(tmp_path)
    said.clear()
    assert not startup.ensure_kernels(said.append, tmp_path) and not said
    assert startup.warm_kernels(tmp_path) is None and len(fake_warm_up) == 2


def test_second_process_waits_for_the_warm_up_instead_of_compiling_too(tmp_path, fake_warm_up):
    results = []
    threads = [threading.Thread(target=lambda: results.append(startup.warm_kernels(tmp_path)))
               for _ in range(2)]
    for th in threads:
        th.start()
        time.sleep(0.05)
    for th in threads:
        th.join()
    assert fake_warm_up.count("readers") == 1  # one did the work, the other waited
    assert sorted(results, key=lambda r: r is None)[1] is None and results.count(None) == 1


def test_a_cold_solve_announces_before_reading(tmp_path, monkeypatch, fake_warm_up):
    # the message comes before the reader compiles its part, the warm-up after the log was
    # found usable; a log solve cannot use fails before the warm-up
    monkeypatch.setattr(startup, "_folder", lambda folder: tmp_path / "cache")
    bad = tmp_path / "empty.bin"
    bad.write_bytes(b"")
    res = CliRunner().invoke(cli, ["solve", str(bad), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert lines[0].startswith("first run of this insproc version") and "error" in lines[-1]
    assert fake_warm_up == []  # not compiled for a file that cannot be solved


def test_missing_extra_is_one_line_naming_it(monkeypatch, tmp_path):
    from insproc.writers.export import parse_formats

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    with pytest.raises(MissingExtraError, match=r"pip install 'insproc\[parquet\]'"):
        parse_formats("kml,parquet")
    assert parse_formats("kml,gpx") == ["kml", "gpx"]  # the others need nothing extra
    res = CliRunner().invoke(cli, ["solve", str(tmp_path / "x.bin"), "--export", "parquet"])
    assert res.exit_code == 2 and "insproc[parquet]" in res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    run = tmp_path / "run"
    from insproc.writers.run import write_run

    write_run(make_run(duration=10.0), Log(source="x.bin", format="test"), run)
    res = CliRunner().invoke(cli, ["diagnose", str(run), "--html", str(tmp_path / "r.html")])
    assert res.exit_code == 2 and "insproc[html]" in res.output and "matplotlib" in res.output
    assert not (tmp_path / "r.html").exists()
    res = CliRunner().invoke(cli, ["batch", str(run), "-o", str(tmp_path / "runs")])
    assert res.exit_code == 2 and "insproc[batch]" in res.output
    with pytest.raises(MissingExtraError, match="needs dask"):
        monkeypatch.setitem(sys.modules, "distributed", None)
        require("distributed", "--scheduler")


def test_base_install_solves_diagnoses_and_exports_without_the_extras(tmp_path):
    # a fresh process where matplotlib and pyarrow cannot be imported (as after a plain
    # `pip install .`): solve, diagnose and the map exports work
    code = f"""
import sys
sys.modules['matplotlib'] = None
sys.modules['pyarrow'] = None
from insproc.cli import cli
from insproc import sim
from insproc.config import preset_imu
from insproc.writers.csv_log import write_csv_log
log = sim.simulate(sim.racetrack(36.0), preset_imu('consumer'), imu_rate_hz=25.0,
                   gnss_rate_hz=2.0, seed=0)
write_csv_log(log, {str(tmp_path / 'log')!r})
cli.main(['solve', {str(tmp_path / 'log')!r}, '-o', {str(tmp_path / 'run')!r}, '-q',
          '--export', 'kml,gpx,geojson'], standalone_mode=False)
cli.main(['diagnose', {str(tmp_path / 'run')!r}], standalone_mode=False)
assert 'matplotlib' not in [m.split('.')[0] for m in sys.modules if sys.modules[m]]
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("solution.csv", "solution.mcap", "track.kml", "track.gpx", "track.geojson"):
        assert (tmp_path / "run" / name).is_file()


@pytest.fixture(scope="module")
def checked_runs(tmp_path_factory):
    from insproc.writers.run import write_run

    result = make_run(duration=20.0)
    log = Log(source="flight.bin", format="test", reference=make_reference(result),
              utc_offset_s=1_600_000_000.0, utc_offset_source="test")
    base = tmp_path_factory.mktemp("checked")
    for flavor in ("foxglove", "ros2"):
        write_run(result, log, base / flavor, mcap_flavor=flavor, export=["kml", "gpx"])
    return base


def test_outputs_pass_the_users_tools_checks(checked_runs):
    fox, ros = checked_runs / "foxglove", checked_runs / "ros2"
    assert check_mcap_time(fox).startswith("ok 2020-09-13")
    assert check_mcap_time(ros).startswith("ok 2020-09-13")
    assert check_kml(fox).startswith("ok valid KML 2.2, 2 tracks")
    assert check_gpx(fox).startswith("ok ") and "2020-09-13" in check_gpx(fox)
    assert check_pandas(fox).startswith("ok solution ")
    assert "reference" in check_pandas(fox)
    tf = check_ros2_tf(ros)
    assert tf.startswith("ok ") and "base_link_onboard" in tf and "odom" in tf


def test_output_checks_can_fail(checked_runs, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(checked_runs / "foxglove", bad)
    kml = (bad / "track.kml").read_text()
    (bad / "track.kml").write_text(kml.replace("<visibility>", "<visible>", 1)
                                   .replace("</visibility>", "</visible>", 1))
    assert check_kml(bad).startswith("FAIL: KML schema")
    gpx = (bad / "track.gpx").read_text()
    times = re.findall(r"<time>([^<]+)</time>", gpx)
    (bad / "track.gpx").write_text(gpx.replace(f"<time>{times[-1]}</time>",
                                               f"<time>{times[0]}</time>"))
    assert "not strictly increasing" in check_gpx(bad)
    (bad / "solution.csv").write_text("# solution\n" + (bad / "solution.csv").read_text())
    assert check_pandas(bad).startswith("FAIL")


def test_truth_without_heights_still_overlays_the_ros2_map(tmp_path):
    # ArduPilot SITL's SIMSTATE has no altitude: the truth's NavSatFix carries NaN altitude
    # (as the message definition allows) instead of being left out
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from insproc.writers.run import write_run

    result = make_run(duration=10.0)
    truth = make_reference(result, offset_ned=(0.0, 0.0, 0.0))
    truth.lla[:, 2] = np.nan
    write_run(result, Log(source="x.tlog", format="test", truth=truth), tmp_path / "r",
              mcap_flavor="ros2")
    fixes = []
    with open(tmp_path / "r" / "solution.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/truth/fix"]):
            fixes.append(msg)
    assert len(fixes) == len(truth)
    assert all(np.isnan(m.altitude) for m in fixes)
    np.testing.assert_allclose([m.latitude for m in fixes], np.degrees(truth.lla[:, 0]))
    assert check_ros2_tf(tmp_path / "r").startswith("ok ")  # the tree holds without it
