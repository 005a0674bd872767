"""Alignment on the real logs through insproc.readers.read_log (enable once the DataFlash, tlog
and ULog readers are merged: move this file to tests/test_align_reallogs_readlog.py).

Same expectations as tests/test_align_reallogs.py, which reads the messages with
pymavlink/pyulog directly.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from insproc.config import IMU_PRESETS
from insproc.estimation.align import align
from insproc.estimation.stationary import detect_stationary
from insproc.nav.attitude import wrap_angle
from insproc.readers import read_log

DATA = Path(__file__).parent / "data"
DEG = math.pi / 180.0


def test_copter_handled_then_still_read_log():
    log = read_log(DATA / "copter-3.3-log171.bin")
    periods = detect_stationary(log.imu, log.gnss)
    assert periods and periods[0].start_s > 15.0
    al = align(log, IMU_PRESETS["consumer"])
    assert al.heading_source == "mag" and al.stationary
    rd = al.reference_difference
    assert rd and abs(rd["roll_deg"]) < 3.0 and abs(rd["pitch_deg"]) < 3.0
    assert abs(rd["yaw_deg"]) < 15.0
    mo = align(log, IMU_PRESETS["consumer"], heading_source="motion")
    assert not mo.stationary and mo.euler_sigma[2] < 5 * DEG
    assert abs(mo.reference_difference["yaw_deg"]) < 10.0


def test_sitl_tlog_read_log():
    log = read_log(DATA / "sitl-stationary.tlog")
    al = align(log, IMU_PRESETS["consumer"])
    truth = log.truth
    ok = np.isfinite(truth.euler).all(axis=1)
    e = np.array([np.interp(al.time_s, truth.time_s[ok], np.unwrap(truth.euler[ok, k]))
                  for k in range(3)])
    err = np.degrees(wrap_angle(al.euler - e))
    assert abs(err[0]) < 0.3 and abs(err[1]) < 0.3
    assert abs(err[2]) < 3 * math.degrees(al.euler_sigma[2])


@pytest.mark.parametrize("name", ["vtol-cubeorange-short.ulg", "sitl-events.ulg"])
def test_px4_read_log(name):
    log = read_log(DATA / name)
    al = align(log, IMU_PRESETS["consumer"])
    rd = al.reference_difference
    assert rd and abs(rd["roll_deg"]) < 2.0 and abs(rd["pitch_deg"]) < 2.0
    assert abs(rd["yaw_deg"]) < 3 * math.degrees(al.euler_sigma[2])
