"""Whole-log coverage: the time-reversal transforms, reversed strapdown mechanization, and a
simulated drive aligned on its final rest (backward pass to the start, then one forward filter
+ smoother over the whole log) against the truth and against a run aligned at the start."""

import json

import numpy as np
import pandas as pd
import pytest

from insproc import sim
from insproc.errors import InsprocError
from insproc.estimation import backward
from insproc.estimation import error_model as em
from insproc.estimation.aiding import OdometerSpeed, ZeroAngularRate
from insproc.estimation.ekf import InitialState
from insproc.estimation.measurements import GnssPosition, GnssVelocity, Measurement
from insproc.nav import earth, strapdown
from insproc.nav.strapdown import imu_increments
from insproc.pipeline import SolveOptions, solve

from . import backward_scenario as sc

# --- transforms --------------------------------------------------------------------------------

def test_reversal_transforms_flip_the_odd_quantities_and_undo_themselves():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.009, 0.011, 50)) + 10.0
    dt = np.diff(np.concatenate([[t[0] - 0.01], t]))
    dth, dv = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    origin = 25.0
    tr, dtr, dthr, dvr = backward.reverse_imu(t, dt, dth, dv, origin)
    assert np.all(np.diff(tr) > 0)
    # the increment ending at t[k] covers (t[k] - dt[k], t[k]]: reversed it ends at
    # origin - (t[k] - dt[k])
    assert tr[-1] == pytest.approx(origin - (t[0] - dt[0]))
    np.testing.assert_allclose(dthr[-1], -dth[0])
    np.testing.assert_allclose(dvr[-1], dv[0])
    t2, dt2, dth2, dv2 = backward.reverse_imu(tr, dtr, dthr, dvr, origin)
    for a, b in ((t2, t), (dt2, dt), (dth2, dth), (dv2, dv)):
        np.testing.assert_allclose(a, b, atol=1e-12)

    times = np.array([11.0, 12.0, 13.0])
    vel = rng.normal(size=(3, 3))
    lla = np.array([[0.8, 0.1, 100.0]] * 3)
    cases = [(GnssPosition(times, lla, np.ones((3, 3)), np.zeros(3)), 1.0),
             (GnssVelocity(times, vel, np.ones((3, 3)), np.zeros(3)), -1.0),
             (ZeroAngularRate(times, vel, np.ones((3, 3))), -1.0),
             (OdometerSpeed(times, vel[:, 0], np.ones(3), 15), -1.0)]
    for m, sign in cases:
        r = backward.reverse_measurement(m, origin)
        np.testing.assert_allclose(r.time_s, origin - times[::-1])
        np.testing.assert_allclose(r.values, sign * m.values[::-1])
        back = backward.reverse_measurement(r, origin)
        np.testing.assert_allclose(back.time_s, m.time_s)
        np.testing.assert_allclose(back.values, m.values)
    odd = Measurement(times, vel, np.ones((3, 3)))
    odd.name = "something_new"
    with pytest.raises(InsprocError, match="no time-reversal rule"):
        backward.reverse_measurement(odd, origin)

    layout = em.StateLayout(aux=[em.AuxState("gnss_delay", 0.1, np.inf, 0.0, "s"),
                                 em.AuxState("baro_bias", 1.0, 100.0, 0.01, "m")])
    P0 = np.cov(rng.normal(size=(layout.size, 200)))
    init = InitialState(12.0, lla[0], vel[0], np.array([1.0, 0, 0, 0]), P0,
                        imu_corr=np.arange(12.0), aux=np.array([0.05, 3.0]))
    r = backward.reverse_initial_state(init, layout, origin)
    np.testing.assert_allclose(r.vel_ned, -vel[0])
    np.testing.assert_allclose(r.imu_corr[3:6], -init.imu_corr[3:6])
    np.testing.assert_allclose(r.imu_corr[0:3], init.imu_corr[0:3])
    np.testing.assert_allclose(r.aux, [-0.05, 3.0])
    # velocity and gyro bias decorrelate with sign: cov(v, b_a) flips, cov(v, b_g) does not
    assert r.P0[3, 9] == pytest.approx(-P0[3, 9])
    assert r.P0[3, 12] == pytest.approx(P0[3, 12])
    rr = backward.reverse_initial_state(r, layout, origin)
    np.testing.assert_allclose(rr.P0, P0)
    assert rr.time_s == pytest.approx(init.time_s)


