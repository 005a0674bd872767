"""Bad input, one regression test per class found by the fuzz campaign of issue 15: every case
gives exit 2 and one line naming the file, key or option, before any work is done, and leaves
nothing behind."""

import os
import shutil
import socket

import numpy as np
import pytest

from insproc.config import load_config
from insproc.errors import InsprocError

from .badinput_helpers import SIM, assert_clean_error, invoke, no_debris


@pytest.mark.parametrize("text, words", [
    ("[imu]\ngyro_bias_tau_s = 0\n", ["[imu] gyro_bias_tau_s", "> 0"]),
    ('[filter]\noutput_rate_hz = "fast"\n', ["[filter] output_rate_hz"]),
    ('[gnss]\npos_sigma_m = "x"\n', ["[gnss] pos_sigma_m", "3 numbers"]),
    ("[gnss]\npos_sigma_m = [1, 2]\n", ["[gnss] pos_sigma_m"]),
    ("[gnss]\npos_sigma_m = [1, 2, nan]\n", ["[gnss] pos_sigma_m"]),
    ("imu = 3\n", ["'imu'", "section"]),
    ('[gnss]\nmin_satellites = "many"\n', ["[gnss] min_satellites", "whole number"]),
    ("[gnss]\nmin_satellites = 4.5\n", ["[gnss] min_satellites"]),
    ("[filter]\ngate_probability = 2\n", ["[filter] gate_probability", "< 1"]),
    ("[filter]\nsmooth = 1\n", ["[filter] smooth", "true or false"]),
    ("[gnss]\nlatency_s = -5\n", ["[gnss] latency_s"]),
    ("[aiding]\nbaro_sigma_m = -1\n", ["[aiding] baro_sigma_m"]),
    ("[aiding]\nvehicle = 7\n", ["vehicle"]),
    ("preset = 3\n", ["preset"]),
    ("[filter]\noutput_rate_hz = inf\n", ["output_rate_hz"]),
])
def test_toml_values_of_wrong_type_or_range(tmp_path, text, words):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    with pytest.raises(InsprocError) as exc:
        load_config(cfg)
    for w in [str(cfg), *words]:
        assert w in str(exc.value)
    # and through the CLI: refused before the log is read or the output folder made
    out = tmp_path / "out"
    assert_clean_error(invoke("solve", SIM, "-o", out, "-q", "--config", cfg), cfg)
    assert not out.exists()


def test_toml_values_in_range_are_converted(tmp_path):
    cfg = tmp_path / "ok.toml"
    cfg.write_text("[imu]\ngyro_bias_tau_s = inf\ngyro_bias_rw_deg_h_sqrt_h = 1\n"
                   "[gnss]\nmin_satellites = 0\nmax_hdop = inf\npos_sigma_m = [1, 1, 2]\n"
                   "[filter]\noutput_rate_hz = 5\n[aiding]\nmount_yaw_deg = 90\n")
    c = load_config(cfg)
    assert c.imu.gyro_bias_tau_s == np.inf and c.gnss.min_satellites == 0
    assert c.filter.output_rate_hz == 5.0 and c.aiding.mount_yaw == pytest.approx(np.pi / 2)
    assert list(c.gnss.pos_sigma_m) == [1.0, 1.0, 2.0]


