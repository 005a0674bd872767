"""Noise identification's priors and uncertainties: the grade prior of the bias model, the
marginal covariance from the likelihood's Hessian (trade-offs between parameters included), and
a navigation-grade drive whose gyro bias instability 600 s of GNSS cannot show: reported as not
identified with the prior's range, while the default run still matches the true model."""

import dataclasses
import math

import numpy as np
import pytest

from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import tuning
from insproc.pipeline import SolveOptions, solve
from tests.tuning_grid import GRADES, OUTAGES, metrics, simulate


def test_grade_prior_follows_the_presets_and_holds_at_their_ends():
    for name, m in IMU_PRESETS.items():
        prior = tuning.grade_prior(m)
        for attr in ("gyro_bias_sigma", "gyro_bias_tau_s", "accel_bias_sigma",
                     "accel_bias_tau_s"):
            assert prior[attr] == pytest.approx(getattr(m, attr), rel=1e-9), (name, attr)
    c, i = IMU_PRESETS["consumer"], IMU_PRESETS["industrial"]
    # between two presets in log-log: the geometric means for the geometric-mean white noise
    mid = dataclasses.replace(c, gyro_arw=math.sqrt(c.gyro_arw * i.gyro_arw),
                              accel_vrw=math.sqrt(c.accel_vrw * i.accel_vrw))
    prior = tuning.grade_prior(mid)
    assert prior["gyro_bias_sigma"] == pytest.approx(
        math.sqrt(c.gyro_bias_sigma * i.gyro_bias_sigma), rel=1e-9)
    assert prior["accel_bias_tau_s"] == pytest.approx(
        math.sqrt(c.accel_bias_tau_s * i.accel_bias_tau_s), rel=1e-9)
    # noisier than the consumer preset (the Husky's 11 deg/sqrt(h) at rest): held there
    loud = dataclasses.replace(c, gyro_arw=20.0 * c.gyro_arw, accel_vrw=5.0 * c.accel_vrw)
    assert tuning.grade_prior(loud)["gyro_bias_sigma"] == pytest.approx(c.gyro_bias_sigma)
    assert tuning.grade_prior(loud)["accel_bias_tau_s"] == pytest.approx(c.accel_bias_tau_s)


def test_a_preset_the_user_names_is_the_start_not_the_grade_prior():
    from types import SimpleNamespace

    nav = IMU_PRESETS["navigation"]
    alignment = SimpleNamespace(window=None, gyro_arw_rad_sqrt_s=nav.gyro_arw,
                                accel_vrw_m_s_sqrt_s=nav.accel_vrw)
    start, sources = tuning.starting_model(load_config(None, None), alignment)
    assert start.imu.gyro_bias_sigma == pytest.approx(nav.gyro_bias_sigma)
    assert start.imu.gyro_bias_tau_s == pytest.approx(nav.gyro_bias_tau_s)
    assert sources["gyro_bias_sigma"] == "grade of the white noise"
    named = load_config(None, "consumer")
    start, sources = tuning.starting_model(named, alignment)
    assert start.imu.gyro_bias_sigma == pytest.approx(IMU_PRESETS["consumer"].gyro_bias_sigma)
    assert start.imu.gyro_bias_tau_s == pytest.approx(IMU_PRESETS["consumer"].gyro_bias_tau_s)
    assert "grade" not in sources["gyro_bias_sigma"]


