"""`insproc info`: the summary (insproc.inspect) and the CLI command, on synthetic CSV logs."""

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from insproc.cli import cli
from insproc.inspect import format_summary, summarize
from insproc.readers import read_log

from .info_synthetic import LAT_DEG, LON_DEG, gnss_rows, still_imu, write_csv_folder


def run_info(*args):
    return CliRunner().invoke(cli, ["info", *map(str, args)])


@pytest.fixture
def clean_folder(tmp_path):
    t, gyro, accel = still_imu(duration_s=30.0)
    trajectory = {"time_s": np.arange(0.0, 30.0, 0.1), "lat_deg": LAT_DEG, "lon_deg": LON_DEG,
                  "alt_m": 488.0, "roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 90.0}
    return write_csv_folder(tmp_path / "clean", t, gyro, accel, gnss_rows(),
                            {"reference.csv": trajectory})


def test_summary_streams_rates_and_gaps(tmp_path):
    t, gyro, accel = still_imu(duration_s=30.0)
    keep = np.ones(len(t), bool)
    keep[2000:2040] = False  # a 0.1025 s gap at t=4.9975
    keep[6000:6003] = False
    rows = gnss_rows()
    folder = write_csv_folder(tmp_path / "gappy", t[keep], gyro[keep], accel[keep], rows)
    summary = summarize(read_log(folder))
    json.dumps(summary, allow_nan=False)  # strictly valid JSON

    imu = summary["streams"]["imu"]
    assert imu["kind"] == "imu" and imu["used_for_navigation"]
    assert imu["samples"] == keep.sum()
    assert imu["rate_hz"] == pytest.approx(400.0, rel=1e-6)
    assert imu["gaps"]["count"] == 2
    assert imu["gaps"]["largest_s"] == pytest.approx(0.1025, abs=1e-6)
    assert imu["gaps"]["largest_at_s"] == pytest.approx(4.9975, abs=1e-6)
    assert imu["time_jumps"]["forward"] == 0
    assert imu["quietest_window"]["at_rest"]
    assert imu["quietest_window"]["specific_force_magnitude_m_s2"] == pytest.approx(9.81, abs=0.05)

    gnss = summary["streams"]["gnss"]
    assert gnss["rate_hz"] == pytest.approx(5.0) and gnss["samples"] == 150
    assert gnss["gaps"]["count"] == 0
    assert summary["duration_s"] == pytest.approx(t[-1])
    assert "imu" in summary["units"]["model"] and summary["units"]["assumptions"]
    assert any("gaps in the samples" in w for w in summary["warnings"])


def test_gnss_fix_quality_over_time():
    from insproc.log import Log

    from .info_synthetic import memory_gnss

    fix = np.full(300, 3)
    fix[:20] = 0  # no fix for the first 4 s
    fix[100:150] = 2  # a 10 s outage (2D only) from t=20
    fix[200:] = 6  # RTK fixed from t=40
    rows = gnss_rows(duration_s=60.0, fix_type=fix)
    log = Log("memory", "test", gnss=memory_gnss(rows))
    q = summarize(log)["gnss_fix"]
    assert q["fraction_by_fix_type"] == pytest.approx(
        {"no fix": 20 / 300, "2D": 50 / 300, "3D": 130 / 300, "RTK fixed": 100 / 300})
    assert q["first_3d_fix_s"] == pytest.approx(4.0)
    assert q["first_fix_lat_lon_deg"] == pytest.approx([LAT_DEG, LON_DEG])
    assert (q["satellites_min"], q["satellites_max"]) == (9, 12)
    assert q["accuracy_fields"] == {"position_sigma": False, "velocity_sigma": False,
                                    "velocity": False, "heading": False}
    assert q["outages"]["count"] == 1
    assert q["outages"]["longest_s"] == pytest.approx(10.2)
    assert q["outages"]["longest_at_s"] == pytest.approx(19.8)
    assert [s["fix"] for s in q["fix_timeline"]] == ["no fix", "3D", "2D", "3D", "RTK fixed"]
    assert q["fix_timeline"][2]["start_s"] == pytest.approx(20.0)


def test_estimator_truth_and_text(clean_folder):
    summary = summarize(read_log(clean_folder))
    assert summary["onboard_estimator"] == {"present": True, "name": "reference",
                                            "samples": 300, "fields": ["position", "attitude"]}
    assert summary["truth"] == {"present": False}
    assert summary["warnings"] == [] and summary["dropped"] == {}
    text = format_summary(summary)
    assert "400.00 Hz" in text and "5.00 Hz" in text
    assert "Onboard estimator: reference (position, attitude, 300 samples)" in text
    assert "first 3D fix: t=0.000 s" in text
    assert "Warnings: none" in text


def test_stationary_periods_come_from_the_align_module(clean_folder):
    from insproc.estimation.stationary import detect_stationary

    log = read_log(clean_folder)
    summary = summarize(log)
    expected = detect_stationary(log.imu, gnss=log.gnss)
    assert [(p["start_s"], p["end_s"]) for p in summary["stationary_periods"]] == [
        (pytest.approx(p.start_s), pytest.approx(p.end_s)) for p in expected]
    assert expected  # the fixture's log starts at rest
    p = expected[0]
    assert f"t={p.start_s:.1f}-{p.end_s:.1f} s" in format_summary(summary)


def test_cli_info_prints_text_and_json(clean_folder):
    result = run_info(clean_folder)
    assert result.exit_code == 0, result.output
    assert "Streams" in result.output and "imu" in result.output

    result = run_info(clean_folder, "--json")
    assert result.exit_code == 0
    summary = json.loads(result.stdout)
    assert summary["streams"]["imu"]["rate_hz"] == pytest.approx(400.0)
    assert summary["format"] == "insproc CSV"


def test_cli_info_unit_and_rotation_options(tmp_path):
    t, gyro, accel = still_imu(gravity_dir=(0, 1, 0))
    folder = write_csv_folder(tmp_path / "mg_rotated", t, gyro, accel * 1000 / 9.80665)
    plain = json.loads(run_info(folder, "--json").output)
    assert any("--accel-unit mg" in w for w in plain["warnings"])
    assert any("--imu-rotation -90,0,0" in w for w in plain["warnings"])

    result = run_info(folder, "--json", "--accel-unit", "mg", "--imu-rotation", "-90,0,0")
    assert result.exit_code == 0
    fixed = json.loads(result.stdout)
    assert fixed["warnings"] == []
    quiet = fixed["streams"]["imu"]["quietest_window"]
    assert quiet["mean_specific_force_m_s2"] == pytest.approx([0, 0, -9.81], abs=0.05)


def bad_inputs(tmp_path):
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    noise = tmp_path / "noise.bin"
    noise.write_bytes(np.random.default_rng(7).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    no_imu = tmp_path / "no_imu"
    no_imu.mkdir()
    pd.DataFrame(gnss_rows()).to_csv(no_imu / "gnss.csv", index=False)
    empty_imu = tmp_path / "empty_imu"
    empty_imu.mkdir()
    (empty_imu / "imu.csv").write_text("")
    return {"empty file": empty, "random bytes": noise, "missing": tmp_path / "nothing.ulg",
            "folder without imu.csv": no_imu, "empty imu.csv": empty_imu}


@pytest.mark.parametrize("case", ["empty file", "random bytes", "missing",
                                  "folder without imu.csv", "empty imu.csv"])
def test_cli_info_bad_input_is_one_line_exit_2(tmp_path, case):
    path = bad_inputs(tmp_path)[case]
    result = run_info(path)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("insproc: error: ")
    assert str(path.name) in lines[0]
    assert "Traceback" not in result.output and result.stdout == ""


def test_messy_csv_counts_are_shown(tmp_path):
    t, gyro, accel = still_imu(duration_s=10.0)
    imu = pd.DataFrame(np.column_stack([t, gyro, accel]),
                       columns=["time_s", "gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s",
                                "accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2"])
    imu.loc[[100, 200, 300], "time_s"] = np.nan  # 3 rows without a time
    imu.loc[[500, 501], "gyro_x_rad_s"] = np.nan  # 2 rows with NaN values
    imu = pd.concat([imu, imu.iloc[[1000, 1001, 1002, 1003]]])  # 4 duplicated times, out of order
    folder = tmp_path / "messy"
    folder.mkdir()
    imu.to_csv(folder / "imu.csv", index=False)
    rows = pd.DataFrame(gnss_rows(duration_s=10.0))
    rows.loc[[0, 1, 2], "fix_type"] = 0
    rows.to_csv(folder / "gnss.csv", index=False)

    result = run_info(folder, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    dropped = summary["dropped"]
    assert dropped[f"{folder / 'imu.csv'}: non-finite time"] == 3
    assert dropped[f"{folder / 'imu.csv'}: duplicated time stamp"] == 4
    # the 2 rows with NaN values are dropped and counted too (issue 15: a NaN IMU row broke
    # the smoother), instead of being kept with a warning
    nan_key = next(k for k in dropped if k.startswith("imu: NaN/inf"))
    assert dropped[nan_key] == 2
    assert summary["dropped_total"] == 9
    assert summary["streams"]["imu"]["samples"] == 4000 - 3 - 2
    warnings = summary["warnings"]
    assert any("time goes backwards 1 time(s)" in w for w in warnings)
    assert any("imu: dropped 2 of 3997 records" in w for w in warnings)
    assert any("gnss: 3 of 50 samples" in w for w in warnings)

    text = run_info(folder).output
    assert "Dropped records: 9" in text and "duplicated time stamp: 4" in text
    assert "imu: dropped 2 of 3997 records" in text