def test_binary_folder_and_special_config(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    for cfg in (binary, tmp_path):
        assert_clean_error(invoke("solve", SIM, "-o", tmp_path / "o", "-q", "--config", cfg), cfg)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    assert_clean_error(invoke("solve", SIM, "-o", tmp_path / "o", "--config", fifo), "FIFO")


@pytest.mark.parametrize("args, option", [
    (["--rate", "1e9"], "--rate"), (["--rate", "inf"], "--rate"), (["--rate", "0"], "--rate"),
    (["--rate", "nan"], "--rate"),
    (["--gnss-latency", "-5"], "--gnss-latency"), (["--gnss-latency", "nan"], "--gnss-latency"),
    (["--gnss-latency", "inf"], "--gnss-latency"),
    (["--gnss-outage", "nan,10"], "--gnss-outage"), (["--gnss-outage", "10,inf"], "--gnss-outage"),
    (["--initial-yaw-sigma", "-1"], "--initial-yaw-sigma"),
    (["--initial-yaw-sigma", "0"], "--initial-yaw-sigma"),
    (["--initial-yaw", "nan"], "--initial-yaw"), (["--imu", "-1"], "--imu"),
    (["--window", "nan,5"], "--window"), (["--window", "9,5"], "--window"),
    (["--lever-arm", "0,0,inf"], "--lever-arm"), (["--imu-rotation", "0,nan,0"], "--imu-rotation"),
])
def test_options_out_of_range(tmp_path, args, option):
    out = tmp_path / "out"
    assert_clean_error(invoke("solve", SIM, "-o", out, "-q", *args), option)
    assert not out.exists()


def test_align_options_out_of_range(tmp_path):
    assert_clean_error(invoke("align", SIM, "--initial-yaw-sigma", "0"), "--initial-yaw-sigma")
    assert_clean_error(invoke("simulate", tmp_path / "s", "--duration", "inf"), "--duration")


@pytest.mark.parametrize("target", ["/proc/x", "/dev/null/out"])
def test_unwritable_output_folder_refused_before_the_work(target):
    assert_clean_error(invoke("solve", SIM, "-o", target, "-q"), target)


def test_align_output_file_checked_before_the_work(tmp_path):
    folder = tmp_path / "existing"
    folder.mkdir()
    assert_clean_error(invoke("align", SIM, "-o", folder), folder, "folder")
    assert os.listdir(folder) == [] and no_debris(tmp_path) == []
    assert_clean_error(invoke("align", SIM, "-o", "/proc/a.json"), "/proc/a.json")
    # a missing folder is created, as for solve -o
    target = tmp_path / "missing" / "a.json"
    result = invoke("align", SIM, "-o", target)
    assert result.exit_code == 0, result.stderr
    assert target.is_file() and no_debris(target.parent) == []


def test_diagnose_html_checked_before_the_work(tmp_path):
    run = tmp_path / "run"
    (run).mkdir()
    (run / "summary.json").write_text("{}")
    assert_clean_error(invoke("diagnose", run, "--html", "/proc/r.html"), "/proc/r.html")


def test_special_files_refused_at_once(tmp_path):
    fifo = tmp_path / "f.bin"
    os.mkfifo(fifo)  # reading it would block forever
    assert_clean_error(invoke("info", fifo), fifo, "FIFO")
    sock_path = tmp_path / "s.bin"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(sock_path))
    try:
        assert_clean_error(invoke("info", sock_path), sock_path, "socket")
    finally:
        sock.close()
    assert_clean_error(invoke("info", "/proc/self/mem"), "/proc/self/mem")
    assert_clean_error(invoke("info", "/dev/zero"), "/dev/zero")
    # a FIFO inside a CSV log folder, too
    folder = tmp_path / "log"
    shutil.copytree(SIM, folder)
    (folder / "gnss.csv").unlink()
    os.mkfifo(folder / "gnss.csv")
    assert_clean_error(invoke("info", folder), "gnss.csv", "FIFO")


@pytest.mark.parametrize("args", [["solve", "--bogus"], ["nope"], ["solve"],
                                  ["solve", SIM, "--heading-source", "sun"],
                                  ["solve", SIM, "--rate", "fast"]])
def test_usage_errors_are_one_line(args):
    result = invoke(*args)
    assert_clean_error(result, "--help")


