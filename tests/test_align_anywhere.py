"""Alignment anywhere (issue 10): the start-up cases of `insproc simulate`, each aligned with no
option, checked against the simulator's truth; candidates, refusals and their reports."""

import json
import math
from functools import lru_cache

import numpy as np
import pytest
from click.testing import CliRunner

from insproc import sim
from insproc.config import IMU_PRESETS
from insproc.errors import InsprocError
from insproc.estimation.align import align, format_alignment
from insproc.estimation.stationary import detect_stationary
from insproc.log import GnssData, ImuData, Log
from insproc.nav.attitude import wrap_angle

DEG = math.pi / 180.0
MODEL = IMU_PRESETS["consumer"]


@lru_cache(maxsize=None)
def startup_log(name: str, seed: int = 1) -> Log:
    """A start-up case at 100 Hz IMU, 5 Hz GNSS (quick), with its own vibration options."""
    traj = sim.SCENARIOS[name](sim.STARTUP_SCENARIOS[name])
    return sim.simulate(traj, MODEL, imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=seed,
                        **sim.SCENARIO_OPTIONS.get(name, {}))


def heading_error(log: Log, t: float, yaw: float) -> float:
    k = min(int(np.searchsorted(log.truth.time_s, t)), len(log.truth.time_s) - 1)
    return float(wrap_angle(yaw - log.truth.euler[k, 2]))


@pytest.mark.parametrize("name", sorted(sim.STARTUP_SCENARIOS))
def test_startup_case_aligns_with_no_option(name):
    """Every start-up case aligns with no option; the chosen heading and every candidate's
    heading is within 3 sigma of the truth at its epoch."""
    log = startup_log(name)
    al = align(log, MODEL)
    err = heading_error(log, al.time_s, al.euler[2])
    assert abs(err) <= 3.0 * al.euler_sigma[2], (name, np.degrees(err),
                                                 np.degrees(al.euler_sigma[2]))
    assert al.euler_sigma[2] < 15.0 * DEG  # each case carries enough to find its heading
    assert sum(c["chosen"] for c in al.candidates) == 1
    chosen = next(c for c in al.candidates if c["chosen"])
    assert chosen["sigma_yaw_deg"] == pytest.approx(
        min(c["sigma_yaw_deg"] for c in al.candidates), rel=CHOICE_TOL)
    for c in al.candidates:
        e = heading_error(log, c["time_s"], math.radians(c["yaw_deg"]))
        assert abs(e) <= 3.0 * math.radians(c["sigma_yaw_deg"]) + 1e-9, (name, c)
    # the filter starts where the alignment says, inside the GNSS data
    assert log.gnss.time_s[0] - 1.0 <= al.time_s <= log.gnss.time_s[-1]


CHOICE_TOL = 0.26  # near-ties (within 25 % of the best sigma) may go to an earlier start


def test_vibrating_rest_is_one_rest_period():
    """35 s of engine idle (+-3 deg/s, 0.5 m/s^2 at 20-40 Hz) is one rest, not fragments."""
    log = startup_log("idle-vibration")
    periods = detect_stationary(log.imu, log.gnss)
    assert len(periods) >= 1
    first = periods[0]
    assert first.start_s < 2.0 and 33.0 < first.end_s < 37.5, periods
    # and no rest while driving (the vibration goes on)
    assert all(p.start_s < 37.5 for p in periods)
    # the same vibration without GNSS: the quiet windows set the level, still one long rest
    no_gnss = detect_stationary(log.imu, None)
    assert any(p.duration_s > 25.0 and p.start_s < 5.0 for p in no_gnss), no_gnss


def test_slow_rover_gets_a_course_heading():
    log = startup_log("slow-rover")
    al = align(log, MODEL)
    assert al.heading_source == "course" and not al.stationary
    wheeled = align(log, MODEL, ground_vehicle=True)
    assert wheeled.heading_source == "course"
    assert wheeled.euler_sigma[2] < al.euler_sigma[2] and wheeled.euler_sigma[2] < 8.0 * DEG
    assert abs(heading_error(log, wheeled.time_s, wheeled.euler[2])) < 3 * wheeled.euler_sigma[2]


def test_end_rest_log_chooses_the_early_motion():
    """3 s rest, flight, 60 s rest at the end, no magnetometer: the end rest has no motion
    after it and gives no heading, so the alignment is early in the log."""
    log = startup_log("end-rest")
    al = align(log, MODEL)
    assert al.time_s < 60.0 and al.heading_source == "motion"
    periods = detect_stationary(log.imu, log.gnss)
    assert periods[-1].duration_s > 55.0  # the end rest is there...
    assert all(c["filter_start_s"] < periods[-1].start_s for c in al.candidates)  # ...no heading


