"""Noise identification (insproc.estimation.tuning): a mid-grade MEMS IMU (10 deg/h, 2 mg),
between the consumer and industrial presets, driven round a racetrack with 60 s GNSS outages.
Started from the default (consumer) preset, the identified model must do about as well as the
true model, bracket the truth, and give honest 2-sigma fractions."""

import dataclasses
import math

import numpy as np
import pytest

from insproc.config import load_config
from insproc.estimation import tuning
from insproc.pipeline import SolveOptions, solve
from insproc.solution import InnovationRecord
from tests.tuning_grid import MID_GRADE, OUTAGES, errors, simulate

TRUE = MID_GRADE


@pytest.fixture(scope="module")
def log():
    return simulate(TRUE)


@pytest.fixture(scope="module")
def runs(log):
    true_cfg = load_config(None, None)
    true_cfg.imu = dataclasses.replace(TRUE)
    return {"true": solve(log, true_cfg, SolveOptions(gnss_outages=OUTAGES)),
            "tuned": solve(log, load_config(None, None),
                           SolveOptions(gnss_outages=OUTAGES, tune=True))}


def _errors(log, sol):
    return errors(log, sol)


def _drift(result):
    return math.sqrt(np.mean([r["forward"]["horizontal_max_m"] ** 2
                              for r in result.stats["outage_drift"]]))


def _within_2_sigma(log, sol):
    return {k: np.mean(np.abs(e) < 2.0 * s, axis=0) for k, (e, s) in _errors(log, sol).items()}


def test_default_run_does_as_well_as_the_true_model(log, runs):
    true, tuned = runs["true"], runs["tuned"]
    # the consumer preset alone drifts about 3x as far (57 m against 18 m on this log)
    assert _drift(tuned) < 1.1 * _drift(true), (_drift(tuned), _drift(true))
    rms = {k: math.sqrt(np.mean(np.sum(_errors(log, r.smoothed)["pos"][0] ** 2, axis=1)))
           for k, r in runs.items()}
    assert rms["tuned"] < 1.1 * rms["true"], rms


def test_self_test_takes_the_identified_model_when_it_predicts_better(runs):
    st = runs["tuned"].stats["noise_model"]["self_test"]
    assert st["accepted"], st["verdict"]
    assert st["scores"]["identified"]["drift_m"] < st["scores"]["preset"]["drift_m"]


def test_identified_parameters_bracket_the_truth(runs):
    p = runs["tuned"].stats["noise_model"]["parameters"]
    # the receiver's sigmas are the simulation's: scale 1
    for name in ("gnss_pos_sigma_scale", "gnss_vel_sigma_scale"):
        assert 0.8 < p[name]["value"] < 1.25, (name, p[name])
    # the search started from the grade its rest-period white noise shows (tuning.grade_prior:
    # 0.3 deg/sqrt(h) lies between the consumer and industrial presets, so about 60 deg/h and
    # 11 mg): this IMU's biases are 6x and 5x better than its white noise suggests, so the data
    # has to move them there
    assert 40.0 < p["gyro_bias_sigma_deg_h"]["start"] < 90.0, p["gyro_bias_sigma_deg_h"]
    assert p["gyro_bias_sigma_deg_h"]["source_of_start"] == "grade of the white noise"
    truth = {"gyro_bias_sigma_deg_h": 10.0, "accel_bias_sigma_mg": 2.0,
             "gyro_arw_deg_sqrt_h": 0.3, "accel_vrw_m_s_sqrt_h": 0.05}
    # stated factors: the bias correlation times are the grade prior's (about 420/720 s
    # against the true 600/1200 s), so the sigma that matches the bias's driving noise is about
    # 0.8x the truth (0.7x with the consumer preset's 300/600 s, before the grade prior);
    # the accelerometer's white noise is weakly identified on this drive (GNSS at 2.5 Hz in the
    # quick passes hides it): found 0.041 on the branch that built this, 0.024 after the merge
    # with the rebuilt estimator and the new rest detection, so its factor is the loosest
    factor = {"gyro_bias_sigma_deg_h": 3.0, "accel_bias_sigma_mg": 1.6,
              "gyro_arw_deg_sqrt_h": 2.0, "accel_vrw_m_s_sqrt_h": 2.5}
    for name, value in truth.items():
        got = p[name]["value"]
        assert value / factor[name] < got < value * factor[name], (name, p[name])
    assert p["gyro_bias_sigma_deg_h"]["identified"] and p["accel_bias_sigma_mg"]["identified"]
    nm = runs["tuned"].stats["noise_model"]
    assert nm["loglik_final"] > nm["loglik_start"] + 50.0
    assert nm["evaluations"] <= load_config(None, None).tuning.max_evaluations


