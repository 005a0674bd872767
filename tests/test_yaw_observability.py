"""The summary says where and why the yaw is not held (review leftover of session 6: the
copter's final smoothed yaw 1-sigma of 58 deg after landing came with no explanation).

A simulated consumer-IMU drive with turns that stops for 300 s with no heading aid: no
magnetometer, and no ZARU (as on the copter after landing, whose rest was not detected), so
GNSS velocity at rest shows nothing of the heading and the yaw 1-sigma grows past 10 deg.
With the ZARU the rest holds the heading and nothing is reported. A constructed solution
checks the other reasons (constant velocity, no GNSS)."""

import dataclasses
import json
from functools import lru_cache

import numpy as np
import pytest

from insproc import sim
from insproc.cli import format_solve_summary
from insproc.config import IMU_PRESETS, Config
from insproc.estimation import yaw_observability as yo
from insproc.pipeline import SolveOptions, solve
from insproc.solution import InnovationRecord, NavSolution
from insproc.writers.run import write_run

IMU = dataclasses.replace(IMU_PRESETS["consumer"])
STOP_S = 300.0


@lru_cache(maxsize=None)
def stop_log():
    b = sim.CourseBuilder(course0=np.radians(30.0))
    b.wait(5.0).accelerate(10.0, 5.0)
    for _ in range(2):
        b.straight(8.0).turn(np.pi / 2, 0.25, 2.0)
    b.accelerate(0.0, 5.0).wait(STOP_S)
    return sim.simulate(b.build(name="long-stop"), IMU, imu_rate_hz=100.0, gnss_rate_hz=5.0,
                        seed=5, gnss=sim.GnssModel(pos_sigma_m=(1.0, 1.0, 2.0),
                                                   vel_sigma_m_s=(0.1, 0.1, 0.1)))


@lru_cache(maxsize=None)
def stop_run(zaru: bool):
    config = Config(imu=IMU)
    config.aiding.zaru = zaru
    return solve(stop_log(), config, SolveOptions())


def test_a_long_stop_without_heading_aid_is_explained(tmp_path):
    log, res = stop_log(), stop_run(False)
    sol = res.best
    sigma = np.degrees(sol.euler_sigma[:, 2])
    assert sigma[-1] > 1.2 * yo.YAW_SIGMA_LIMIT_DEG  # the case is what it should be
    (s,) = res.stats["yaw_observability"]["stretches"]
    t_stop = float(log.truth.time_s[-1]) - STOP_S
    first_above = float(sol.time_s[np.flatnonzero(sigma > yo.YAW_SIGMA_LIMIT_DEG)[0]])
    assert s["span_s"][0] == pytest.approx(first_above) and s["span_s"][0] > t_stop
    assert s["to_end"] and s["max_sigma_deg"] == pytest.approx(sigma[-1])
    assert s["at_rest_share"] == 1.0
    assert s["updates_accepted"]["gnss_vel"] > 0 and s["updates_accepted"]["zaru"] == 0
    assert s["reasons"] == ["at rest", "no ZARU (rest not detected)", "no magnetometer heading"]
    # one summary line, and the same report in summary.json
    files = write_run(res, log, tmp_path / "run")
    line, = [x for x in format_solve_summary(res, tmp_path, files, 1.0).splitlines()
             if x.startswith("yaw unobservable")]
    assert line == (f"yaw unobservable from {s['span_s'][0]:.1f} s (smoothed): at rest, no ZARU "
                    "(rest not detected), no magnetometer heading; 1-sigma reaches "
                    f"{sigma[-1]:.0f} deg")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stats"]["yaw_observability"]["stretches"][0]["reasons"] == s["reasons"]


def test_a_stop_with_zaru_holds_the_heading_and_says_nothing():
    res = stop_run(True)
    assert np.degrees(res.best.euler_sigma[-1, 2]) < 2.0
    assert res.stats["yaw_observability"] == {}
    assert not any(x.startswith("yaw") for x in yo.format_yaw_report({}))


def _solution(t, vel, yaw_sigma_deg):
    n = len(t)
    z3 = np.zeros((n, 3))
    euler_sigma = np.zeros((n, 3))
    euler_sigma[:, 2] = np.radians(yaw_sigma_deg)
    return NavSolution("forward", t, z3, vel, z3, z3 + 1, z3 + 0.1, euler_sigma, z3, z3, z3, z3,
                       np.zeros((n, 3, 3)))


def _record(name, t, accepted):
    n = len(t)
    return InnovationRecord(name, ["x"], "m", t, np.zeros((n, 1)), np.ones((n, 1, 1)),
                            np.zeros(n), np.asarray(accepted, bool))


def test_reasons_in_motion_and_without_gnss():
    t = np.arange(0.0, 100.0, 0.1)
    vel = np.tile([10.0, 0.0, 0.0], (len(t), 1))
    # a turn (horizontal acceleration) over 20-30 s; the sigma above the limit over 40-90 s
    turn = (t >= 20) & (t < 30)
    vel[turn] = 10.0 * np.column_stack([np.cos(0.3 * (t[turn] - 20)),
                                        np.sin(0.3 * (t[turn] - 20)), 0 * t[turn]])
    vel[t >= 30] = vel[np.flatnonzero(turn)[-1]]
    sigma = np.where((t >= 40) & (t < 90), 25.0, 2.0)
    gnss_t = np.arange(0.0, 100.0, 0.2)
    # GNSS lost from 60 s: the stretch still had it from 40 to 60 s
    rec = _record("gnss_vel", gnss_t, gnss_t < 60)
    rep = yo.yaw_report(_solution(t, vel, sigma), {"gnss_vel": rec}, log_has_mag=True,
                        mag_aiding=True)
    (s,) = rep["stretches"]
    assert s["span_s"] == pytest.approx([40.0, 89.9]) and not s["to_end"]
    assert s["reasons"] == ["no horizontal acceleration (GNSS velocity shows no heading)",
                            "no magnetometer heading accepted"]
    rep = yo.yaw_report(_solution(t, vel, sigma), {"gnss_vel": _record("gnss_vel", gnss_t,
                                                                       gnss_t < 30)})
    assert "no GNSS" in rep["stretches"][0]["reasons"]
    (line,) = yo.format_yaw_report(rep)
    assert line.startswith("yaw unobservable over 40.0-89.9 s (forward): no horizontal ")
    # the turn itself: accelerating, with GNSS and a magnetometer, is no reason to report
    sigma = np.where(turn, 25.0, 2.0)
    rep = yo.yaw_report(_solution(t, vel, sigma), {
        "gnss_vel": rec, "mag_heading": _record("mag_heading", gnss_t, np.ones(len(gnss_t)))})
    (s,) = rep["stretches"]
    assert s["reasons"] == [] and s["accelerating_share"] > 0.8
    assert yo.format_yaw_report(rep)[0].startswith("yaw 1-sigma above 10 deg over 20.0-29.9 s")