def test_wide_heading_instead_of_refusal():
    """Gentle motion that never pins the heading to a few degrees: a wide-heading alignment
    with an honest sigma, not a refusal."""
    t = np.arange(0.0, 60.0, 0.01)
    n = len(t)
    rng = np.random.default_rng(2)
    # level, constant heading, constant 2 m/s north: no acceleration, nothing shows the yaw
    yaw = 50.0 * DEG
    c = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                  [0, 0, 1.0]])
    f = np.tile(c.T @ np.array([0.0, 0.0, -9.806]), (n, 1)) + rng.normal(0, 0.02, (n, 3))
    w = rng.normal(0, 0.002, (n, 3))
    tg = t[::20]
    lla = np.stack([0.8 + 2.0 * tg / 6.37e6, np.full(len(tg), 0.15), np.full(len(tg), 400.0)],
                   axis=1)
    vel = np.tile([2.0, 0.0, 0.0], (len(tg), 1)) + rng.normal(0, 0.05, (len(tg), 3))
    gnss = GnssData(time_s=tg, lla=lla, vel_ned=vel, vel_sigma_ned=np.full((len(tg), 3), 0.1),
                    fix_type=np.full(len(tg), 3))
    log = Log(source="gentle", format="sim", imu=ImuData(t, w, f), gnss=gnss)
    al = align(log, MODEL)
    assert al.euler_sigma[2] > 20.0 * DEG  # wide, and says so
    assert abs(wrap_angle(al.euler[2] - yaw)) <= 3 * al.euler_sigma[2]
    assert any("wide heading" in w for w in al.warnings)


def test_refusal_names_what_would_show_the_heading():
    """At rest throughout, no magnetometer, consumer gyros: nothing could ever show the
    heading, and the error says what would."""
    n = 6000
    t = np.arange(n) / 100.0
    rng = np.random.default_rng(0)
    f = np.array([0.0, 0.0, -9.806]) + rng.normal(0, 0.02, (n, 3))
    w = rng.normal(0, 0.002, (n, 3))
    tg = np.arange(0.0, 60.0, 0.2)
    gnss = GnssData(time_s=tg, lla=np.tile([0.8, 0.15, 400.0], (len(tg), 1)),
                    vel_ned=np.zeros((len(tg), 3)), vel_sigma_ned=np.full((len(tg), 3), 0.1),
                    fix_type=np.full(len(tg), 3))
    log = Log(source="still.bin", format="sim", imu=ImuData(t, w, f), gnss=gnss)
    with pytest.raises(InsprocError) as exc:
        align(log, MODEL)
    msg = str(exc.value)
    assert "\n" not in msg and "--initial-yaw" in msg
    for what in ("GNSS velocity", "magnetometer", "dual-antenna", "gyrocompass"):
        assert what in msg


def test_window_and_initial_yaw_still_override():
    log = startup_log("end-rest")
    forced = align(log, MODEL, window=(90.0, 150.0), initial_yaw=10.0 * DEG)
    assert forced.window == (90.0, 150.0) and forced.heading_source == "user"
    assert forced.euler[2] == pytest.approx(10.0 * DEG) and forced.stationary
    moving = startup_log("moving-start")
    user = align(moving, MODEL, initial_yaw=40.0 * DEG, initial_yaw_sigma=2.0 * DEG)
    assert user.heading_source == "user" and user.window is None
    assert abs(user.euler[0] - moving.truth.euler[0, 0]) < 3 * user.euler_sigma[0] + 2 * DEG


