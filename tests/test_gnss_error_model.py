"""The GNSS error model identified from the log (white + Gauss-Markov share, correlation time),
the ZUPT/ZARU noise from the rest periods, and the receiver episodes diagnose attributes."""

import dataclasses
import math

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.diagnostics import diagnose, gnss_error_section
from insproc.estimation import gnss_error_model as gem
from insproc.estimation.aiding import stationary_updates
from insproc.nav import earth
from insproc.pipeline import SolveOptions, solve
from insproc.solution import InnovationRecord

WHITE = (0.5, 0.5, 1.0)
GM_SIGMA, GM_TAU = 1.5, 60.0


def _log(gm_sigma, seed, duration=600.0, imu_rate=50.0):
    model = sim.GnssModel(pos_sigma_m=WHITE, pos_gm_sigma_m=(gm_sigma,) * 3, pos_gm_tau_s=GM_TAU)
    return sim.simulate(sim.racetrack(duration, wait_s=20.0), IMU_PRESETS["consumer"],
                        imu_rate_hz=imu_rate, gnss_rate_hz=5.0, gnss=model, seed=seed)


@pytest.fixture(scope="module")
def white_log():
    return _log(0.0, 1)


@pytest.fixture(scope="module")
def correlated_log():
    return _log(GM_SIGMA, 3)


def _identify(log):
    g = log.gnss
    return gem.identify(g.time_s, g.lla, g.vel_ned, g.pos_sigma_ned)


def _bracket(value, factor, truth, k=2.0):
    return value / factor**k <= truth <= value * factor**k


def test_white_errors_identified_as_white(white_log):
    rep = _identify(white_log)
    assert rep["identified"] and not rep["significant"], gem.significance_text(rep)
    assert np.allclose(rep["white_sigma_m"], WHITE, rtol=0.1)


#: the seeds of the Monte Carlo tests: no seed is picked, ten in a row
SEEDS = range(1, 11)


def test_correlated_share_and_time_bracket_the_truth_over_seeds():
    """Two-sigma intervals (jackknife, at least what T / tau correlation times allow at tau's
    upper one-sigma end) hold the truth about as often as two sigmas should: a 600 s record
    holds only ten correlation times, so one seed's tau lands anywhere in 20-75 s."""
    tau_in, sigma_in = 0, 0
    for seed in SEEDS:
        rep = _identify(_log(GM_SIGMA, seed, imu_rate=2.0))
        assert rep["significant"], (seed, gem.significance_text(rep))
        tau_in += _bracket(rep["correlation_time_s"], rep["correlation_time_sigma_factor"],
                           GM_TAU)
        sigma_in += sum(_bracket(s, f, GM_SIGMA) for s, f in
                        zip(rep["correlated_sigma_m"], rep["correlated_sigma_factor"]))
        assert np.allclose(rep["white_sigma_m"], WHITE, rtol=0.15)
        # not wide open either: the 2-sigma interval of tau within a factor 4.5 each way (at
        # ten correlation times a factor 2 per sigma is what the upper end needs)
        assert rep["correlation_time_sigma_factor"] ** 2 < 4.5, seed
    # seeds 1-30: 29 of 30 and 85 of 90 (evaluated at the estimate: 27 and 83); seeds 1-10: 9
    # and 26 (seed 7's record varied fast: tau 21 s, all three sigmas about 0.95 m; the axes
    # share its tau, so they miss together)
    assert tau_in >= 9 and sigma_in >= 25, (tau_in, sigma_in)


def test_position_velocity_time_offset_is_regressed_out():
    log = _log(0.0, 4, imu_rate=10.0)
    g = log.gnss
    late = 0.2  # the velocity describes the vehicle 0.2 s before the position
    t = g.time_s
    vel = np.stack([np.interp(t - late, t, g.vel_ned[:, i]) for i in range(3)], axis=1)
    rep = gem.identify(t, g.lla, vel, g.pos_sigma_ned)
    assert rep["position_velocity_offset_s"] == pytest.approx(late, abs=0.03)
    assert not rep["significant"], gem.significance_text(rep)


def test_no_velocity_is_said():
    log = _log(0.0, 1, duration=120.0, imu_rate=10.0)
    rep = gem.identify(log.gnss.time_s, log.gnss.lla, None)
    assert not rep["identified"] and "velocity" in rep["note"]


def _frac_2sigma(sol, truth):
    idx = np.clip(np.searchsorted(truth.time_s, sol.time_s - 1e-6), 0, len(truth.time_s) - 1)
    err = earth.lla_difference_ned(sol.lla, truth.lla[idx])
    return float(np.mean(np.abs(err) < 2.0 * sol.pos_sigma_ned))


def _run(log, identify=True):
    cfg = load_config(None, "consumer")
    cfg.gnss.identify_errors = identify
    result = solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=math.radians(2.0)))
    d = diagnose(result, truth=log.truth)
    verdicts = {c["name"]: c["verdict"] for c in d["consistency"]["gnss_pos"]["checks"]}
    return result, d, verdicts


