"""Installation self-calibration (issue 11): the IMU mounting on the vehicle (a simulated car
with the IMU turned 8 deg in yaw and -6 deg in pitch), backing off vehicle constraints that
GNSS contradicts, and the magnetometer's hard iron fitted from the log."""

import dataclasses
import datetime as dt

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from insproc import sim
from insproc.config import IMU_PRESETS, load_config, parse_mounting
from insproc.errors import InsprocError
from insproc.estimation import mag_calibration as mc
from insproc.estimation.align import magnetic_model
from insproc.log import MagData
from insproc.nav import attitude, earth
from insproc.nav.attitude import rotation_from_euler, wrap_angle
from insproc.pipeline import SolveOptions, solve

DEG = np.pi / 180.0
MOUNT = np.array([0.0, -6.0, 8.0]) * DEG  #: roll, pitch, yaw of the IMU in the vehicle frame
OUTAGE = (150.0, 30.0)


def mounted(log, rpy):
    """The simulated log as an IMU mounted at ``rpy`` on the vehicle would have logged it:
    ``v_vehicle = C(rpy) v_imu``, so the IMU senses ``C^T`` times the vehicle-frame values
    (the truth stays the vehicle's)."""
    c = rotation_from_euler(np.asarray(rpy)).as_matrix()
    imu = dataclasses.replace(log.imu, gyro=log.imu.gyro @ c, accel=log.imu.accel @ c)
    return dataclasses.replace(log, imu=imu)


@pytest.fixture(scope="module")
def car_log():
    traj = sim.racetrack(300.0, wait_s=20.0)
    log = sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0, gnss_rate_hz=5.0,
                       seed=4)
    return mounted(log, MOUNT)


def _run(log, mounting, vehicle="car"):
    cfg = load_config(None, "consumer", vehicle)
    cfg.aiding.mounting = mounting
    result = solve(log, cfg, SolveOptions(gnss_outages=[OUTAGE]))
    best, tr = result.best, log.truth
    k = np.clip(np.searchsorted(tr.time_s, best.time_s - 1e-9), 0, len(tr) - 1)
    pos_rms = np.sqrt(np.mean(earth.lla_difference_ned(best.lla, tr.lla[k])[:, :2] ** 2))
    att = (rotation_from_euler(tr.euler[k]).inv() * rotation_from_euler(best.euler)).magnitude()
    drift = result.stats["outage_drift"][0]["forward"]["horizontal_max_m"]
    return result, {"drift": drift, "pos_rms": pos_rms, "att_rms": np.sqrt(np.mean(att**2))}


def test_mounting_is_recovered_and_the_default_run_matches_the_given_mounting(car_log):
    auto, got = _run(car_log, "auto")
    given, want = _run(car_log, tuple(MOUNT))
    _, off = _run(car_log, "off")
    rep = auto.stats["mounting"]
    for axis, true in (("pitch", -6.0), ("yaw", 8.0)):
        row = rep["axes"][axis]
        assert row["verdict"] == "observable"
        assert abs(row["value_deg"] - true) < max(row["sigma_deg"], 0.5), (axis, row)
    # roll: only the road's mean roll shows it (weakly observable at best); zero here, within
    # what a road explains, so not applied
    roll = rep["axes"]["roll"]
    assert roll["verdict"] == "weakly observable" and not roll["applied"]
    assert abs(roll["value_deg"]) < roll["sigma_deg"]
    assert rep["applied_deg"][0] == 0.0
    # the installation report has the mounting, lever arm and latency, with what was applied
    inst = {r["name"]: r for r in auto.stats["installation"]["rows"]}
    assert inst["mounting yaw"]["applied"] and inst["mounting yaw"]["verdict"] == "observable"
    assert not inst["mounting roll"]["applied"]
    assert inst["lever arm x"]["verdict"] == "not estimated"
    assert inst["GNSS latency"]["verdict"] == "not estimated"
    assert inst["mounting yaw"]["value"] == pytest.approx(rep["axes"]["yaw"]["value_deg"])
    # ... in the summary and in diagnose (checks in the observability section, and the table)
    from pathlib import Path

    from insproc.cli import format_solve_summary
    from insproc.diagnostics import diagnose, format_diagnosis

    summary = format_solve_summary(auto, Path("out"), [], 1.0)
    assert "installation (value +/- 1-sigma" in summary
    assert "mounting yaw: +7.9" in summary or "mounting yaw: +8.0" in summary, summary
    d = diagnose(auto)
    checks = {c["name"]: c for c in d["checks"] if c["section"] == "observability"}
    assert checks["mounting yaw"]["verdict"] == "pass" and checks["mounting roll"]["verdict"] \
        == "pass" and checks["mounting yaw"]["unit"] == "deg 1-sigma"
    assert "installation: value +/- 1-sigma" in format_diagnosis(d)
    assert any("mounted +8.0" in w for w in auto.warnings), auto.warnings
    assert given.stats["mounting"]["source"] == "given"
    # the default run is within 10 % of the run given the mounting (the check)
    for key in ("drift", "pos_rms", "att_rms"):
        assert got[key] <= 1.1 * want[key] + 0.02, (key, got, want)
    # and without any mounting the constraint is wrong: much worse, or backed off
    assert off["drift"] > 3 * want["drift"], (off, want)
    assert "constraint_backoff" not in auto.stats and "constraint_backoff" not in given.stats


