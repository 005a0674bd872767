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