def test_reversed_strapdown_returns_to_the_start_only_with_the_earth_spinning_backwards():
    traj = sim.racetrack(60.0, wait_s=2.0, speed=12.0)
    log = sim.simulate(traj, None, imu_rate_hz=200.0, gnss_rate_hz=None)
    t, dt, dth, dv = imu_increments(log.imu)
    tr = log.truth
    nav0 = strapdown.make_nav_state(tr.lla[0], tr.vel_ned[0], sc.quat_of(tr.euler[0]))
    # start at the first sample: its increment ends there, so integrate from the next one
    fwd = strapdown.integrate(nav0, dth[1:], dv[1:], dt[1:])
    end = fwd[-1].copy()
    drift = np.linalg.norm(earth.lla_difference_ned(end[None, :3], tr.lla[-1:]))
    assert drift < 1.0  # a perfect IMU: the forward mechanization itself is good
    rev = backward.reverse_imu(t[1:], dt[1:], dth[1:], dv[1:], 100.0)
    start_rev = end.copy()
    start_rev[3:6] *= -1.0
    results = {}
    for name, rate in (("reversed earth", -earth.OMEGA_IE), ("same earth", earth.OMEGA_IE)):
        back = strapdown.integrate(start_rev, rev[2], rev[3], rev[1], True, rate)[-1]
        pos = float(np.linalg.norm(earth.lla_difference_ned(back[None, :3], nav0[None, :3])))
        vel = float(np.linalg.norm(-back[3:6] - nav0[3:6]))
        dq = back[6:10] * np.array([1, -1, -1, -1])  # conj, then product's vector part
        q0 = nav0[6:10]
        att = 2.0 * np.linalg.norm(q0[0] * dq[1:] + dq[0] * q0[1:] + np.cross(dq[1:], q0[1:]))
        results[name] = (pos, vel, att)
    pos, vel, att = results["reversed earth"]
    assert pos < 0.01 and vel < 1e-3 and att < 1e-6, results
    # the same Earth rate does not undo the motion: the test can tell
    assert results["same earth"][0] > 20 * max(pos, 1e-4), results


# --- the whole log of a drive aligned on its final rest ----------------------------------------

@pytest.fixture(scope="module")
def runs():
    log = sc.drive()
    cfg = sc.config()
    t_end = float(log.imu.time_s[-1])
    end_win = (t_end - sc.END_REST_S + 2.0, t_end - 1.0)
    yaw_sigma = np.radians(1.0)
    at_end = solve(log, cfg, SolveOptions(align_window=end_win,
                                          initial_yaw=sc.yaw_at(log, end_win[0]),
                                          initial_yaw_sigma=yaw_sigma))
    # the reference: forward from the true state at the first GNSS fix
    t0 = float(log.gnss.time_s[0])
    at_start = solve(log, cfg, SolveOptions(alignment=sc.true_alignment(log, t0)))
    end_only = solve(log, cfg, SolveOptions(align_window=end_win,
                                            initial_yaw=sc.yaw_at(log, end_win[0]),
                                            initial_yaw_sigma=yaw_sigma, whole_log=False))
    return log, at_end, at_start, end_only


def test_end_aligned_drive_covers_the_whole_span(runs):
    log, at_end, _, end_only = runs
    cov = at_end.stats["coverage"]
    assert cov["fraction_covered"] >= 0.99
    assert "backward" in cov and cov["alignment_time_s"] > 100.0
    assert cov["backward"]["span_s"][0] == pytest.approx(cov["imu_gnss_span_s"][0], abs=0.1)
    assert cov["alignment_check"]["agrees"], cov["alignment_check"]
    # the alignment heading was applied again at its epoch; its one update is in the check,
    # not among the measurement records diagnose tests
    assert cov["alignment_check"]["heading_accepted"]
    assert backward.AlignmentHeading.name not in at_end.innovations
    assert backward.AlignmentHeading.name not in at_end.stats["updates"]
    for sol in (at_end.forward, at_end.smoothed):
        assert sol.time_s[0] < cov["imu_gnss_span_s"][0] + 0.2
        assert sol.time_s[-1] > cov["imu_gnss_span_s"][1] - 0.2
    # without the backward pass only the final rest is covered
    assert end_only.stats["coverage"]["fraction_covered"] < 0.3


