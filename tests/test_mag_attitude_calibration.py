"""Attitude-referenced magnetometer calibration (issue 11): a multirotor that hovers,
translates and turns in yaw at small tilts, with hard-iron offsets not applied, gets them
from a first GNSS-aided pass's attitude; a vehicle that never yaws much, or a hard iron that
changes during the log, is refused with a clear warning."""

import dataclasses
import datetime as dt
import types

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import mag_calibration as mc
from insproc.estimation.align import magnetic_model
from insproc.nav.attitude import wrap_angle
from insproc.pipeline import SolveOptions, solve

DEG = np.pi / 180.0
HARD_IRON = np.array([30e-6, -22e-6, 15e-6])  #: tesla, body
OUTAGES = [(45.0, 30.0), (125.0, 30.0), (205.0, 30.0)]  #: each starts while hovering
WHEN = dt.datetime(2026, 6, 1, tzinfo=dt.timezone.utc)


def _log(traj, seed=5, hard_iron=HARD_IRON):
    log = sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0, gnss_rate_hz=5.0,
                       baro_rate_hz=10.0, seed=seed)
    log.metadata["start_utc"] = WHEN
    field, *_ = magnetic_model(log.gnss.lla[0], WHEN)
    log.mag = sim.simulate_mag(sim.Kinematics(traj), 10.0, np.random.default_rng(seed),
                               field_ned_t=field, hard_iron_t=hard_iron)
    return log, field


def _truth_attitude(log, sigma_deg=(0.2, 0.2, 0.4)):
    """The true attitude as a first pass would give it (with its sigmas)."""
    tr = log.truth
    return types.SimpleNamespace(time_s=tr.time_s, euler=tr.euler,
                                 euler_sigma=np.tile(np.radians(sigma_deg), (len(tr), 1)))


def _yaw_rms(log, sol):
    k = np.clip(np.searchsorted(log.truth.time_s, sol.time_s), 0, len(log.truth) - 1)
    return float(np.sqrt(np.mean(np.degrees(wrap_angle(sol.euler[:, 2]
                                                       - log.truth.euler[k, 2])) ** 2)))


def _run(log, calibration="auto"):
    """Outage drift RMS of the forward filter (m), forward and smoothed yaw RMS (deg)."""
    cfg = load_config(None, "consumer", "multirotor")
    cfg.aiding.mag_calibration = calibration
    result = solve(log, cfg, SolveOptions(gnss_outages=OUTAGES))
    drift = [o["forward"]["horizontal_max_m"] for o in result.stats["outage_drift"]]
    return result, (float(np.sqrt(np.mean(np.square(drift)))), _yaw_rms(log, result.forward),
                    _yaw_rms(log, result.smoothed))


@pytest.fixture(scope="module")
def multirotor():
    return _log(sim.multirotor_yawing(300.0))


def test_multirotor_hard_iron_from_the_first_pass_attitude(multirotor):
    log, field = multirotor
    # the fits to the samples alone refuse it: yaw turns at small tilts, not a ground vehicle
    assert not mc.calibrate(log.mag.field_t, float(np.linalg.norm(field)))["accepted"]
    after, got = _run(log)
    rep = after.stats["mag_calibration"]
    assert rep["accepted"] and rep["attitude_referenced"], rep
    err = np.asarray(rep["offsets_uT"]) - HARD_IRON * 1e6
    # horizontal within 0.15 uT (about 0.4 deg of heading), vertical within 1.5 uT (the
    # model's down field, 0.5 uT 1-sigma, is its reference)
    assert np.all(np.abs(err[:2]) < 0.15) and abs(err[2]) < 1.5, rep
    assert rep["passes"] == 2  # refined against the pass with the first fit's calibration
    assert np.all(np.abs(err) < 5.0 * np.asarray(rep["offsets_sigma_uT"]) + 0.05), rep
    assert rep["yaw_span_deg"] > 180.0 and rep["soft_iron"] == "none", rep["soft_iron_matrix"]
    assert after.stats["updates"]["mag_heading"]["used"] > 500
    assert any("attitude-referenced fit" in w for w in after.warnings)
    line = mc.format_calibration(rep)[0]
    assert "attitude-referenced hard iron" in line and "World Magnetic Model" in line
    # against the run given the true calibration, and the run before (magnetometer off)
    true_cal = dataclasses.replace(log, mag=dataclasses.replace(
        log.mag, field_t=log.mag.field_t - HARD_IRON, calibrated=True))
    _, want = _run(true_cal)
    before, was = _run(log, "off")
    assert "mag_heading" not in before.stats["updates"]
    # measured (drift m, forward yaw deg, smoothed yaw deg): 55.5/0.64/0.20 against
    # 55.8/0.60/0.18 with the true calibration and 63.8/1.37/0.71 before
    assert got[0] <= 1.1 * want[0] and got[1] <= 1.1 * want[1], (got, want)
    assert got[2] <= 1.15 * want[2], (got, want)
    assert got[1] < 0.6 * was[1] and got[2] < 0.6 * was[2], (got, was)

