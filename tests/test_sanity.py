"""Sanity checks of insproc.sanity: each warning fires on a crafted log, not on a clean one, and
the fixes it names work."""

import re

import numpy as np
import pytest

from insproc.errors import InsprocError
from insproc.log import BaroData, ImuData
from insproc.readers import ReadOptions, read_log
from insproc.sanity import (
    apply_imu_units,
    check_log,
    find_gaps,
    find_time_jumps,
    leveling_rotation_deg,
    quietest_window,
)

from .info_synthetic import (
    GRAVITY,
    gnss_rows,
    memory_gnss,
    memory_log,
    still_imu,
    write_csv_folder,
)


def warnings_of(log, word):
    return [w for w in log.warnings if word in w]


def test_clean_log_has_no_warnings(tmp_path):
    t, gyro, accel = still_imu()
    log = read_log(write_csv_folder(tmp_path / "clean", t, gyro, accel, gnss_rows()))
    assert log.warnings == []
    mem = memory_log(t, gyro, accel, memory_gnss(gnss_rows()))
    check_log(mem)
    assert mem.warnings == []


def test_clean_moving_log_has_no_warnings():
    # a vehicle turning and accelerating hard, but within range and at rad/s
    t, gyro, accel = still_imu(duration_s=20.0)
    moving = t >= 5.0  # still for the first 5 s, so the quietest window is at rest
    gyro[moving, 2] += 3.0 * np.sin(2 * np.pi * 0.5 * t[moving])
    accel[moving, 0] += 25.0 * np.sin(2 * np.pi * 1.0 * t[moving])
    log = memory_log(t, gyro, accel)
    check_log(log)
    assert log.warnings == []


def test_low_rate_warns_and_names_the_faster_imu():
    t, gyro, accel = still_imu(rate_hz=10.0, duration_s=60.0)
    log = memory_log(t, gyro, accel)
    check_log(log)
    (w,) = warnings_of(log, "too low for strapdown")
    assert "10.0 Hz" in w and "drift" in w

    fast = ImuData(*still_imu(rate_hz=200.0, duration_s=60.0, seed=3), name="imu2")
    log = memory_log(t, gyro, accel)
    log.other_imus.append(fast)
    check_log(log)
    (w,) = warnings_of(log, "too low for strapdown")
    assert "--imu" in w and "imu2" in w


def test_nominal_50hz_with_jitter_is_not_too_slow():
    t, gyro, accel = still_imu(rate_hz=50.0, duration_s=60.0)
    t = t + np.random.default_rng(4).uniform(-0.002, 0.002, len(t))
    log = memory_log(np.sort(t), gyro, accel)
    check_log(log)
    assert not warnings_of(log, "too low")


ROTATION_RE = re.compile(r"--imu-rotation (-?[\d.]+),(-?[\d.]+),(-?[\d.]+)")


@pytest.mark.parametrize("gravity_dir", [
    (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1),
    # tilted 60 deg in roll and 20 in pitch: no axis is within 10 deg of gravity
    (np.sin(np.radians(20)), -np.sin(np.radians(60)) * np.cos(np.radians(20)),
     -np.cos(np.radians(60)) * np.cos(np.radians(20))),
])
def test_gravity_axis_warning_names_the_rotation_that_fixes_it(tmp_path, gravity_dir):
    t, gyro, accel = still_imu(gravity_dir=gravity_dir)
    folder = write_csv_folder(tmp_path / "rotated", t, gyro, accel)
    log = read_log(folder)
    (w,) = warnings_of(log, "gravity (the upward specific force")
    rpy = tuple(float(x) for x in ROTATION_RE.search(w).groups())

    fixed = read_log(folder, ReadOptions(imu_rotation_deg=rpy))
    mean = fixed.imu.accel.mean(axis=0)
    np.testing.assert_allclose(mean, [0, 0, -GRAVITY], atol=0.05)
    assert not warnings_of(fixed, "gravity (the upward")


def test_level_imu_needs_no_rotation():
    assert leveling_rotation_deg(np.array([0.1, -0.2, -9.8])) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("unit,scale", [("g", 1 / 9.80665), ("mg", 1000 / 9.80665)])
