"""Aiding on the real logs that carry it: the Husky robot's wheel odometry and non-holonomic
constraints, the ArduPilot copter's barometer and magnetometer, the PX4 flight's barometer and
magnetometer. Outage drift is measured against the withheld GNSS fixes (solve's outage report),
since a real log has no truth."""

from pathlib import Path

import numpy as np
import pytest

from insproc.config import load_config
from insproc.pipeline import SolveOptions, solve
from insproc.readers import ReadOptions, read_log

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parents[1]


def _run(log, vehicle, off=(), outages=(), **options):
    cfg = load_config(vehicle=vehicle)
    for key in off:
        setattr(cfg.aiding, key, False)
    cfg.filter.smooth = False
    return solve(log, cfg, SolveOptions(gnss_outages=list(outages), **options))


def _mean_max(result, key):
    rows = [r for r in result.stats["outage_drift"] if r.get("samples")]
    assert rows
    return float(np.mean([r["forward"][key] for r in rows]))


def _accepted(result, name):
    u = result.stats["updates"][name]
    return u["used"] / max(u["used"] + u["rejected"], 1)


@pytest.fixture(scope="module")
def husky():
    return read_log(DATA / "husky-ros2-imu-navsatfix.zstd.mcap",
                    ReadOptions(imu_rotation_deg=(90.0, 0.0, 0.0)))


def test_husky_odometry_and_nhc_bound_the_outage_drift(husky):
    t0 = float(husky.gnss.time_s[husky.gnss.usable()][0])
    outages = [(t0 + 60.0, 60.0, 120.0)]
    rover = _run(husky, "rover", outages=outages)
    assert rover.stats["updates"]["odometry"]["used"] > 1000
    assert _accepted(rover, "odometry") > 0.95 and _accepted(rover, "nhc") > 0.95
    bare = _run(husky, "rover", off=("odometry", "nhc", "zupt", "zaru"), outages=outages)
    # measured here: about 16 m with the rover's aids, about 300 m with GNSS and IMU alone
    assert _mean_max(rover, "horizontal_max_m") < 0.2 * _mean_max(bare, "horizontal_max_m")
    # the odometer scale is learnt, and it is small
    scale = rover.forward.extra["odometry_scale"][-1, 0]
    sigma = rover.forward.extra_sigma["odometry_scale"][-1, 0]
    assert abs(scale) < 0.1 and sigma < 0.5 * load_config(vehicle="rover").aiding.odometry_scale_sigma


@pytest.fixture(scope="module")
def copter():
    return read_log(ROOT / "sample_logs" / "copter-3.3-log171.bin", ReadOptions(imu=1))


def test_copter_baro_holds_the_height_in_outages_and_mag_updates_pass(copter):
    outages = [(85.0, 30.0, 60.0)]
    kw = dict(choose_imu=False)
    copter_cfg = _run(copter, "multirotor", outages=outages, **kw)
    assert _accepted(copter_cfg, "baro") > 0.9 and _accepted(copter_cfg, "mag_heading") > 0.95
    no_baro = _run(copter, "multirotor", off=("baro",), outages=outages, **kw)
    # measured here: about 2 m with the barometer, about 30 m without
    assert _mean_max(copter_cfg, "vertical_max_m") < 0.2 * _mean_max(no_baro, "vertical_max_m")


def test_px4_flight_uses_its_barometer_and_magnetometer():
    log = read_log(DATA / "sitl-events.ulg")
    result = _run(log, "multirotor")
    for name in ("baro", "mag_heading", "gnss_pos"):
        assert result.stats["updates"][name]["used"] > 50, name
        assert _accepted(result, name) > 0.95, name