def test_marginal_covariance_counts_the_trade_off_between_parameters():
    # a quadratic log-likelihood with strongly correlated parameters 0 and 1 (the white noise
    # and the bias instability explaining the same innovations) and a flat parameter 2
    info = np.array([[40.0, -36.0, 0.0], [-36.0, 40.0, 0.0], [0.0, 0.0, 0.0]])
    peak = np.array([0.3, -0.2, 0.0])

    def loglik(x):
        d = x - peak
        return -0.5 * float(d @ info @ d)

    prior_sigma = math.log(10.0)
    cov, grad = tuning._marginal_covariance(loglik, peak.copy(), [0, 1, 2],
                                            np.array([40.0, 40.0, np.nan]), np.full(3, np.inf),
                                            prior_sigma)
    expected = np.linalg.inv(info + np.eye(3) / prior_sigma ** 2)
    assert np.allclose(cov, expected, rtol=1e-6)
    assert np.allclose(grad, 0.0, atol=1e-9)  # at the peak
    # away from it the gradient is the quadratic's, and the Newton step identify takes from
    # there (information = the covariance's inverse) lands back on the peak
    x = peak + np.array([0.2, 0.25, 0.0])
    cov, grad = tuning._marginal_covariance(loglik, x.copy(), [0, 1], np.array([40.0, 40.0]),
                                            np.full(3, np.inf), prior_sigma)
    assert np.allclose(grad, -info[:2, :2] @ (x - peak)[:2], rtol=1e-6)
    step = np.linalg.solve(info[:2, :2], grad)
    assert np.allclose(x[:2] + step, peak[:2], atol=1e-9)
    cov, _ = tuning._marginal_covariance(loglik, peak.copy(), [0, 1, 2],
                                         np.array([40.0, 40.0, np.nan]), np.full(3, np.inf),
                                         prior_sigma)
    # the coordinate curvature alone (40) would claim a factor exp(1/sqrt(40)) = 1.17; the
    # marginal is about 2.4x wider, and the flat parameter keeps the prior's spread
    assert math.sqrt(cov[0, 0]) > 2.0 / math.sqrt(40.0)
    assert cov[2, 2] == pytest.approx(prior_sigma ** 2)


def test_bias_sigma_range_counts_its_correlation_time():
    """A synthetic likelihood that sees the gyro bias only through its driving noise
    2 sigma^2 / tau (as 600 s of a drive see it, see tuning.identify): the sigma's range with
    the correlation time held at the grade prior is tight, its marginal range carries the
    time's prior, and the driving noise's range is tight and holds the truth."""
    from insproc.solution import InnovationRecord

    cfg = load_config(None, None)
    cfg.tuning.trim_fraction = 0.0  # (trimming is another test's)
    start = tuning.grade_prior(cfg.imu)
    q_start = start["gyro_bias_sigma"] ** 2 / start["gyro_bias_tau_s"]
    rng = np.random.default_rng(7)
    nu = rng.normal(0.0, math.sqrt(1.5), (3000, 1))  # half the start's driving noise

    def evaluate(c):
        var = 1.0 + c.imu.gyro_bias_sigma ** 2 / c.imu.gyro_bias_tau_s / q_start
        nis = nu[:, 0] ** 2 / var
        return {"gnss_pos": InnovationRecord("gnss_pos", ["x"], "m", np.arange(len(nu), dtype=float),
                                             nu, np.full((len(nu), 1, 1), var), nis,
                                             nis < 15.1)}

    _, report = tuning.identify(evaluate, cfg)
    g = report["parameters"]["gyro_bias_sigma_deg_h"]
    assert g["identified"], g
    # at the likelihood's peak (the sample's variance), with tau held: the search stops a
    # factor 2 below the start, and the Newton step, halved, takes it the rest of the way
    # (a full step overshot the peak and was refused, leaving it at 180 deg/h)
    peak = start["gyro_bias_sigma"] * math.sqrt(float(np.mean(nu ** 2)) - 1.0)
    assert g["value"] == pytest.approx(math.degrees(peak) * 3600.0, rel=0.1), g
    held_lo, held_hi = g["range_1sigma_tau_held"]
    lo, hi = g["range_1sigma"]
    # with tau held the sigma looks pinned to a few percent; its marginal range is about the
    # prior's factor on tau, halved in log (sigma^2 / tau fixed): before the times were in the
    # Hessian the reported range was the held one
    assert held_hi / held_lo < 1.3, g
    assert hi / lo > 4.0 and lo < held_lo and hi > held_hi, g
    assert g["tau_sigma_factor"] > 5.0, g
    walk = g["driving_walk"]
    true_walk = math.sqrt(2.0 * 0.5 * q_start) * 3600.0 / math.radians(1.0) * 60.0
    assert walk["sigma_factor"] < 1.15, walk
    assert walk["range_1sigma"][0] / walk["sigma_factor"] ** 2 < true_walk \
        < walk["range_1sigma"][1] * walk["sigma_factor"] ** 2, (walk, true_walk)
    assert walk["value"] == pytest.approx(
        g["value"] * math.sqrt(2.0 / g["tau_s"]) * 60.0, rel=1e-9)