def test_accel_unit_warning_and_fix(tmp_path, unit, scale):
    t, gyro, accel = still_imu()
    folder = write_csv_folder(tmp_path / unit, t, gyro, accel * scale)
    log = read_log(folder)
    (w,) = warnings_of(log, "accelerometer reads gravity")
    assert f"--accel-unit {unit}" in w and f"like {unit}," in w

    fixed = read_log(folder, ReadOptions(accel_unit=unit))
    assert abs(np.linalg.norm(fixed.imu.accel.mean(axis=0)) - GRAVITY) < 0.05
    assert fixed.warnings == []
    assert any("--accel-unit " + unit in a for a in fixed.assumptions)


def test_implausible_accel_scale_warns():
    t, gyro, accel = still_imu()
    log = memory_log(t, gyro, accel * 3.0)
    check_log(log)
    (w,) = warnings_of(log, "accelerometer reads gravity")
    assert "expected about 9.8" in w


def test_deg_s_gyro_at_rest_warns_and_fix_removes_it(tmp_path):
    t, gyro, accel = still_imu(gyro_noise=0.005)
    folder = write_csv_folder(tmp_path / "degs", t, np.degrees(gyro), accel)
    log = read_log(folder)
    (w,) = warnings_of(log, "gyro values look like deg/s")
    assert "at rest" in w and "--gyro-unit deg/s" in w

    fixed = read_log(folder, ReadOptions(gyro_unit="deg/s"))
    np.testing.assert_allclose(fixed.imu.gyro, gyro, atol=1e-9)
    assert fixed.warnings == []


def test_deg_s_gyro_in_flight_and_integer_gyro_warn():
    # never at rest, but turning at hundreds of deg/s
    t, gyro, accel = still_imu(duration_s=20.0)
    rng = np.random.default_rng(5)
    accel += rng.normal(0, 2.0, accel.shape)
    flight = np.degrees(gyro + 4.0 * np.sin(2 * np.pi * 0.3 * t)[:, None])
    log = memory_log(t, flight, accel)
    check_log(log)
    (w,) = warnings_of(log, "look like deg/s")
    assert "beyond the range" in w

    log = memory_log(t, np.round(flight / 20.0), accel)  # whole numbers, small magnitudes
    check_log(log)
    (w,) = warnings_of(log, "look like deg/s")
    assert "whole numbers" in w


def test_saturated_samples_are_counted():
    t, gyro, accel = still_imu(duration_s=20.0)
    clip = 16 * 9.80665
    accel[1000:1010, 2] = -clip  # one run of 10
    accel[3000:3004, 0] = clip  # one run of 4
    accel[5000, 0] = clip  # a single touch is not a run
    gyro[7000:7050, 1] = 34.9  # 50 samples at the gyro range
    log = memory_log(t, gyro, accel)
    check_log(log)
    (wa,) = warnings_of(log, "accelerometer saturated")
    assert "14 samples in 2 runs" in wa
    (wg,) = warnings_of(log, "gyro saturated")
    assert "50 samples in 1 run of" in wg and "+34.9" in wg


def test_saturated_increments_are_counted():
    t, gyro, accel = still_imu(duration_s=10.0)
    dt = 1 / 400.0
    accel[2000:2020, 1] = 8 * 9.80665
    log = memory_log(t, gyro * dt, accel * dt, increments=True)
    check_log(log)
    (w,) = warnings_of(log, "accelerometer saturated")
    assert "20 samples in 1 run of" in w and "m/s (" in w
    assert not warnings_of(log, "gyro saturated")


def test_strong_unclipped_motion_is_not_saturation():
    t, gyro, accel = still_imu(duration_s=20.0)
    accel[:, 0] += np.where(np.arange(len(t)) % 800 < 400, 40.0, 0.0)  # steps, noisy values
    log = memory_log(t, gyro, accel)
    check_log(log)
    assert not warnings_of(log, "saturated")