def test_white_errors_keep_the_block_off_and_pass(white_log):
    result, d, pos = _run(white_log)
    assert result.stats["gnss_error_model"]["applied"] == "off"
    assert "gnss_err_n" not in result.forward.extra
    for name in ("NIS mean", "NIS over time", "whiteness"):
        assert pos[name] == "pass", (name, pos)
    assert 0.85 <= _frac_2sigma(result.smoothed, white_log.truth) <= 0.995


def _frac_2sigma_axes(sol, truth):
    idx = np.clip(np.searchsorted(truth.time_s, sol.time_s - 1e-6), 0, len(truth.time_s) - 1)
    err = earth.lla_difference_ned(sol.lla, truth.lla[idx])
    return np.mean(np.abs(err) < 2.0 * sol.pos_sigma_ned, axis=0)


def test_correlated_errors_switch_the_block_on_and_pass_over_seeds():
    """Every seed switches the block on; no seed fails GNSS NIS or whiteness, and at most one
    verdict in ten is a warning (each check's pass level leaves a few per cent of consistent
    runs at warn: seed 10's NIS over time has 2 windows in 10 outside the band, a binomial
    event of about 9 % at the 5 % level); the smoothed
    position's 2-sigma fraction, pooled over the seeds, is in the band. One run's fraction is
    not a statistic: its error is mostly the run's mean of the receiver error, which no filter
    can see (seed 4's east error has a 2.2-sigma mean over the run), so its fraction is near 0
    or 1 per axis."""
    fractions, verdicts = [], []
    for seed in SEEDS:
        log = _log(GM_SIGMA, seed, imu_rate=10.0)
        result, d, pos = _run(log)
        assert result.stats["gnss_error_model"]["applied"] == "on", seed
        assert "gnss_err_n" in result.forward.extra
        for name in ("NIS mean", "NIS over time", "whiteness"):
            assert pos[name] != "fail", (seed, name, pos)
            verdicts.append((seed, name, pos[name]))
        fractions.append(_frac_2sigma_axes(result.smoothed, log.truth))
    warned = [v for v in verdicts if v[2] == "warn"]
    assert len(warned) <= len(verdicts) // 10, warned
    per_axis = np.mean(fractions, axis=0)
    # seeds 1-30: 0.935 pooled, N/E/D 0.92/0.93/0.95 (the true model: 0.920; the estimates
    # themselves instead of their upper one-sigma ends: 0.887); seeds 1-10: 0.91, N 0.86
    assert 0.85 <= float(np.mean(per_axis)) <= 0.995, per_axis
    assert np.all(per_axis >= 0.8), per_axis


def test_correlated_errors_white_only_model_fails(correlated_log):
    result, d, pos = _run(correlated_log)
    sec = d["gnss_error_model"]
    assert any(c["name"] == "what remains" and c["verdict"] == "pass" for c in sec["checks"])
    # the white-only model on the same log fails NIS and whiteness, and is overconfident
    white_only, _, pos_w = _run(correlated_log, identify=False)
    assert pos_w["whiteness"] == "fail" and pos_w["NIS over time"] == "fail", pos_w
    assert _frac_2sigma(white_only.smoothed, correlated_log.truth) < 0.5
    assert _frac_2sigma(result.smoothed, correlated_log.truth) > 0.85


def test_user_keys_leave_the_model_alone(correlated_log):
    cfg = load_config(None, "consumer")
    cfg.fixed_noise = ["gnss.correlated_errors"]
    new, rep = gem.configure(correlated_log.gnss, cfg)
    assert rep["significant"] and not new.gnss.correlated_errors
    assert "configuration file" in rep["applied"]


# ---- ZUPT / ZARU noise from the rest periods -------------------------------------------------

@pytest.fixture(scope="module")
def rest_log():
    return sim.simulate(sim.stationary(60.0), IMU_PRESETS["consumer"], imu_rate_hz=200.0,
                        gnss_rate_hz=5.0, seed=5)


def _rest_measurements(log, zupt_sigma=0.02, zaru_sigma_rad_s=1e-5):
    cfg = load_config(None, "consumer").aiding
    cfg.zupt_sigma_m_s, cfg.zaru_sigma_rad_s = zupt_sigma, zaru_sigma_rad_s
    return stationary_updates(log.imu, [(0.0, 60.0)], cfg, IMU_PRESETS["consumer"].gyro_arw)


def test_rest_noise_of_a_quiet_imu(rest_log):
    out, rep = gem.identify_rest_noise(_rest_measurements(rest_log), rest_log.imu, 0.2,
                                       imu_model=IMU_PRESETS["consumer"])
    # ZARU: the angle random walk over the 0.2 s window (the configured sigma adds the
    # preset's, the same here, to a vibration term of 1e-5 rad/s: so "lowered" is not tested)
    arw = IMU_PRESETS["consumer"].gyro_arw / math.sqrt(0.2)
    assert np.allclose(rep["zaru"]["sigma"], arw, rtol=0.2)
    assert np.allclose(out[1].sigma, rep["zaru"]["sigma"])
    # ZUPT: nothing moves beyond the white noise, so the floor: a share of the white noise's
    # velocity scatter over one update interval, as the log shows it (the preset's here)
    step_noise = IMU_PRESETS["consumer"].accel_vrw * math.sqrt(0.2)
    assert rep["zupt"]["floor"] == pytest.approx(gem.ZUPT_FLOOR_NOISE_SHARE * step_noise,
                                                 rel=0.1)
    assert np.allclose(rep["zupt"]["sigma"], rep["zupt"]["floor"])
    assert rep["zupt"]["lowered"] and not rep["zupt"]["above_configured"]