def test_a_large_mounting_roll_is_applied_with_the_yaw_and_pitch_that_go_with_it():
    """A 5 deg roll on top of the crooked yaw/pitch: larger than a road's roll explains, so it
    is applied, and the yaw and pitch are those of the (roll, pitch, yaw) triple, so the
    solution's attitude is the vehicle's as with the mounting given."""
    rpy = np.array([5.0, -6.0, 8.0]) * DEG
    traj = sim.racetrack(300.0, wait_s=20.0)
    log = mounted(sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0,
                               gnss_rate_hz=5.0, seed=4), rpy)
    auto, got = _run(log, "auto")
    _, want = _run(log, tuple(rpy))
    rep = auto.stats["mounting"]
    for axis, true in (("roll", 5.0), ("pitch", -6.0), ("yaw", 8.0)):
        row = rep["axes"][axis]
        assert abs(row["value_deg"] - true) < max(row["sigma_deg"], 0.5), (axis, row)
    assert rep["axes"]["roll"]["applied"] and rep["applied_deg"][0] == pytest.approx(
        rep["axes"]["roll"]["value_deg"])
    assert any("in roll" in w for w in auto.warnings), auto.warnings
    # unapplied, the 5 deg would be in the attitude error; applied, it is as given
    for key in ("drift", "pos_rms", "att_rms"):
        assert got[key] <= 1.1 * want[key] + 0.02 * (key != "att_rms"), (key, got, want)
    assert got["att_rms"] < 1.0 * DEG


def test_a_constraint_gnss_contradicts_is_backed_off_and_said(car_log):
    """NHC at the wrong angle (mounting switched off on the crooked IMU): the check sees it
    and backs the constraint off; the result is then no worse than without NHC at all."""
    import insproc.estimation.constraint_check as cc

    backed, with_backoff = _run(car_log, "off")
    steps = backed.stats["constraint_backoff"]
    assert steps and steps[0]["step"] == "inflate"
    assert any("disagree with GNSS" in w for w in backed.warnings)
    _, plain = _run(car_log, "off", vehicle="generic")
    assert with_backoff["drift"] < 1.2 * plain["drift"], (with_backoff, plain)
    assert with_backoff["pos_rms"] < 1.2 * plain["pos_rms"], (with_backoff, plain)
    # the same run with the check disabled is pulled off by the wrong constraint
    cfg = load_config(None, "consumer", "car")
    cfg.aiding.mounting = "off"
    cfg.aiding.nhc_sigma_m_s = cfg.aiding.nhc_sigma_m_s * cc.INFLATION ** 0.5
    saved = cc.contradiction
    try:
        cc.contradiction = lambda *a, **k: None
        blind = solve(car_log, cfg, SolveOptions(gnss_outages=[OUTAGE]))
    finally:
        cc.contradiction = saved
    assert blind.stats["outage_drift"][0]["forward"]["horizontal_max_m"] \
        > 1.5 * with_backoff["drift"]


def test_an_alignment_file_is_turned_into_the_vehicle_frame():
    """``solve --align FILE`` with a file written on the IMU frame: once the mounting is
    applied the start attitude must be the vehicle's, and the biases in vehicle axes."""
    from insproc.estimation.align import Alignment
    from insproc.estimation.mounting import turn_alignment

    vehicle = np.array([2.0, -1.0, 130.0]) * DEG
    c = rotation_from_euler(MOUNT)  # v_vehicle = C v_imu
    imu_att = rotation_from_euler(vehicle) * c
    bias = np.array([0.01, -0.02, 0.03])
    al = Alignment(time_s=0.0, euler=np.asarray(attitude.euler_from_rotation(imu_att)),
                   euler_sigma=np.full(3, 0.01), heading_source="given",
                   stationary_periods=[], window=None, gyro_bias=c.inv().apply(bias),
                   accel_bias=np.zeros(3), gyro_bias_sigma=np.zeros(3),
                   accel_bias_sigma=np.zeros(3), gyro_arw_rad_sqrt_s=None,
                   accel_vrw_m_s_sqrt_s=None, stationary=True, vel_ned=np.zeros(3))
    turned = turn_alignment(al, MOUNT)
    assert np.allclose(turned.euler, vehicle, atol=1e-9)
    assert np.allclose(turned.gyro_bias, bias, atol=1e-12)