def test_align_cli_lists_every_candidate(tmp_path):
    from insproc.cli import cli
    from insproc.writers.csv_log import write_csv_log

    write_csv_log(startup_log("end-rest"), tmp_path / "log", force=True)
    runner = CliRunner()
    res = runner.invoke(cli, ["align", str(tmp_path / "log"), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    cands = d["candidates"]
    assert len(cands) >= 2 and sum(c["chosen"] for c in cands) == 1
    for c in cands:
        assert {"start_s", "end_s", "heading_source", "sigma_yaw_deg", "chosen"} <= set(c)
        assert c["start_s"] <= c["end_s"]
    res = runner.invoke(cli, ["align", str(tmp_path / "log")])
    assert res.exit_code == 0 and "candidates considered" in res.output
    assert res.output.count("<- chosen") == 1
    al = align(startup_log("end-rest"), MODEL)
    assert "candidates considered" in format_alignment(al)


# --- the simulated start-up cases themselves ---------------------------------------------------

@pytest.mark.parametrize("name", sorted(sim.STARTUP_SCENARIOS))
def test_startup_trajectory_derivatives_are_consistent(name):
    """Reported accelerations and attitude rates are the derivatives of velocity and attitude
    (central differences away from the profiles' breakpoints)."""
    traj = sim.SCENARIOS[name](sim.STARTUP_SCENARIOS[name])
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(traj.t_start + 1.0, traj.t_end - 1.0, 200))
    bp = traj.breakpoints()
    if len(bp):
        t = t[np.min(np.abs(t[:, None] - bp[None, :]), axis=1) > 1e-3]
    h = 1e-5
    att, att_rate, vel, acc = traj.motion(t)
    vp, vm = traj.motion(t + h)[2], traj.motion(t - h)[2]
    np.testing.assert_allclose((vp - vm) / (2 * h), acc, atol=1e-5)
    ap, am = traj.motion(t + h)[0], traj.motion(t - h)[0]
    np.testing.assert_allclose((ap - am) / (2 * h), att_rate, atol=1e-5)


def test_end_rest_and_moving_start_timing():
    er = sim.end_rest(160.0)
    speed = np.linalg.norm(er.velocity(np.linspace(0.0, 160.0, 1601))[0], axis=1)
    t = np.linspace(0.0, 160.0, 1601)
    assert speed[t <= 3.0].max() == 0.0 and speed[t >= 100.0].max() == 0.0
    assert speed.max() > 5.0
    ms = sim.moving_start(120.0)
    assert np.linalg.norm(ms.velocity(np.array([0.0]))[0]) > 10.0
    rover = sim.slow_rover(240.0)
    s = np.linalg.norm(rover.velocity(np.linspace(0.0, 240.0, 241))[0], axis=1)
    np.testing.assert_allclose(s, 0.3, atol=1e-9)


def test_vibration_increments_are_exact_integrals_of_its_rates():
    vib = sim.Vibration()
    edges = np.linspace(0.0, 2.0, 401)
    inc_g, inc_a = sim.vibration_outputs(edges, vib, np.random.default_rng(3), increments=True)
    fine = np.linspace(0.0, 2.0, 400 * 200 + 1)
    rate_g, rate_a = sim.vibration_outputs(fine, vib, np.random.default_rng(3), increments=False)
    # Riemann sum of the rates over each coarse interval (rates at the fine interval ends)
    full_g = np.vstack([np.zeros((1, 3)), np.cumsum(rate_g, axis=0)]) * (fine[1] - fine[0])
    coarse = full_g[::200]
    np.testing.assert_allclose(np.diff(coarse, axis=0), inc_g, atol=2e-6)
    amp = np.abs(rate_a).max(axis=0)
    assert np.all(amp <= 1.5 * np.asarray(vib.accel_amp_m_s2) + 1e-12)
    assert np.all(amp > 0.3 * np.asarray(vib.accel_amp_m_s2))
    assert abs(inc_a.sum(axis=0)).max() < 0.05  # zero-mean: no velocity drift from it


def test_solve_starts_at_the_chosen_candidate_and_records_it():
    """The end-rest log (which the old alignment refused) solves with no option; the filter
    starts at the chosen candidate, whose heading stays within the solution's sigma later."""
    from insproc.config import load_config
    from insproc.pipeline import SolveOptions, solve

    log = startup_log("end-rest")
    result = solve(log, load_config(None, "consumer"), SolveOptions())
    cands = result.alignment["candidates"]
    (chosen,) = [c for c in cands if c["chosen"]]
    # the alignment is at the chosen candidate; the backward pass then carries it to the start
    # of the log (insproc.estimation.backward), so the solution covers the whole span
    cov = result.stats["coverage"]
    assert cov["alignment_time_s"] == pytest.approx(chosen["filter_start_s"], abs=0.11)
    t = result.forward.time_s
    assert t[0] < 60.0 and t[-1] > log.imu.time_s[-1] - 0.2  # to the last 10 Hz output
    sol = result.best
    k = np.searchsorted(log.truth.time_s, sol.time_s)
    k = np.minimum(k, len(log.truth.time_s) - 1)
    yaw_err = wrap_angle(sol.euler[:, 2] - log.truth.euler[k, 2])
    late = sol.time_s > 60.0
    assert np.max(np.abs(yaw_err[late]) / np.maximum(sol.euler_sigma[late, 2], 1e-6)) < 4.0
