"""Lever-arm and GNSS-delay filter states: Jacobians, recovery of simulated truth, and the
observability verdict (a flat drive shows the horizontal lever arm, not the vertical one)."""

import dataclasses

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import error_model as em
from insproc.estimation.measurements import GnssPosition, GnssVelocity
from insproc.estimation.observability import observability_verdict
from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd
from insproc.pipeline import SolveOptions, solve


def test_gnss_jacobians_with_lever_and_delay_states_match_finite_differences():
    layout = em.StateLayout(aux=[em.AuxState("baro_bias", 1.0, np.inf, 0.0)]
                            + [em.AuxState(n, 0.3, np.inf, 0.0) for n in "xyz"]
                            + [em.AuxState("delay", 0.05, np.inf, 0.0)])
    n, n_imu = layout.size, layout.n_imu
    i_lever, i_delay = n_imu + 1, n_imu + 4
    q = attitude.quat_from_euler(np.radians([6.0, -4.0, 75.0]))
    nav = sd.make_nav_state([np.radians(47.4), np.radians(8.5), 510.0], [6.0, -7.0, 0.4], q)
    rng = np.random.default_rng(3)
    corr = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3), np.zeros(6)])
    aux = np.array([2.0, 0.1, -0.2, 0.3, 0.04])
    motion = np.array([0.2, -0.1, 0.5, 1.5, -2.0, 0.3])  # rate rad/s, NED acceleration m/s^2
    t = np.full(1, 0.03)  # the fix is 30 ms after the epoch
    lla = np.array([[np.radians(47.4) + 1e-6, np.radians(8.5) - 2e-6, 512.0]])
    lever = [0.4, -0.3, -0.6]
    for m in (GnssPosition(t, lla, np.ones((1, 3)), lever, i_lever, i_delay),
              GnssVelocity(t, np.array([[4.0, -2.0, 0.3]]), np.ones((1, 3)), lever,
                           i_lever, i_delay)):
        y0, H, _ = m.residual(0, nav, motion, 0.0, n, corr, aux)
        H_num = np.zeros_like(H)
        for i in range(n):
            eps = 1e-3 if i < 3 else 1e-6
            ys = []
            for sign in (-1.0, 1.0):
                nav_p, corr_p, aux_p = nav.copy(), corr.copy(), aux.copy()
                dx = np.zeros(n)
                dx[i] = sign * eps
                em.apply_correction(nav_p, corr_p, aux_p, dx, n_imu, False)
                ys.append(m.residual(0, nav_p, motion, 0.0, n, corr_p, aux_p)[0])
            H_num[:, i] = (ys[0] - ys[1]) / (2 * eps)
        cols = list(range(n_imu + 1, n))  # the new columns must match tightly
        np.testing.assert_allclose(H[:, cols], H_num[:, cols], atol=1e-6 * np.abs(H).max())
        assert np.abs(H[:, i_lever:i_lever + 3]).max() > 0.1
        assert np.abs(H[:, i_delay]).max() > 0.1


def _drive(lever, delay, seed=11, duration=240.0):
    log = sim.simulate(sim.racetrack(duration, wait_s=15.0), IMU_PRESETS["industrial"],
                       imu_rate_hz=100.0, gnss_rate_hz=10.0, seed=seed,
                       gnss=sim.GnssModel(lever_arm_m=tuple(lever), pos_sigma_m=(0.3, 0.3, 0.6),
                                          vel_sigma_m_s=(0.03, 0.03, 0.06)))
    log.gnss.time_s = log.gnss.time_s + delay  # the receiver stamps its fixes late
    return log


def _late_errors(result, log, after_s=120.0):
    """Horizontal position RMS (m) and yaw RMS (deg) of the forward solution after ``after_s``."""
    f, tr = result.forward, log.truth
    idx = np.clip(np.searchsorted(tr.time_s, f.time_s), 0, len(tr.time_s) - 1)
    ned = earth.lla_to_ned(f.lla, tr.lla[0]) - earth.lla_to_ned(tr.lla[idx], tr.lla[0])
    late = f.time_s > f.time_s[0] + after_s
    yaw = np.angle(np.exp(1j * (f.euler[late, 2] - tr.euler[idx][late, 2])))
    return (float(np.sqrt(np.mean(np.sum(ned[late, :2] ** 2, axis=1)))),
            float(np.degrees(np.sqrt(np.mean(yaw**2)))))


def _solve(log, **gnss):
    cfg = load_config(None, "industrial")
    cfg.gnss = dataclasses.replace(cfg.gnss, **gnss)
    cfg.filter.smooth = False
    cfg.aiding.baro = False
    return solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(2.0)))


def test_lever_arm_state_recovers_horizontal_arm_and_says_vertical_is_unobservable():
    true_lever = np.array([0.6, -0.4, -0.5])
    res = _solve(_drive(true_lever, 0.0), lever_arm_state=True, lever_arm_state_sigma_m=0.5)
    rows = res.stats["gnss_states"]["lever_arm"]
    for axis in (0, 1):  # turns and accelerations on a flat track show x and y
        r = rows[axis]
        assert r["verdict"] == "observable", r
        assert abs(r["value"] - true_lever[axis]) < max(3 * r["sigma"], 0.03), r
        assert r["sigma"] < 0.2 * r["prior_sigma"]
    # level driving cannot tell an antenna height from the INS height: no learning
    assert rows[2]["verdict"] != "observable", rows[2]
    # the IMU (not the antenna) ends where the truth is, and the heading is better for it
    log = _drive(true_lever, 0.0)
    h_est, yaw_est = _late_errors(res, log)
    h_plain, yaw_plain = _late_errors(_solve(log), log)
    assert h_est < 0.1 < 0.3 < h_plain
    assert yaw_est < 0.3 * yaw_plain


def test_delay_state_recovers_a_latency_the_config_got_wrong():
    res = _solve(_drive(np.zeros(3), 0.12), latency_s=0.05, latency_state=True,
                 latency_state_sigma_s=0.1)
    r = res.stats["gnss_states"]["latency"]
    assert r["verdict"] == "observable", r
    assert abs(r["value"] - 0.12) < max(3 * r["sigma"], 0.005), r
    u = res.stats["updates"]["gnss_vel"]
    assert u["rejected"] <= 0.02 * (u["used"] + u["rejected"])


def test_states_stay_at_their_prior_when_standing_still():
    log = sim.simulate(sim.stationary(120.0), IMU_PRESETS["industrial"], imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=2)
    res = _solve(log, lever_arm_state=True, latency_state=True)
    rep = res.stats["gnss_states"]
    assert rep["latency"]["verdict"] == "not observable"
    assert all(r["verdict"] == "not observable" for r in rep["lever_arm"])


@pytest.mark.parametrize("ratio,verdict", [(0.1, "observable"), (0.7, "weakly observable"),
                                           (0.95, "not observable")])
def test_verdicts(ratio, verdict):
    assert observability_verdict(ratio) == verdict