def test_mounting_option_parsing():
    assert parse_mounting("auto") == "auto" and parse_mounting("OFF") == "off"
    assert parse_mounting("0,-6,8") == pytest.approx((0.0, -6 * DEG, 8 * DEG))
    assert parse_mounting([1, 2, 3]) == pytest.approx((DEG, 2 * DEG, 3 * DEG))
    for bad in ("8,6", "a,b,c", "1,2,nan"):
        with pytest.raises(InsprocError, match="roll,pitch,yaw"):
            parse_mounting(bad)


# ---------------------------------------------------------------- magnetometer

FIELD = np.array([21e-6, 0.8e-6, 43e-6])  #: NED, tesla (central Europe)


def test_hard_and_soft_iron_are_recovered_from_all_round_samples():
    rng = np.random.default_rng(1)
    rot = Rotation.random(3000, random_state=2)
    hard = np.array([25e-6, -30e-6, 12e-6])
    k = np.array([1.04, 0.97, 1.0 / (1.04 * 0.97)])
    m = rot.inv().apply(FIELD) / k + hard + rng.normal(0.0, 0.3e-6, (3000, 3))
    rep = mc.calibrate(m, float(np.linalg.norm(FIELD)))
    assert rep["accepted"] and rep["soft_iron"]
    err = np.asarray(rep["offsets_uT"]) - hard * 1e6
    assert np.all(np.abs(err) < 4 * np.asarray(rep["offsets_sigma_uT"]) + 0.02), (err, rep)
    assert np.all(np.abs(np.asarray(rep["scale"]) - k) < 4 * np.asarray(rep["scale_sigma"])
                  + 1e-3)
    assert rep["strength_uT"] == pytest.approx(np.linalg.norm(FIELD) * 1e6, rel=0.01)
    fixed = mc.apply_calibration(MagData(np.arange(3000.0), m), rep)
    assert np.std(np.linalg.norm(fixed.field_t, axis=1)) < 0.5e-6


def test_yaw_only_motion_is_refused_with_a_message():
    rng = np.random.default_rng(3)
    rot = Rotation.from_euler("z", np.linspace(0, 6 * np.pi, 3000)[:, None])
    m = rot.inv().apply(FIELD) + [25e-6, -30e-6, 12e-6] + rng.normal(0, 0.3e-6, (3000, 3))
    rep = mc.calibrate(m, float(np.linalg.norm(FIELD)))
    assert not rep["accepted"]
    assert "orientations" in rep["note"] and "pitch and roll" in rep["note"]
    # a field strength far from the model's (wrong units, a disturbed site) is refused too
    rot = Rotation.random(2000, random_state=5)
    rep = mc.calibrate(1.5 * rot.inv().apply(FIELD), float(np.linalg.norm(FIELD)))
    assert not rep["accepted"] and "World Magnetic Model" in rep["note"]


def _dance():
    """At rest 30 s, then full yaw turns at +-45 deg of roll and of pitch, then 240 s still
    (a hovering drone turned through a compass-calibration dance)."""
    b = sim.CourseBuilder(sim.DEFAULT_LLA, yaw_offset=60 * DEG)
    b.wait(30.0)
    yaw = 60 * DEG
    for roll, pitch in ((45, 0), (0, 45), (-45, 0), (0, -45)):
        yaw += 2 * np.pi
        b.set_attitude("roll", roll * DEG, 3).set_attitude("pitch", pitch * DEG, 3)
        b.set_attitude("yaw_offset", yaw, 20)
    b.set_attitude("roll", 0.0, 3).set_attitude("pitch", 0.0, 3).wait(240.0)
    return b.build(name="mag-dance")


