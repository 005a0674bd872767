"""What solve takes from the log when the user says nothing (issue 10, the Husky case): a strong
IMU rotation hint and the vehicle profile wheel odometry shows, on a derived log of its own (a
simulated rover whose IMU is mounted rolled 90 deg, written and read back as a CSV log)."""

from functools import lru_cache

import numpy as np
import pytest

from insproc.config import load_config
from insproc.log_hints import take_log_hints, vehicle_hint
from insproc.nav.attitude import rotation_from_euler, wrap_angle
from insproc.pipeline import SolveOptions, solve
from insproc.readers import ReadOptions, read_log
from insproc.readers.mounting import rotation_hint
from insproc.writers.csv_log import write_csv_log
from tests import aiding_truth

DEG = np.pi / 180.0


@lru_cache(maxsize=None)
def _rover_sim(speed=1.5, duration_s=70.0):
    return aiding_truth.simulate(aiding_truth.drive(duration_s, speed), np.random.default_rng(4),
                                 imu_preset="consumer", fs=100.0)


def mounted_rotated(tmp_path, rpy_deg, name="rotated"):
    """The simulated rover with its IMU samples in a sensor frame whose attitude in the body
    frame is ``rpy_deg`` (so ``--imu-rotation rpy_deg`` undoes it), as a CSV log folder."""
    sim = _rover_sim()
    log = sim.log
    c = rotation_from_euler(np.radians(rpy_deg)).as_matrix()  # v_body = C v_sensor
    imu = log.imu
    rotated = type(imu)(imu.time_s, imu.gyro @ c, imu.accel @ c, increments=imu.increments)
    log = type(log)(**{**log.__dict__, "imu": rotated})
    folder = tmp_path / name
    write_csv_log(log, folder)
    return folder, sim


def test_strong_hint_is_taken_by_solve_with_a_warning(tmp_path):
    folder, sim = mounted_rotated(tmp_path, (90.0, 0.0, 0.0))
    log = read_log(folder)
    hint = log.metadata["imu_rotation_hint"]
    assert hint["strong"] and hint["rpy_deg"] == [90.0, 0.0, 0.0]
    assert any("--imu-rotation 90,0,0" in w for w in log.warnings)  # the reader only reports
    assert abs(np.median(log.imu.rates()[1][:, 1])) > 9.0  # ... and leaves the samples alone

    cfg = load_config(None, None, None)
    cfg.aiding.mounting = "off"  # the mounting estimate's first pass is not what is tested here
    result = solve(log, cfg, SolveOptions())
    hints = result.stats["log_hints"]
    assert hints["imu_rotation"]["applied"] and hints["vehicle"]["vehicle"] == "rover"
    assert any("assumed --imu-rotation 90,0,0" in w and "override" in w
               for w in result.warnings)
    assert any("vehicle profile 'rover' assumed" in w and "--vehicle" in w
               for w in result.warnings)
    assert not any("use --imu-rotation" in w or "read with --imu-rotation" in w
                   for w in result.warnings)
    assert abs(np.median(log.imu.rates()[1][:, 1])) > 9.0  # the caller's log is not touched
    assert result.stats["coverage"]["fraction_covered"] > 0.99
    best = result.best
    k = np.searchsorted(sim.truth_t, best.time_s).clip(0, len(sim.truth_t) - 1)
    level = wrap_angle(best.euler[:, :2] - sim.log.truth.euler[k, :2])
    assert np.sqrt(np.mean(level ** 2)) < 1.0 * DEG  # the rotation really was undone


def test_hint_not_taken_when_the_user_gave_a_rotation_or_a_vehicle(tmp_path):
    folder, _ = mounted_rotated(tmp_path, (90.0, 0.0, 0.0))
    given = read_log(folder, ReadOptions(imu_rotation_deg=(90.0, 0.0, 0.0)))
    assert "imu_rotation_hint" not in given.metadata
    # --vehicle given: the profile stays the user's
    cfg = load_config(None, None, "generic")
    _, cfg2, report = take_log_hints(read_log(folder), cfg)
    assert "vehicle" not in report and cfg2.aiding.vehicle == "generic" and not cfg2.aiding.nhc
    assert report["imu_rotation"]["applied"]


def test_weak_hint_stays_a_warning(tmp_path):
    # 70 deg of roll: far from level, but not an axis-aligned mounting; a guess would be wrong
    folder, _ = mounted_rotated(tmp_path, (70.0, 0.0, 0.0))
    log = read_log(folder)
    hint = log.metadata["imu_rotation_hint"]
    assert not hint["strong"] and not hint["axis_aligned"]
    new, _, report = take_log_hints(log, load_config(None, None, None))
    assert not report["imu_rotation"]["applied"]
    assert np.array_equal(new.imu.accel, log.imu.accel)
    assert any("--imu-rotation" in w and "gravity" in w for w in new.warnings)