def test_backward_processed_first_half_matches_the_truth_and_a_start_aligned_run(runs):
    log, at_end, at_start, _ = runs
    mid = 0.5 * (log.imu.time_s[0] + log.imu.time_s[-1])
    out = {}
    for name, res in (("end", at_end), ("start", at_start)):
        sol = res.smoothed
        first = sol.time_s < mid
        e_pos, e_vel, e_att = sc.errors(log, sol, first)
        out[name] = (sc.rms(e_pos), sc.rms(e_vel), np.degrees(sc.rms(e_att[:, :2])),
                     np.degrees(sc.rms(e_att[:, 2:])))
    end, start = out["end"], out["start"]
    # absolute (position m, velocity m/s, level and yaw deg): what 1 m GNSS and an
    # industrial IMU give
    assert end[0] < 0.5 and end[1] < 0.05 and end[2] < 0.1 and end[3] < 0.5, out
    # against the run started from the true state (factor 1.5, with floors for the small
    # numbers)
    for e, s, floor in zip(end, start, (0.3, 0.02, 0.03, 0.1)):
        assert e < 1.5 * max(s, floor), out


def _inside_two_sigma(log, sol):
    e_pos, e_vel, e_att = sc.errors(log, sol)
    return np.concatenate([np.mean(np.abs(e_pos) < 2 * sol.pos_sigma_ned, axis=0),
                           np.mean(np.abs(e_vel) < 2 * sol.vel_sigma_ned, axis=0),
                           np.mean(np.abs(e_att) < 2 * sol.euler_sigma, axis=0)])


def test_whole_log_sigmas_are_honest(runs):
    """Share of epochs within 2 sigma, per component (position NED, velocity NED, roll, pitch,
    yaw): pooled in the band 85-99.5 %, none below 80 %, and each within 10 points of the
    run started from the true state (whose own position east/down and yaw sit at 100 %: the
    filter's sigmas there are conservative on this drive, with or without the backward pass)."""
    log, at_end, at_start, _ = runs
    joined = _inside_two_sigma(log, at_end.smoothed)
    reference = _inside_two_sigma(log, at_start.smoothed)
    assert 0.85 <= joined.mean() <= 0.995, joined
    assert np.all(joined >= 0.8), joined
    assert np.all(np.abs(joined - reference) <= 0.1), (joined, reference)


def test_a_backward_pass_that_cannot_run_leaves_the_rest_and_says_why(runs, monkeypatch):
    log, at_end, _, _ = runs
    monkeypatch.delitem(backward.VALUE_SIGN, "gnss_vel")
    t_end = float(log.imu.time_s[-1])
    res = solve(log, sc.config(), SolveOptions(
        align_window=(t_end - sc.END_REST_S + 2.0, t_end - 1.0),
        initial_yaw=sc.yaw_at(log, t_end - 5.0), initial_yaw_sigma=np.radians(1.0)))
    cov = res.stats["coverage"]
    assert cov["fraction_covered"] < 0.3 and "backward" not in cov
    assert "gnss_vel" in cov["not_covered"]
    assert any(w.startswith("no solution over") and "gnss_vel" in w for w in res.warnings)
    assert res.forward.time_s[0] == pytest.approx(at_end.stats["coverage"]["alignment_time_s"],
                                                  abs=0.1)