def test_two_sigma_fractions_are_honest(log, runs):
    for label in ("forward", "smoothed"):
        sol = getattr(runs["tuned"], label)
        frac = _within_2_sigma(log, sol)
        for kind, f in frac.items():
            for axis, value in enumerate(f):
                if kind == "att" and (label, axis) in FILTER_BOUND:
                    continue  # see below
                assert 0.85 <= value <= 0.995, (label, kind, axis, frac)
    # the forward yaw sigma is about twice its error even with the true noise model (100 %
    # inside 2 sigma), and the smoothed pitch is 99.6 % inside with the true model: that is
    # not the tuning, the identified model matches the true one there
    for label, axis in FILTER_BOUND:
        f_true = _within_2_sigma(log, getattr(runs["true"], label))["att"][axis]
        f_tuned = _within_2_sigma(log, getattr(runs["tuned"], label))["att"][axis]
        assert f_tuned == pytest.approx(f_true, abs=0.03), (label, axis)


#: attitude components whose 2-sigma fraction is above 99.5 % with the true model too (the
#: smoothed yaw: 100 % with the true model; the tuned run reached it once it started from an
#: alignment redone with the identified model instead of the preset's)
FILTER_BOUND = (("forward", 2), ("smoothed", 1), ("smoothed", 2))


def test_navigation_grade_starts_from_an_alignment_with_the_identified_model():
    # aligned with the default (consumer) preset, a navigation-grade IMU was levelled in motion
    # to 0.18 deg with the horizontal Earth rate taken as gyro bias; the filter, given the
    # identified small process noise, held roll and pitch 9 arcsec off at a 2 arcsec sigma
    # (26-34 % of the smoothed epochs inside 2 sigma); redone with the identified model the
    # alignment gyrocompasses at rest and the fractions are those of the true model (94-98 %)
    from tests.tuning_grid import GRADES

    nav_log = simulate(GRADES["navigation"])
    tuned = solve(nav_log, load_config(None, None), SolveOptions(gnss_outages=OUTAGES, tune=True))
    for label in ("forward", "smoothed"):
        frac = _within_2_sigma(nav_log, getattr(tuned, label))["att"]
        assert np.all(frac[:2] >= 0.85), (label, frac)
    assert tuned.alignment["stationary"], tuned.alignment


def test_loglik_penalizes_a_model_that_rejects_what_it_cannot_explain():
    rng = np.random.default_rng(0)
    nu = rng.normal(0.0, 1.0, (500, 1))

    def record(sigma):
        nis = (nu[:, 0] / sigma) ** 2
        return {"x": InnovationRecord("x", ["x"], "m", np.arange(500.0), nu,
                                      np.full((500, 1, 1), sigma ** 2), nis, nis < 15.1)}

    # (scored=None: every record counts, whatever its name; solve scores the GNSS ones)
    ll = {s: tuning.innovation_loglik(record(s), 0.9999, scored=None)[0]
          for s in (0.01, 0.3, 1.0, 3.0)}
    # too small an S rejects almost everything and must still lose
    assert ll[1.0] > ll[0.3] > ll[0.01] and ll[1.0] > ll[3.0]
    assert tuning.innovation_loglik(record(0.01), 0.9999, scored=None)[2] > 450


def test_values_set_in_the_config_file_stay_fixed(log, tmp_path):
    path = tmp_path / "fixed.toml"
    path.write_text("[imu]\ngyro_arw_deg_sqrt_h = 0.3\n[gnss]\npos_sigma_scale = 1.0\n")
    cfg = load_config(path, None)
    cfg.tuning.max_evaluations = 6
    cfg.tuning.window_s = 200.0
    result = solve(log, cfg, SolveOptions(tune=True))
    nm = result.stats["noise_model"]
    assert "gyro_arw_deg_sqrt_h" not in nm["parameters"]
    assert nm["fixed"]["gyro_arw_deg_sqrt_h"] == pytest.approx(0.3)
    assert "gnss_pos_sigma_scale" in nm["fixed"]
    assert nm["evaluations"] <= 6
    assert nm["pass"]["imu_rate_hz"] == pytest.approx(50.0)


def test_tune_off_leaves_the_configured_model(runs):
    # SolveOptions.tune defaults to off in the library (the CLI's --tune defaults to on)
    assert "noise_model" not in runs["true"].stats


def test_diagnose_reports_the_identified_model(runs):
    from insproc.diagnostics import diagnose

    d = diagnose(runs["tuned"])
    checks = {c["name"]: c for c in d["checks"] if c["section"] == "noise model"}
    assert checks["identification"]["verdict"] == "pass"
    assert "gyro_bias_sigma_deg_h" in checks["identification"]["detail"]
    # the simulated IMU is isotropic: no anisotropy warning
    assert checks["gyro noise per axis at rest"]["verdict"] == "pass"
    assert diagnose(runs["true"])["noise_model"] is None
