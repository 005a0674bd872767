"""Scale-factor sigma identification (insproc.estimation.scale_factor_id): tried only where
the motion shows the scale factors, kept only through the likelihood-ratio test. A car on a
racetrack (four 180-degree turns to the right every lap, a mid-grade IMU) with a 3000 ppm
error on its yaw gyro: the identified sigma brackets 3000 ppm and heading and outage drift get
better than without; the same car without the error does not keep the states; a drive without
turns does not try them."""

import dataclasses
import math

import numpy as np
import pytest

from insproc import sim
from insproc.config import load_config
from insproc.diagnostics import noise_model
from insproc.estimation import scale_factor_id
from insproc.estimation.tuning import format_report
from insproc.pipeline import SolveOptions, solve
from tests.tuning_grid import MID_GRADE, OUTAGES, errors

YAW_SCALE_ERROR = 3000e-6


def _car(trajectory, scale_error=0.0):
    log = sim.simulate(trajectory, MID_GRADE, imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=3)
    log.imu.gyro[:, 2] *= 1.0 + scale_error  # delta angles: a scale-factor error on z only
    return log


def _tuned(log, scale_factors=True):
    cfg = load_config(None, None)
    cfg.tuning = dataclasses.replace(cfg.tuning, scale_factors=scale_factors)
    return solve(log, cfg, SolveOptions(gnss_outages=OUTAGES, tune=True))


def _drift(result):
    return math.sqrt(np.mean([r["forward"]["horizontal_max_m"] ** 2
                              for r in result.stats["outage_drift"]]))


def _yaw_rms(log, sol):
    err, _ = errors(log, sol)["att"]
    return float(np.sqrt(np.mean(err[:, 2] ** 2)))


@pytest.fixture(scope="module")
def track_log():
    return _car(sim.racetrack(600.0, wait_s=30.0), YAW_SCALE_ERROR)


@pytest.fixture(scope="module")
def track_runs(track_log):
    return {"with": _tuned(track_log), "without": _tuned(track_log, scale_factors=False)}


def test_yaw_gyro_scale_error_is_identified_and_bracketed(track_log, track_runs):
    res = track_runs["with"]
    nm = res.stats["noise_model"]
    sf = nm["scale_factors"]
    assert sf["tried"] and sf["kept"], sf["note"]
    assert sf["shown_by_motion"]["gyro"]["axes"] == ["z"]
    assert sf["loglik_gain"] > sf["loglik_threshold"]
    p = nm["parameters"]["gyro_scale_sigma_ppm"]
    assert p["identified"]
    lo, hi = p["range_1sigma"]
    assert lo <= YAW_SCALE_ERROR * 1e6 <= hi, p
    assert hi / lo < 10.0, p  # an uncertainty, not the whole search range
    # the filter estimates the yaw scale factor near the truth
    est = res.forward.extra["gyro_scale"][-1, 2]
    sig = res.forward.extra_sigma["gyro_scale"][-1, 2]
    assert abs(est - YAW_SCALE_ERROR) < 3.0 * sig and sig < 0.5 * YAW_SCALE_ERROR, (est, sig)
    # reported: summary lines, summary.json (plain stats), diagnose
    lines = "\n".join(format_report(nm))
    assert "gyro_scale_sigma_ppm" in lines and "scale factors" in lines
    check = [c for c in noise_model(res.stats, {})["checks"] if c["name"] == "scale factors"]
    assert check and check[0]["value"] == 1


def test_estimating_the_scale_factor_improves_heading_and_drift(track_log, track_runs):
    with_sf, without = track_runs["with"], track_runs["without"]
    assert "scale_factors" not in without.stats["noise_model"]
    assert "gyro_scale" not in without.forward.extra
    for label in ("forward", "smoothed"):
        assert _yaw_rms(track_log, getattr(with_sf, label)) < \
            0.9 * _yaw_rms(track_log, getattr(without, label)), label
    assert _drift(with_sf) < 0.95 * _drift(without)


def test_no_scale_error_keeps_the_model_without_scale_factor_states():
    res = _tuned(_car(sim.racetrack(600.0, wait_s=30.0)))
    sf = res.stats["noise_model"]["scale_factors"]
    assert sf["tried"] and not sf["kept"], sf["note"]
    assert sf["loglik_gain"] < sf["loglik_threshold"]
    assert "gyro_scale_sigma_ppm" not in res.stats["noise_model"]["parameters"]
    assert "gyro_scale" not in res.forward.extra


def test_a_drive_without_turns_does_not_try_the_scale_factors():
    # a straight longer than the log: no turn at all, the yaw gyro's error cannot show
    log = _car(sim.racetrack(300.0, wait_s=30.0, straight_m=1e5), YAW_SCALE_ERROR)
    res = solve(log, load_config(None, None), SolveOptions(tune=True))
    sf = res.stats["noise_model"]["scale_factors"]
    assert not sf["tried"] and not sf["kept"]
    assert "motion does not show" in sf["note"]
    assert max(sf["excitation"]["rotation_rad"]) < scale_factor_id.MIN_ROTATION_RAD
    assert "gyro_scale" not in res.forward.extra


def test_excitation_counts_turns_not_vibration():
    dt = np.full(6000, 0.01)  # 60 s at 100 Hz
    rng = np.random.default_rng(0)
    # strong vibration (0.5 rad/s white rate noise), no net rotation
    shaking = rng.normal(0.0, 0.5 * 0.01, (6000, 3))
    exc = scale_factor_id.excitation(dt, shaking)
    assert max(exc["rotation_rad"]) < 0.2 * scale_factor_id.MIN_ROTATION_RAD
    assert not scale_factor_id.shown_by_motion(exc)["gyro"]["shown"]
    # three full turns about z within the minute
    turning = shaking.copy()
    turning[:, 2] += 3 * 2 * math.pi / 6000
    exc = scale_factor_id.excitation(dt, turning)
    assert scale_factor_id.shown_by_motion(exc)["gyro"]["axes"] == ["z"]
    assert exc["rotation_rad"][2] == pytest.approx(6 * math.pi, rel=0.05)


def test_scale_states_are_inserted_before_the_aux_states():
    from insproc.estimation.state_index import AuxState, StateLayout

    lay = StateLayout(aux=[AuxState("baro_bias", 1.0, np.inf, 0.0, "m"),
                           AuxState("gnss_delay", 0.1, np.inf, 0.0, "s")])
    P0 = np.diag(np.arange(1.0, lay.size + 1.0))
    init = dataclasses.make_dataclass("Init", [("P0", np.ndarray)])(P0)
    imu = dataclasses.replace(MID_GRADE, gyro_scale_sigma=3e-3, accel_scale_sigma=1e-4)
    new, start, idx = scale_factor_id.with_scale_states(lay, init, imu, (16, -1, 15))
    assert new.scale_factors and new.size == lay.size + 6
    assert new.aux_index("gnss_delay") == lay.aux_index("gnss_delay") + 6
    assert idx == (22, -1, 21)
    d = np.diag(start.P0)
    assert np.array_equal(d[:15], np.diag(P0)[:15]) and np.array_equal(d[21:], [16.0, 17.0])
    assert np.allclose(d[15:18], 1e-8) and np.allclose(d[18:21], 9e-6)