def test_force_never_deletes_an_input(tmp_path):
    log = tmp_path / "dir" / "log"
    shutil.copytree(SIM, log)
    before = sorted(os.listdir(log))
    # -o is the log, -o contains the log
    assert_clean_error(invoke("solve", log, "-o", log, "--force", "-q"), "input")
    assert_clean_error(invoke("solve", log, "-o", tmp_path / "dir", "--force", "-q"), "input")
    assert_clean_error(invoke("solve", log / "imu.csv", "-o", log, "--force", "-q"), "input")
    # -o contains the config or the alignment file
    old = tmp_path / "old"
    old.mkdir()
    (old / "c.toml").write_text("[filter]\noutput_rate_hz = 1\n")
    (old / "a.json").write_text("{}")
    assert_clean_error(invoke("solve", log, "-o", old, "--force", "--config", old / "c.toml"),
                       "c.toml")
    assert_clean_error(invoke("solve", log, "-o", old, "--force", "--align", old / "a.json"),
                       "a.json")
    assert sorted(os.listdir(log)) == before and sorted(os.listdir(old)) == ["a.json", "c.toml"]


def test_second_run_into_a_locked_output_is_refused(tmp_path):
    import fcntl

    from insproc.writers import atomic

    out = tmp_path / "out"
    # another process holds the lock: a separate open file description, as a second run has
    fd = os.open(atomic._lock_path(out), os.O_CREAT | os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert_clean_error(invoke("solve", SIM, "-o", out, "-q"), out, "another insproc run")
    finally:
        os.close(fd)
    assert not out.exists()
    # released when the holder ends: the lock file of a finished run is gone
    atomic.lock_output(out)
    atomic.release_output_locks()
    assert no_debris(tmp_path) == []


def test_concurrent_processes_one_wins(tmp_path):
    """Two real processes lock the same folder: exactly one gets it."""
    import subprocess
    import sys

    out = tmp_path / "out"
    code = ("import sys, time; from insproc.writers import atomic; "
            "atomic.lock_output(sys.argv[1]); print('locked', flush=True); time.sleep(30)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE,
                              text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert_clean_error(invoke("solve", SIM, "-o", out, "-q"), "another insproc run")
    finally:
        holder.kill()
        holder.wait()


# ---- readers: every malformed record is a counted, reported drop ------------------------------

def _csv_copy(tmp_path, name="log"):
    folder = tmp_path / name
    shutil.copytree(SIM, folder)
    return folder


def _edit(path, fn):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def test_csv_text_in_numeric_columns_is_dropped_and_counted(tmp_path):
    import pandas as pd

    from insproc.readers import read_log

    assert int(pd.__version__.split(".")[0]) >= 2
    folder = _csv_copy(tmp_path)
    n = len((folder / "imu.csv").read_text().splitlines()) - 1

    def damage(lines):
        lines[0] += ",note"  # one extra text column
        lines[1:] = [ln + ",x" for ln in lines[1:]]
        lines[10] = lines[10].replace(",", ",garbage", 1)  # text in a numeric cell
        lines[20] = lines[20][:5] + "\xff" + lines[20][6:]  # a flipped byte
        lines[30] = lines[30] + ",1,2,3"  # too many fields
        lines[-1] = lines[-1][: len(lines[-1]) // 2]  # cut mid-row
        return lines
    _edit(folder / "imu.csv", damage)
    log = read_log(folder)
    assert n - 4 <= len(log.imu) < n
    assert np.isfinite(log.imu.gyro).all() and np.isfinite(log.imu.accel).all()
    assert sum(log.dropped.values()) >= 3
    assert any("imu: dropped" in w for w in log.warnings)


def test_impossible_gnss_values_are_dropped(tmp_path):
    import pandas as pd

    from insproc.readers import read_log

    folder = _csv_copy(tmp_path)
    g = pd.read_csv(folder / "gnss.csv")
    g.loc[5, "lat_deg"] = 95.0
    g.loc[6, "lon_deg"] = 400.0
    g.loc[7, "alt_m"] = 1e9
    g.loc[8, "vn_m_s"] = 3.6e6
    g.loc[9, "alt_m"] = np.inf
    g.to_csv(folder / "gnss.csv", index=False)
    log = read_log(folder)
    assert len(log.gnss) == len(g) - 5
    assert np.all(np.abs(log.gnss.lla[:, 0]) <= np.pi / 2)
    assert np.all(np.abs(log.gnss.lla[:, 2]) < 1e5)
    assert any(k.startswith("gnss: NaN/inf or outside") and v == 5 for k, v in log.dropped.items())


def test_corrupted_time_stamp_in_every_imu_instance(tmp_path):
    """One corrupted TimeMS in any IMU record of the sample copter log (the log ends at 254 s)
    is dropped, whichever instance solve will pick."""
    from insproc.readers import read_log
    from insproc.readers.dataflash_decode import DataFlashRecords

    data = bytearray((SIM.parent / "copter-3.3-log171.bin").read_bytes())
    records = DataFlashRecords(bytes(data))
    for name in ("IMU", "IMU2"):
        offsets = records._type_offsets(records.formats[name].type_id)
        o = int(offsets[len(offsets) // 2])
        assert records.formats[name].columns[0] == "TimeMS"
        data[o + 3:o + 7] = (3_000_000).to_bytes(4, "little")  # TimeMS, after the header
    path = tmp_path / "copter.bin"
    path.write_bytes(bytes(data))
    log = read_log(path)
    imus = [log.imu, *log.other_imus]
    assert len(imus) >= 2
    for imu in imus:
        assert imu.time_s[-1] < 260.0 and np.all(np.diff(imu.time_s) > 0)
    assert sum(v for k, v in log.dropped.items() if "clock jumps" in k) == 2


def test_damaged_dataflash_format_record(tmp_path):
    """A FMT record whose column name is damaged (KeyError 'Pitch' before): the stream is left
    out with a warning."""
    from insproc.readers import read_log

    path = tmp_path / "copter.bin"
    path.write_bytes((SIM.parent / "copter-3.3-log171.bin").read_bytes()
                     .replace(b",Pitch,", b",Pitcx,"))
    log = read_log(path)
    assert log.imu is not None and log.reference is None
    assert any("damaged DataFlash format record" in w for w in log.warnings)


def test_stray_samples_and_nan_rows_in_every_stream():
    from insproc.log import BaroData, ImuData, Log, MagData
    from insproc.sanity import drop_bad_records

    t = np.arange(1000) * 0.01
    t[500] = 3000.0  # one corrupted time stamp in the middle
    gyro = np.zeros((1000, 3))
    accel = np.tile([0.0, 0.0, -9.8], (1000, 1))
    accel[-1] = np.nan  # a trailing NaN row
    log = Log(source="x", format="test")
    log.imu = ImuData(np.arange(1000) * 0.01, gyro.copy(), accel.copy(), name="imu0")
    log.other_imus = [ImuData(t, gyro.copy(), accel.copy(), name="imu1")]
    log.baro = BaroData(np.arange(10.0), np.array([1, 2, np.nan, 4, 1e7, 6, 7, 8, 9, 10.0]))
    log.mag = MagData(np.arange(3.0), np.array([[2e-5, 0, 4e-5], [1.0, 0, 0], [2e-5, 0, 4e-5]]))
    drop_bad_records(log)
    assert len(log.imu) == 999 and len(log.other_imus[0]) == 998
    assert log.other_imus[0].time_s[-1] < 10.0
    assert len(log.baro) == 8 and len(log.mag) == 2
    assert sum(log.dropped.values()) == 1 + 2 + 2 + 1


# ---- plausibility of the result --------------------------------------------------------------

@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A short simulated drive, solved: the reference for the plausibility and diagnose tests."""
    import sys

    from insproc.config import load_config
    from insproc.pipeline import SolveOptions, solve
    from insproc.readers import read_log

    sys.path.insert(0, str(SIM.parents[1]))
    from benchmarks.fuzz_campaign import make_small_log

    log = read_log(make_small_log(tmp_path_factory.mktemp("small") / "log"))
    cfg = load_config()
    cfg.filter.output_rate_hz = 2.0
    return log, solve(log, cfg, SolveOptions())


def test_plausible_solution_passes(small_run):
    from insproc.plausibility import check_solution

    log, result = small_run
    check_solution(result, log.gnss)
    assert "implausible" not in result.stats
    assert not any(w.startswith("IMPLAUSIBLE") for w in result.warnings)


@pytest.mark.parametrize("what, edit", [
    ("latitude", lambda s: s.lla.__setitem__((slice(None), 0), np.radians(95.0))),
    ("height", lambda s: s.lla.__setitem__((slice(-3, None), 2), 1.15e9)),
    ("speed", lambda s: s.vel_ned.__setitem__((5, 0), 3.6e6)),
    ("not a number", lambda s: s.lla.__setitem__((7, 1), np.nan)),
    ("from every accepted GNSS fix", lambda s: s.lla.__setitem__((slice(None), 0),
                                                                 s.lla[:, 0] + 0.01)),
])
def test_impossible_solution_is_an_error(small_run, what, edit):
    import copy

    from insproc.plausibility import check_solution

    log, result = small_run
    bad = copy.deepcopy(result)
    edit(bad.smoothed)
    with pytest.raises(InsprocError, match=what):
        check_solution(bad, log.gnss)


def test_stretch_far_from_fixes_is_flagged(small_run):
    import copy

    from insproc.plausibility import check_solution

    log, result = small_run
    bad = copy.deepcopy(result)
    n = len(bad.smoothed)
    bad.smoothed.lla[n // 2:n // 2 + 10, 0] += 5_000.0 / 6.37e6  # 5 km north for 5 s
    check_solution(bad, log.gnss)
    (stretch,) = bad.stats["implausible"]
    assert stretch["max_distance_m"] > 3_000
    assert any(w.startswith("IMPLAUSIBLE") for w in bad.warnings)


# ---- diagnose on damaged runs ----------------------------------------------------------------

@pytest.fixture(scope="module")
def good_run(small_run, tmp_path_factory):
    from insproc.writers.run import write_run

    log, result = small_run
    out = tmp_path_factory.mktemp("run") / "run"
    write_run(result, log, out)
    return out


@pytest.mark.parametrize("name, content", [
    ("summary.json", b"[]"), ("summary.json", bytes(range(256))), ("summary.json", b""),
    ("summary.json", b'{"solution": 3}'),
    ("solution.csv", None), ("innovations.npz", b"PK\x03\x04trunc"),
    ("reference.csv", b"time_s,lat_deg\nfoo,bar\n\x00\x01"), ("truth.csv", b"time_s\n1\n1\n"),
])
def test_diagnose_on_a_damaged_run(good_run, tmp_path, name, content):
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    path = run / name
    if content is None:  # header only
        content = path.read_bytes().split(b"\n")[0] + b"\n"
    path.write_bytes(content)
    assert_clean_error(invoke("diagnose", run), name)


def test_diagnose_on_the_good_run(good_run):
    result = invoke("diagnose", good_run, "--json")
    assert result.exit_code == 0, result.stderr


def test_clock_jumping_far_ahead_is_refused_not_allocated(tmp_path):
    """Ten IMU rows stamped 1e8 s later (too many to be one corrupted stamp) asked for 1.6e9
    output epochs (an 11 GiB array, found by the long fuzz campaign): now one line."""
    import sys

    sys.path.insert(0, str(SIM.parents[1]))
    from benchmarks.fuzz_campaign import make_small_log

    folder = make_small_log(tmp_path / "log")
    imu = folder / "imu.csv"
    lines = imu.read_text().splitlines()
    tail = []
    for ln in lines[-10:]:
        t, rest = ln.split(",", 1)
        tail.append(f"{float(t) + 1e8!r},{rest}")
    imu.write_text("\n".join(lines + tail) + "\n")
    out = tmp_path / "out"
    assert_clean_error(invoke("solve", folder, "-o", out, "-q"), "clock spans")
    assert not out.exists()