def test_uncalibrated_magnetometer_is_calibrated_and_holds_the_heading():
    traj = _dance()
    log = sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0, gnss_rate_hz=5.0,
                       seed=3)
    when = dt.datetime(2026, 6, 1, tzinfo=dt.timezone.utc)
    log.metadata["start_utc"] = when
    field, _, _, _ = magnetic_model(log.gnss.lla[0], when)
    mag = sim.simulate_mag(sim.Kinematics(traj), 10.0, np.random.default_rng(3),
                           field_ned_t=field)
    hard = np.array([30e-6, -22e-6, 15e-6])
    log.mag = dataclasses.replace(mag, field_t=mag.field_t + hard, calibrated=False)
    cfg = load_config(None, "consumer", "multirotor")
    cfg.filter.smooth = False
    result = solve(log, cfg, SolveOptions())
    rep = result.stats["mag_calibration"]
    assert rep["accepted"]
    assert np.all(np.abs(np.asarray(rep["offsets_uT"]) - hard * 1e6) < 0.5), rep
    assert result.stats["updates"]["mag_heading"]["used"] > 500
    fwd = result.forward
    k = np.clip(np.searchsorted(log.truth.time_s, fwd.time_s), 0, len(log.truth) - 1)
    err = np.degrees(wrap_angle(fwd.euler[:, 2] - log.truth.euler[k, 2]))
    assert np.abs(err[fwd.time_s > 150.0]).max() < 2.0
    # with the calibration off the magnetometer is switched off, as before
    cfg.aiding.mag_calibration = "off"
    off = solve(log, cfg, SolveOptions())
    assert "mag_heading" not in off.stats["updates"]
    assert any("offsets not known to be applied" in w for w in off.warnings)


HARD_IRON = np.array([30e-6, -22e-6, 15e-6])  #: tesla, IMU frame


@pytest.fixture(scope="module")
def car_with_mag(car_log):
    """The crooked-IMU car driving loops, with a magnetometer on the IMU carrying hard iron
    and offsets not applied."""
    when = dt.datetime(2026, 6, 1, tzinfo=dt.timezone.utc)
    log = dataclasses.replace(car_log, metadata={**car_log.metadata, "start_utc": when})
    field, _, _, _ = magnetic_model(log.gnss.lla[0], when)
    traj = sim.racetrack(300.0, wait_s=20.0)
    mag = sim.simulate_mag(sim.Kinematics(traj), 10.0, np.random.default_rng(7),
                           field_ned_t=field)
    c = rotation_from_euler(MOUNT).as_matrix()
    log.mag = dataclasses.replace(mag, field_t=mag.field_t @ c + HARD_IRON, calibrated=False)
    return log, field


def test_a_car_gets_a_horizontal_only_magnetometer_calibration(car_with_mag):
    """Loops at a constant tilt (the IMU pitched -6 deg on a level road): the full fit is
    refused, the levelled circle fit finds the horizontal hard iron; the vertical is left."""
    log, field = car_with_mag
    warnings = []
    full = mc.calibrate(log.mag.field_t, float(np.linalg.norm(field)))
    assert not full["accepted"] and "orientations" in full["note"]
    level, how = mc.levelling_rotation(log.imu, log.mag.field_t)
    assert how == "magnetometer plane"
    assert np.degrees(attitude.euler_from_rotation(level)[:2]) == pytest.approx([0.0, -6.0],
                                                                                abs=0.1)
    # the accelerometer alone is tilted by the steady sideways acceleration of the loops
    by_accel, how = mc.levelling_rotation(log.imu)
    assert how == "accelerometer" and (level.inv() * by_accel).magnitude() < 5.0 * DEG
    rep, cal = mc.calibrate_log(log, warnings, ground_vehicle=True)
    assert rep["accepted"] and rep["horizontal_only"], rep
    true_level = level.apply(HARD_IRON) * 1e6
    got = np.asarray(rep["offsets_level_uT"])
    assert np.all(np.abs(got - true_level[:2]) < 0.5), (got, true_level)
    assert rep["vertical_offset_uT"] == pytest.approx(true_level[2], abs=1.0)
    assert rep["heading_gap_deg"] < 30.0
    assert any("horizontal-only" in w for w in warnings)
    # the calibrated field levelled: a circle around zero of the model's horizontal radius
    h = level.apply(cal.field_t)[:, :2]
    centre, radius = mc.sphere_fit(h)
    assert np.abs(centre).max() < 0.5e-6 and np.std(np.linalg.norm(h, axis=1)) < 1.0e-6
    assert radius == pytest.approx(np.hypot(field[0], field[1]), rel=0.02)
    # not for aircraft (their tilt varies), and not with half a turn
    assert mc.calibrate_log(log, [], ground_vehicle=False)[1] is None
    k = np.clip(np.searchsorted(log.truth.time_s, log.mag.time_s), 0, len(log.truth) - 1)
    yaw = np.mod(log.truth.euler[k, 2], 2 * np.pi)
    part = yaw < 150.0 * DEG  # headings over 150 deg only
    rep = mc.calibrate_horizontal(log.mag.field_t[part], level, field)
    assert not rep["accepted"] and "gap" in rep["note"], rep
    # a field far from the model's horizontal (wrong units, a disturbed site) is refused
    rep = mc.calibrate_horizontal(log.mag.field_t * 1.4, level, field)
    assert not rep["accepted"] and "World Magnetic Model" in rep["note"], rep