def test_gaps_and_clock_jumps_are_counted_and_located():
    t, gyro, accel = still_imu(duration_s=60.0)
    keep = np.ones(len(t), bool)
    keep[4000:4004] = False  # 12.5 ms gap
    keep[8000:8100] = False  # 0.2525 s gap: the largest
    keep[12000:12002] = False
    t = t.copy()
    t[16000:] += 100.0  # the clock jumps forward
    log = memory_log(t[keep], gyro[keep], accel[keep])
    check_log(log)
    (wg,) = warnings_of(log, "gaps in the samples")
    assert wg.startswith("imu: 3 gaps")
    largest, at = re.search(r"largest ([\d.]+) s at t=([\d.]+) s", wg).groups()
    assert float(largest) == pytest.approx(0.2525, abs=1e-3)
    assert float(at) == pytest.approx(19.9975, abs=1e-3)
    (wj,) = warnings_of(log, "clock jump")
    assert "1 clock jump or" in wj
    assert float(re.search(r"at t=([\d.]+) s", wj).group(1)) == pytest.approx(39.9975, abs=1e-3)

    gaps = find_gaps(t[keep])
    assert gaps.count == 3 and gaps.largest_at_s == pytest.approx(19.9975)
    jumps = find_time_jumps(t[keep])
    assert jumps.forward == 1 and jumps.largest_s == pytest.approx(100.0025)


def test_non_increasing_time_in_memory_is_reported():
    t, gyro, accel = still_imu(duration_s=5.0)
    t = t.copy()
    t[100] = t[99]
    log = memory_log(t, gyro, accel)
    check_log(log)
    assert warnings_of(log, "time does not increase 1 time (")


def test_gnss_without_fix_is_counted():
    rows = gnss_rows(fix_type=np.where(np.arange(150) < 30, 0, 3))
    t, gyro, accel = still_imu()
    log = memory_log(t, gyro, accel, memory_gnss(rows))
    check_log(log)
    (w,) = warnings_of(log, "no 3D fix")
    assert "30 of 150 samples (20%)" in w and "first 3D fix at t=6.0 s" in w

    log = memory_log(t, gyro, accel, memory_gnss(gnss_rows(fix_type=np.zeros(150, int))))
    check_log(log)
    assert warnings_of(log, "none of the 150 samples has a 3D fix")


def test_nan_values_are_counted_per_stream():
    t, gyro, accel = still_imu()
    gyro[[10, 20, 30], 0] = np.nan
    accel[[20, 40], 2] = np.inf
    log = memory_log(t, gyro, accel)
    log.baro = BaroData(np.arange(10.0), np.where(np.arange(10) == 3, np.nan, 100.0))
    check_log(log)
    (wi,) = warnings_of(log, "imu: 4 of 12000 samples contain NaN")
    assert "first at t=0.025 s" in wi
    assert warnings_of(log, "baro: 1 of 10 samples contain NaN")
    # the NaN samples must not break the other checks
    assert not warnings_of(log, "gravity") and not warnings_of(log, "deg/s")


def test_dead_accelerometer_warns():
    t, gyro, accel = still_imu(duration_s=5.0)
    log = memory_log(t, gyro, np.zeros_like(accel))
    check_log(log)
    assert warnings_of(log, "no stretch of finite, nonzero samples")


def test_increments_are_checked_as_rates():
    t, gyro, accel = still_imu(gravity_dir=(0, 1, 0))
    dt = 1 / 400.0
    log = memory_log(t, gyro * dt, accel * dt, increments=True)
    check_log(log)
    (w,) = warnings_of(log, "gravity (the upward")
    assert "--imu-rotation -90,0,0" in w
    assert not warnings_of(log, "accelerometer reads")
    assert quietest_window(log.imu).gravity_magnitude == pytest.approx(GRAVITY, abs=0.05)


def test_unknown_unit_is_a_user_error():
    t, gyro, accel = still_imu(duration_s=1.0)
    with pytest.raises(InsprocError, match="--accel-unit 'furlong'"):
        apply_imu_units(memory_log(t, gyro, accel), accel_unit="furlong")


def test_checks_stay_quiet_on_a_clean_hour_at_400_hz():
    n = 400 * 3600
    rng = np.random.default_rng(6)
    accel = rng.normal(0, 0.03, (n, 3))
    accel[:, 2] -= GRAVITY
    log = memory_log(np.arange(n) / 400.0, rng.normal(0, 0.003, (n, 3)), accel)
    check_log(log)
    assert log.warnings == []


def test_a_steady_turn_is_not_taken_for_rest():
    """The bundled simulated drive has long constant-rate turns, as still for the accelerometer
    as rest; the gyro-unit check must use the real rest period and stay quiet."""
    from pathlib import Path

    from insproc.readers import read_log

    log = read_log(Path(__file__).resolve().parents[1] / "sample_logs" / "sim-racetrack")
    assert not [w for w in log.warnings if "deg/s" in w], log.warnings