def test_level_imu_has_no_hint_and_tilted_motion_is_not_strong():
    sim = _rover_sim()
    assert rotation_hint(sim.log.imu) is None
    imu = sim.log.imu
    # gravity on +Y only half the time (a vehicle on its side for a while): not strong
    c = rotation_from_euler(np.radians([90.0, 0.0, 0.0])).as_matrix()
    half = len(imu) // 2
    accel = np.vstack([imu.accel[:half], imu.accel[half:] @ c])
    gyro = np.vstack([imu.gyro[:half], imu.gyro[half:] @ c])
    mixed = type(imu)(imu.time_s, gyro, accel, increments=imu.increments)
    hint = rotation_hint(mixed)
    assert hint is None or not hint["strong"]


def test_vehicle_from_wheel_odometry_and_speed():
    sim = _rover_sim()
    assert vehicle_hint(sim.log)["vehicle"] == "rover"
    fast = type(sim.log)(**{**sim.log.__dict__})
    fast.gnss = type(sim.log.gnss)(**{**sim.log.gnss.__dict__,
                                      "vel_ned": sim.log.gnss.vel_ned * 10.0})
    assert vehicle_hint(fast)["vehicle"] == "car"
    none = type(sim.log)(**{**sim.log.__dict__, "odometry": None})
    assert vehicle_hint(none) is None


@pytest.mark.parametrize("rpy", [(-90.0, 0.0, 0.0), (0.0, 90.0, 0.0), (0.0, -90.0, 0.0),
                                 (180.0, 0.0, 0.0)])
def test_other_axis_aligned_mountings_are_strong(rpy):
    sim = _rover_sim()
    imu = sim.log.imu
    c = rotation_from_euler(np.radians(rpy)).as_matrix()
    mounted = type(imu)(imu.time_s, imu.gyro @ c, imu.accel @ c, increments=imu.increments)
    hint = rotation_hint(mounted)
    assert hint["strong"]
    back = rotation_from_euler(np.radians(hint["rpy_deg"])).as_matrix()
    f = np.median(mounted.rates()[1], axis=0) @ back.T  # v_body = C v_sensor
    assert f[2] < -9.0


def test_align_takes_the_hint_solve_takes_and_agrees_with_it(tmp_path):
    """`insproc align` and `insproc solve` on the same rotated-IMU log, no option: the same
    rotation and vehicle profile taken, the same alignment (before, align ran on the raw axes:
    roll 90 deg, another epoch and heading)."""
    from insproc.api import align, alignment_json

    folder, sim = mounted_rotated(tmp_path, (90.0, 0.0, 0.0))
    al = align(folder)
    assert al.log_hints["imu_rotation"]["applied"] and al.log_hints["vehicle"]["vehicle"] == "rover"
    assert any("assumed --imu-rotation 90,0,0" in w for w in al.warnings)
    assert alignment_json(al)["log_hints"]["imu_rotation"]["rpy_deg"] == [90.0, 0.0, 0.0]
    k = int(np.searchsorted(sim.truth_t, al.time_s))
    assert abs(wrap_angle(al.euler[0] - sim.log.truth.euler[k, 0])) < 2.0 * DEG  # not 90 off
    result = solve(read_log(folder), load_config(None, None, None), SolveOptions())
    solved = result.alignment
    assert solved["time_s"] == pytest.approx(al.time_s, abs=1e-9)
    assert solved["heading_source"] == al.heading_source
    # solve aligns after turning the IMU into the vehicle frame by the mounting it estimates
    # (as `solve --align FILE` turns a given alignment): the same level, so turned; the yaw
    # (here the GNSS course, a vehicle heading) within the mounting's yaw
    from insproc.estimation.mounting import turn_alignment

    applied = np.radians(result.stats.get("mounting", {}).get("applied_deg") or [0, 0, 0])
    turned = turn_alignment(al, applied)
    for i, name in enumerate(("roll", "pitch")):
        assert solved[f"{name}_deg"] == pytest.approx(np.degrees(turned.euler[i]), abs=1e-6)
    assert abs(wrap_angle(np.radians(solved["yaw_deg"]) - al.euler[2])) <= abs(applied[2]) + 1e-8
    for i, name in enumerate(("roll", "pitch", "yaw")):
        assert solved[f"sigma_{name}_deg"] == pytest.approx(np.degrees(al.euler_sigma[i]),
                                                            abs=1e-6)
