"""GNSS errors correlated over minutes (as real receivers' are): modelled as white noise, they
make the filter overconfident; with the correlated-error states its sigmas cover its errors."""

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.nav import earth
from insproc.pipeline import SolveOptions, solve

WHITE, SLOW = np.array([0.4, 0.4, 0.8]), np.array([1.2, 1.2, 2.4])


@pytest.fixture(scope="module")
def log():
    return sim.simulate(sim.racetrack(400.0, wait_s=20.0), IMU_PRESETS["industrial"],
                        imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=1,
                        gnss=sim.GnssModel(pos_sigma_m=tuple(WHITE), pos_gm_sigma_m=tuple(SLOW),
                                           pos_gm_tau_s=120.0,
                                           reported_pos_sigma_m=tuple(np.hypot(WHITE, SLOW))))


def _beyond_3_sigma(log, correlated):
    cfg = load_config(None, "industrial")
    cfg.gnss.correlated_errors = correlated
    # the configured model (80 % share, 120 s) under test, not the one identified from the log
    cfg.gnss.identify_errors = False
    result = solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(2.0)))
    out = {}
    for sol in (result.forward, result.smoothed):
        idx = np.clip(np.searchsorted(log.truth.time_s, sol.time_s), 0, len(log.truth.time_s) - 1)
        err = earth.lla_difference_ned(sol.lla, log.truth.lla[idx])
        late = sol.time_s > sol.time_s[0] + 60.0
        out[sol.label] = float(np.mean(np.abs(err[late]) > 3.0 * sol.pos_sigma_ned[late]))
    return out, result


def test_correlated_error_states_make_position_sigmas_honest(log):
    white, _ = _beyond_3_sigma(log, False)
    correlated, result = _beyond_3_sigma(log, True)
    # white noise averaged down: most epochs have an axis beyond 3 sigma
    assert white["forward"] > 0.3 and white["smoothed"] > 0.3, white
    # with the slow error modelled, about what a Gaussian allows (0.3 % per axis)
    assert correlated["forward"] < 0.03 and correlated["smoothed"] < 0.05, correlated
    # the states are there, with the configured share of the receiver's variance
    sig = result.forward.extra_sigma["gnss_err_n"][0, 0]
    assert sig == pytest.approx(np.sqrt(0.8) * np.hypot(WHITE[0], SLOW[0]), rel=0.05)