def test_the_calibrated_car_magnetometer_aids_the_heading(car_with_mag):
    log, _ = car_with_mag
    cfg = load_config(None, "consumer", "car")
    cfg.aiding.mag_heading = True
    cfg.filter.smooth = False
    result = solve(log, cfg, SolveOptions())
    rep = result.stats["mag_calibration"]
    assert rep["accepted"] and rep["horizontal_only"]
    # most of the 2 Hz heading updates of the 300 s are used (the vertical offset left in
    # moves the dip by ~7 deg: some samples fail the 10 deg dip test)
    assert result.stats["updates"]["mag_heading"]["used"] > 0.6 * 2.0 * 300.0
    fwd = result.forward
    k = np.clip(np.searchsorted(log.truth.time_s, fwd.time_s), 0, len(log.truth) - 1)
    err = np.degrees(wrap_angle(fwd.euler[:, 2] - log.truth.euler[k, 2]))
    assert np.abs(err[fwd.time_s > 60.0]).max() < 2.0


# ---------------------------------------------------------------- a walker

def _walker_with_stops(duration_s=170.0):
    """A walker who stands 20 s, then walks street blocks (25 s straight, a corner, 10 s) and
    stands 12 s at each crossing: the gait fades out while standing, so ZUPT has rests."""
    b = sim.CourseBuilder(sim.DEFAULT_LLA, course0=15 * DEG)
    b.wait(20.0)
    still = [(-100.0, 20.0)]
    k = 0
    while b.t < duration_s:
        b.accelerate(1.3, 1.0).straight(25.0)
        b.turn((1.0 if k % 3 != 1 else -1.0) * np.pi / 2, 0.6, 1.0).straight(10.0)
        b.accelerate(0.0, 1.0)
        still.append((b.t, b.t + 12.0))
        b.wait(12.0)
        k += 1
    base = b.build(duration_s, name="walk")
    return sim.GaitTrajectory(lla0=base.lla0, t_start=base.t_start, t_end=base.t_end,
                              name="walker-stops", base=base, still=tuple(still))


def _walk(log, mounting):
    cfg = load_config(None, "consumer", "pedestrian")
    cfg.aiding.mounting = mounting
    result = solve(log, cfg, SolveOptions(gnss_outages=[(100.0, 30.0)]))
    best, tr = result.best, log.truth
    k = np.clip(np.searchsorted(tr.time_s, best.time_s - 1e-9), 0, len(tr) - 1)
    att = (rotation_from_euler(tr.euler[k]).inv() * rotation_from_euler(best.euler)).magnitude()
    return result, {"drift": result.stats["outage_drift"][0]["forward"]["horizontal_max_m"],
                    "pos_rms": np.sqrt(np.mean(earth.lla_difference_ned(
                        best.lla, tr.lla[k])[:, :2] ** 2)),
                    "att_rms": np.sqrt(np.mean(att**2))}


def test_a_walker_with_zupt_and_a_crooked_mount_matches_the_mounting_given():
    """A body-worn IMU turned 8 deg in yaw and -6 deg in pitch on a walker (gait: bounce,
    sway, rocking) with ZUPT at the crossings: the mounting comes from the gait-averaged
    velocity direction, and the run is within 10 % of the one given the mounting."""
    traj = _walker_with_stops()
    log = mounted(sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0,
                               gnss_rate_hz=5.0, seed=5), MOUNT)
    log.mag = None
    auto, got = _walk(log, "auto")
    given, want = _walk(log, tuple(MOUNT))
    assert auto.stats["updates"]["zupt"]["used"] > 50
    rep = auto.stats["mounting"]
    assert rep["averaged_s"] > 0
    for axis, true in (("pitch", -6.0), ("yaw", 8.0)):
        row = rep["axes"][axis]
        assert row["verdict"] != "not observable"
        assert abs(row["value_deg"] - true) < 2.0 * max(row["sigma_deg"], 0.5), (axis, row)
    for key in ("drift", "pos_rms", "att_rms"):
        assert got[key] <= 1.1 * want[key] + 0.02, (key, got, want)
    # the solution's attitude is the walker's: without the mounting it carries the 10 deg
    _, off = _walk(log, "off")
    assert off["att_rms"] > 3 * got["att_rms"], (off, got)