def test_attitude_fit_refuses_a_vehicle_that_never_yaws_much():
    """Translating in several directions with the nose kept where it was."""
    b = sim.CourseBuilder(sim.DEFAULT_LLA, course0=40.0 * DEG)
    b.wait(15.0)
    for k in range(6):
        b.accelerate(5.0, 4.0).straight(8.0).accelerate(0.0, 4.0).wait(4.0)
        b.new_direction((np.pi / 2, -np.pi / 2, 3.0 * np.pi / 4)[k % 3], 6.0).wait(6.0)
    log, field = _log(b.build(name="no-yaw"))
    rep = mc.calibrate_from_attitude(log.mag.time_s, log.mag.field_t, _truth_attitude(log),
                                     field)
    assert not rep["accepted"] and rep["yaw_span_deg"] < 90.0
    assert "turned through only" in rep["note"] and "calibrate the compass" in rep["note"]
    # end to end: refused with the reason, and the magnetometer stays off
    result = solve(log, load_config(None, "consumer", "multirotor"), SolveOptions())
    assert not result.stats["mag_calibration"]["accepted"]
    assert "mag_heading" not in result.stats["updates"]
    assert any("refused" in w and "turned through only" in w for w in result.warnings)


def test_attitude_fit_refuses_a_time_varying_disturbance_and_wrong_scale(multirotor):
    log, field = multirotor
    att = _truth_attitude(log)
    good = mc.calibrate_from_attitude(log.mag.time_s, log.mag.field_t, att, field)
    assert good["accepted"], good
    assert np.all(np.abs(np.asarray(good["offsets_uT"]) - HARD_IRON * 1e6) < 0.2)
    # a hard iron that grows by 6 uT over the flight (a payload's current)
    t = log.mag.time_s
    ramp = np.outer((t - t[0]) / (t[-1] - t[0]), [6e-6, 0.0, 0.0])
    rep = mc.calibrate_from_attitude(t, log.mag.field_t + ramp, att, field)
    assert not rep["accepted"] and "changes during the log" in rep["note"], rep
    # a field that switches with the motors (4 uT square wave every 20 s)
    step = np.outer(np.floor((t - t[0]) / 20.0) % 2, [0.0, 4e-6, -4e-6])
    rep = mc.calibrate_from_attitude(t, log.mag.field_t + step, att, field)
    assert not rep["accepted"], rep
    # wrongly scaled (1.4x): the field does not follow the attitude
    rep = mc.calibrate_from_attitude(t, 1.4 * log.mag.field_t, att, field)
    assert not rep["accepted"], rep


def test_attitude_fit_finds_the_horizontal_soft_iron(multirotor):
    """Soft iron on top of the hard iron: its anisotropy in the body's x-y plane is what turns
    in yaw at small tilts show; fitted and applied, the calibrated field is the true one
    rotated into the body (up to the vertical, which the offset takes up)."""
    log, field = multirotor
    soft = np.array([[1.04, 0.01, 0.0], [0.01, 0.97, 0.0], [0.0, 0.0, 0.99]])
    m = (log.mag.field_t - HARD_IRON) @ soft.T + HARD_IRON
    rep = mc.calibrate_from_attitude(log.mag.time_s, m, _truth_attitude(log), field)
    assert rep["accepted"] and rep["soft_iron"] == "horizontal", rep
    e = np.asarray(rep["soft_iron_matrix"])
    assert e[0, 0] - e[1, 1] == pytest.approx(0.07, abs=0.003)
    assert e[0, 1] == pytest.approx(0.01, abs=0.002)
    err = np.asarray(rep["offsets_uT"]) - HARD_IRON * 1e6
    assert np.all(np.abs(err[:2]) < 0.1), rep
    fixed = mc.apply_calibration(dataclasses.replace(log.mag, field_t=m), rep)
    truth = log.mag.field_t - HARD_IRON
    assert np.sqrt(np.mean((fixed.field_t - truth)[:, :2] ** 2)) < 0.6e-6
    # without the soft-iron terms the same samples leave offsets and residuals off
    plain = mc.calibrate_from_attitude(log.mag.time_s, log.mag.field_t, _truth_attitude(log),
                                       field)
    assert plain["soft_iron"] == "none"


def test_a_failed_first_pass_refuses_the_calibration_not_the_run(multirotor):
    from insproc.errors import InsprocError

    log, _ = multirotor

    def failing(mag):
        raise InsprocError("no heading")
    warnings = []
    rep, cal = mc.calibrate_log_from_attitude(log, failing, warnings)
    assert cal is None and not rep["accepted"] and "first pass" in rep["note"]
    assert any("refused" in w and "no heading" in w for w in warnings)
    # the second pass failing keeps the first fit
    truth = _truth_attitude(log)

    def second_fails(mag):
        if mag is not None:
            raise InsprocError("diverged")
        return truth
    rep, cal = mc.calibrate_log_from_attitude(log, second_fails, [])
    assert rep["accepted"] and rep["passes"] == 1 and "second pass" in rep["refinement_note"]