def test_a_move_that_stood_only_beside_one_that_went_back_goes_back_too():
    # two parameters moved by the search, neither worth LR_MIN on its own; the first looks
    # strong beside the second (3.3), the second is weak beside the first (1.9) and goes back,
    # and the first then gains only 1.9 over the start (in-between grade, seed 3: the gyro
    # bias sigma beside the gyro white noise at twice its floor)
    table = {(0, 0): 0.0, (1, 0): 1.9, (0, 1): 0.5, (1, 1): 3.8}

    def loglik(x):
        return table[tuple(int(round(v)) for v in x)]

    x0 = np.zeros(2)
    assert np.array_equal(tuning.likelihood_ratio_test(loglik, np.array([1.0, 1.0]), x0), x0)
    # a move that stands alone stays, and a pair that is worth its two tests together stays
    table[(1, 0)] = 2.5
    assert np.array_equal(tuning.likelihood_ratio_test(loglik, np.array([1.0, 1.0]), x0),
                          [1.0, 0.0])
    table.update({(1, 0): 1.0, (0, 1): 1.0, (1, 1): 4.0})
    assert np.array_equal(tuning.likelihood_ratio_test(loglik, np.array([1.0, 1.0]), x0),
                          [1.0, 1.0])


@pytest.fixture(scope="module")
def navigation_runs():
    model = GRADES["navigation"]
    log = simulate(model)
    true_cfg = load_config(None, None)
    true_cfg.imu = dataclasses.replace(model)
    return log, model, {
        "true": solve(log, true_cfg, SolveOptions(gnss_outages=OUTAGES)),
        "default": solve(log, load_config(None, None),
                         SolveOptions(gnss_outages=OUTAGES, tune=True))}


def test_unidentifiable_gyro_bias_is_reported_at_the_prior_and_the_drift_matches_truth(
        navigation_runs):
    log, model, runs = navigation_runs
    p = runs["default"].stats["noise_model"]["parameters"]
    gyro = p["gyro_bias_sigma_deg_h"]
    truth = model.gyro_bias_sigma * 3600.0 / math.radians(1.0)  # 0.01 deg/h
    # 600 s of 1.5 m fixes cannot show 0.01 deg/h: not identified, no interval of its own; the
    # value is the grade prior's and the prior's range holds the truth (the search used to
    # stop at 0.18 deg/h, where the likelihood is as flat as at 0.01)
    assert not gyro["identified"] and gyro["sigma_factor"] is None, gyro
    assert gyro["source_of_start"] == "grade of the white noise"
    lo, hi = gyro["prior_range_1sigma"]
    assert lo < truth < hi and gyro["value"] < 3.0 * truth, gyro
    assert gyro["tau_s"] > 1800.0, gyro
    # the accelerometer's bias is seen (it tilts the INS in every outage): its 1-sigma range
    # from the Hessian holds the truth (0.025 mg)
    accel = p["accel_bias_sigma_mg"]
    truth_a = model.accel_bias_sigma / (1e-3 * 9.80665)
    assert accel["identified"], accel
    assert accel["range_1sigma"][0] < truth_a < accel["range_1sigma"][1], accel
    # white noise held at the rest period's floor, reported so, not as an interval
    assert p["accel_vrw_m_s_sqrt_h"].get("at_rest_floor"), p["accel_vrw_m_s_sqrt_h"]
    m = {k: metrics(log, r) for k, r in runs.items()}
    assert m["default"]["drift_m"] < 1.1 * m["true"]["drift_m"], (m["default"]["drift_m"],
                                                                  m["true"]["drift_m"])
    assert m["default"]["pos_rms_m"] < 1.1 * m["true"]["pos_rms_m"]