def test_cli_outputs_cover_the_whole_span_and_say_how(runs, tmp_path):
    from click.testing import CliRunner
    from mcap.reader import make_reader

    from insproc.cli import cli
    from insproc.writers.csv_log import write_csv_log

    log = runs[0]
    write_csv_log(log, tmp_path / "log")
    t_end = float(log.imu.time_s[-1])
    out = tmp_path / "out"
    yaw = np.degrees(sc.yaw_at(log, t_end - 5.0))
    result = CliRunner().invoke(cli, [
        "solve", str(tmp_path / "log"), "-o", str(out), "--preset", "industrial",
        "--window", f"{t_end - sc.END_REST_S + 2.0},{t_end - 1.0}", "--initial-yaw", f"{yaw}",
        "--initial-yaw-sigma", "1"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "coverage: solution 0.0-" in result.output and "backward pass" in result.output
    summary = json.loads((out / "summary.json").read_text())
    cov = summary["stats"]["coverage"]
    assert cov["fraction_covered"] > 0.99 and cov["backward"]["span_s"][0] < 0.5
    span0 = cov["imu_gnss_span_s"][0]
    for name in ("solution.csv", "solution_forward.csv"):
        t = pd.read_csv(out / name)["time_s"]
        assert t.iloc[0] < span0 + 0.2 and t.iloc[-1] > t_end - 0.2
    with open(out / "solution.mcap", "rb") as fh:
        stats = make_reader(fh).get_summary().statistics
    # whatever its time base, the MCAP spans the IMU+GNSS span
    span = cov["imu_gnss_span_s"][1] - span0
    assert (stats.message_end_time - stats.message_start_time) * 1e-9 > 0.99 * span


def test_a_log_moving_from_its_first_sample_is_covered_from_its_first_fix():
    """No rest anywhere: the heading comes from the motion some seconds in; the backward pass
    covers the seconds before, as accurately as a run started from the true state."""
    log = sc.moving()
    cfg = sc.config()
    before = solve(log, cfg, SolveOptions(whole_log=False))
    after = solve(log, cfg)
    reference = solve(log, cfg, SolveOptions(
        alignment=sc.true_alignment(log, float(log.gnss.time_s[0]))))
    t_a = after.stats["coverage"]["alignment_time_s"]
    assert after.alignment["heading_source"] == "motion" and t_a > 5.0
    assert before.stats["coverage"]["fraction_covered"] < 0.97
    assert after.stats["coverage"]["fraction_covered"] >= 0.99
    assert after.stats["coverage"]["alignment_check"]["agrees"]
    out = {}
    for name, res in (("after", after), ("reference", reference)):
        sol = res.smoothed
        e_pos, e_vel, e_att = sc.errors(log, sol, sol.time_s < t_a)
        out[name] = (sc.rms(e_pos), sc.rms(e_vel), np.degrees(sc.rms(e_att[:, :2])),
                     np.degrees(sc.rms(e_att[:, 2:])))
    for e, s, floor in zip(out["after"], out["reference"], (0.3, 0.02, 0.03, 0.1)):
        assert e < 1.5 * max(s, floor), out


def test_an_alignment_just_after_the_start_is_carried_back_by_the_imu_alone():
    """An alignment epoch within MIN_BACKWARD_S of the span's start (here a window given 0.8 s
    in; on real logs an IMU gap or a short motion before the rest) is carried back by an
    IMU-only prediction with its covariance not inflated: the solution covers the span, the
    start keeps the alignment's sigmas (grown by 0.8 s of free inertial navigation only), and
    its errors lie inside them. Before, such a start was left uncovered (VTOL: 0.24 s of 6.2 s),
    and a lower MIN_BACKWARD_S with the measurement pass inflated the start 3x."""
    from insproc.config import IMU_PRESETS, load_config

    log = sim.simulate(sim.stationary(60.0), IMU_PRESETS["industrial"], imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=1)
    true_yaw = log.truth.euler[0, 2]
    given = dict(initial_yaw=true_yaw + np.radians(2.0), initial_yaw_sigma=np.radians(5.0))
    res = solve(log, load_config(None, "industrial"),
                SolveOptions(align_window=(0.8, 50.0), **given))
    cov = res.stats["coverage"]
    assert cov["alignment_time_s"] == pytest.approx(0.8, abs=0.02)
    assert cov["fraction_covered"] > 0.998 and cov["solution_span_s"][0] < 0.05
    back = cov["backward"]
    assert back["inflation"] == 1.0 and not back["measurements"] and "prediction" in cov["method"]
    assert cov["alignment_check"]["agrees"]
    f = res.forward
    sigma0 = np.degrees(f.euler_sigma[0])
    assert sigma0[2] == pytest.approx(5.0, rel=0.01)  # the alignment's, not 3x
    level = res.alignment["sigma_roll_deg"]
    assert max(sigma0[:2]) < 1.2 * level
    err = np.angle(np.exp(1j * (f.euler[0] - log.truth.euler[0])))
    assert np.all(np.abs(err) < 3.0 * f.euler_sigma[0]), (np.degrees(err), sigma0)