def test_rest_noise_sees_sway_and_is_never_raised(rest_log):
    imu = rest_log.imu
    sway = 0.01 * np.sin(2 * np.pi * 1.5 * imu.time_s)  # m/s, a 1.5 Hz rocking
    accel = imu.accel.copy()
    if imu.increments:  # delta-velocity: add the sway's velocity change over each interval
        accel[:, 0] += np.diff(np.concatenate([[0.0], sway]))
    else:
        accel[:, 0] += np.gradient(sway, imu.time_s)
    rocked = dataclasses.replace(imu, accel=accel)
    meas = _rest_measurements(rest_log, zupt_sigma=0.02)
    _, rep = gem.identify_rest_noise(meas, rocked, 0.2, imu_model=IMU_PRESETS["consumer"])
    # a sinusoid of amplitude A about its mean over a window T: variance A^2/2 (1 - sinc^2),
    # sinc = sin(w T / 2) / (w T / 2); the ZUPT's horizontal value is the RMS over x and y
    half = np.pi * 1.5 * 0.2
    expected = math.sqrt(0.01**2 / 2 * (1 - (math.sin(half) / half) ** 2) / 2)
    assert rep["zupt"]["sigma"][0] == pytest.approx(expected, rel=0.15)
    assert rep["zupt"]["sigma"][2] == rep["zupt"]["floor"]  # nothing sways vertically
    meas = _rest_measurements(rest_log, zupt_sigma=1e-3)
    out, rep = gem.identify_rest_noise(meas, rocked, 0.2, imu_model=IMU_PRESETS["consumer"])
    assert rep["zupt"]["above_configured"]
    # kept: a larger scatter is reported, not used (and never raised to the floor either);
    # the vertical, which does not sway, lowered to its floor (0.2 mm/s, below 1 mm/s)
    assert np.allclose(out[0].sigma[:, :2], 1e-3)
    assert np.allclose(out[0].sigma[:, 2], rep["zupt"]["floor"])
    sec = gnss_error_section({"aiding": {"rest_noise": rep}}, {})
    assert any(c["name"] == "zupt noise at rest" and c["verdict"] == "warn"
               for c in sec["checks"])


def test_rest_noise_keeps_what_the_user_set(rest_log):
    meas = _rest_measurements(rest_log)
    out, rep = gem.identify_rest_noise(meas, rest_log.imu, 0.2, ["aiding.zupt_sigma_m_s"])
    assert not rep["zupt"]["identified"] and np.allclose(out[0].sigma, 0.02)
    assert rep["zaru"]["identified"]


# ---- what remains: the receiver's episodes ---------------------------------------------------

def test_bursts_at_satellite_changes_are_the_receivers():
    from insproc.log import GnssData

    n = 600
    t = np.arange(n) * 0.2
    rng = np.random.default_rng(0)
    nu = rng.normal(size=(n, 3))
    nu[200:240] *= 6.0  # a multipath episode
    nu[400:420] *= 6.0  # another
    S = np.tile(np.eye(3), (n, 1, 1))
    nis = np.sum(nu**2, axis=1)
    rec = InnovationRecord("gnss_pos", ["north", "east", "down"], "m", t, nu, S, nis,
                           np.ones(n, bool))
    sats = np.full(n, 14.0)
    sats[195:245] = 9.0  # satellites lost around the first episode only
    gnss = GnssData(time_s=t, lla=np.zeros((n, 3)), num_sats=sats, hdop=np.full(n, 0.8))
    ep = gem.receiver_episodes(rec, gnss)
    assert ep["episodes"] >= 2 and ep["episodes_with_receiver_events"] >= 1
    first = [e for e in ep["listed"] if e["start_s"] < 50.0]
    assert first and first[0]["receiver_events"] and "satellites" in first[0]["receiver_events"][0]
    later = [e for e in ep["listed"] if e["start_s"] > 70.0]
    assert later and not later[0]["receiver_events"]
    # diagnose says it plainly when the GNSS checks fail
    stats = {"gnss_error_model": {"identified": False, "note": "x", "receiver_episodes": ep}}
    cons = {"gnss_pos": {"checks": [{"name": "whiteness", "verdict": "fail"}]}}
    sec = gnss_error_section(stats, cons)
    remains = [c for c in sec["checks"] if c["name"] == "what remains"][0]
    assert remains["verdict"] == "warn"
    assert ("receiver, not the tuning" in remains["detail"]) == (
        ep["burst_updates_with_receiver_events"] >= 0.5 * ep["burst_updates"])
