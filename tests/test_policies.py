"""The filter's heuristics as switchable policies: each switch changes what it says, and
nothing else, and the configuration reaches it."""

import dataclasses

import numpy as np
import pytest

from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import ekf
from insproc.estimation import error_model as em
from insproc.estimation.aiding_residuals import ZeroVelocity
from insproc.estimation.measurements import GnssPosition, GnssVelocity
from insproc.estimation.policies import FilterPolicies
from insproc.estimation.state_index import ERR_ATT, ERR_VEL
from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd

LLA0 = np.array([np.radians(47.4), np.radians(8.5), 500.0])
IMU = IMU_PRESETS["consumer"]
FS = 50.0


def _imu_at_rest(duration, f_north=0.0):
    n = int(duration * FS)
    dt = np.full(n, 1.0 / FS)
    f_b = np.array([f_north, 0.0, -earth.gravity(LLA0[0], LLA0[2])])
    dth = np.tile(earth.earth_rate_ned(LLA0[0]) / FS, (n, 1))
    return np.arange(1, n + 1) / FS, dt, dth, np.tile(f_b / FS, (n, 1))


def test_horizontal_force_shrink_scales_the_heading_coupling():
    """0.05 m/s^2 of horizontal specific force (half the shrink's noise level) couples a yaw
    error into east velocity at a fifth of its size with the shrink, fully without it."""
    t, dt, dth, dv = _imu_at_rest(2.0, f_north=0.05)
    layout = em.StateLayout()
    noise = em.noise_vector(IMU, layout)
    coupling = {}
    for shrink in (True, False):
        nav = sd.make_nav_state(LLA0, np.zeros(3), [1.0, 0.0, 0.0, 0.0])
        P = np.eye(layout.size) * 1e-4
        phi = np.zeros_like(P)
        em.propagate(nav, np.zeros(12), dth, dv, dt, 1, len(t), P, phi, noise, 0.05,
                     layout.kernel(), np.array([np.inf, 0.0, 0.0]), np.full(3, np.nan),
                     earth.OMEGA_IE, 1.0, shrink)
        coupling[shrink] = phi[ERR_VEL + 1, ERR_ATT + 2]
    assert coupling[False] == pytest.approx(0.05 * 2.0, rel=0.1)
    assert coupling[True] / coupling[False] == pytest.approx(0.05**2 / (0.05**2 + 0.1**2),
                                                             rel=0.1)


def _run(duration, meas, policies=None, vel0=(0.0, 0.0, 0.0)):
    t, dt, dth, dv = _imu_at_rest(duration)
    layout = em.StateLayout()
    init = ekf.InitialState(0.0, LLA0, np.asarray(vel0, float),
                            attitude.quat_from_euler(np.zeros(3)),
                            em.initial_covariance(layout, 1.0, 0.5, np.radians([1, 1, 10]),
                                                  IMU))
    run = ekf.run_forward(t, dt, dth, dv, init, meas, layout, em.noise_vector(IMU, layout),
                          t[::25], policies=policies)
    run.close()
    return run


def _gnss(duration, jump_at=None, with_velocity=False, seed=1):
    rng = np.random.default_rng(seed)
    tg = np.arange(0.2, duration, 0.2)
    ned = rng.normal(0, 0.3, (len(tg), 3))
    if jump_at is not None:
        ned[tg >= jump_at] += [30.0, 0.0, 0.0]  # the receiver jumps 30 m and stays there
    out = [GnssPosition(tg, earth.ned_to_lla(ned, LLA0), np.full((len(tg), 3), 0.3),
                        np.zeros(3))]
    if with_velocity:
        out.append(GnssVelocity(tg, rng.normal(0, 0.05, (len(tg), 3)),
                                np.full((len(tg), 3), 0.05), np.zeros(3)))
    return out


def test_reacquire_widening_and_vouching():
    """A 30 m receiver jump at 10 s: widening re-acquires (after 5 s without GNSS velocity,
    after the longer vouched 30 s while GNSS velocity passes, or after 5 s again without
    vouching); with widening off it is rejected for good."""
    def first_reacquisition(run):
        ev = run.stats["reacquisitions"]
        return ev[0]["time_s"] if ev else None

    plain = _run(50.0, _gnss(50.0, 10.0))
    assert 14.5 < first_reacquisition(plain) < 16.0
    off = _run(50.0, _gnss(50.0, 10.0), FilterPolicies(reacquire_widening=False))
    assert first_reacquisition(off) is None
    assert off.stats["updates"]["gnss_pos"]["rejected"] >= 195  # all 200 after the jump, near
    assert plain.stats["updates"]["gnss_pos"]["rejected"] < 40
    vouched = _run(50.0, _gnss(50.0, 10.0, with_velocity=True))
    assert 39.5 < first_reacquisition(vouched) < 41.0
    unvouched = _run(50.0, _gnss(50.0, 10.0, with_velocity=True),
                     FilterPolicies(vouching=False))
    assert 14.5 < first_reacquisition(unvouched) < 16.0


def test_force_impulse_is_switchable_on_by_default_and_only_at_rest():
    """An initial 0.5 m/s velocity error corrected at rest with a ZUPT: the correction's
    impulse enters the specific force of the dynamics, so the attitude covariance differs with
    the switch off; the default is on. Without a ZUPT (GNSS velocity only: corrections that
    carry the receiver's noise, as in motion) the switch changes nothing: there the impulses
    would be accelerations that did not happen (a consumer IMU's yaw NEES was 2.5-3.4)."""
    tz = np.arange(0.1, 5.0, 0.2)
    at_rest = _gnss(5.0, with_velocity=True) + [ZeroVelocity(tz, np.full((len(tz), 3), 0.02))]
    default = _run(5.0, at_rest, vel0=(0.5, 0.0, 0.0))
    on = _run(5.0, at_rest, FilterPolicies(force_impulse=True), vel0=(0.5, 0.0, 0.0))
    off = _run(5.0, at_rest, FilterPolicies(force_impulse=False), vel0=(0.5, 0.0, 0.0))
    for rec in ("gnss_pos", "gnss_vel", "zupt"):
        assert np.array_equal(default.innovations[rec].nis, on.innovations[rec].nis)
    assert not np.allclose(on.innovations["gnss_vel"].innovation_cov,
                           off.innovations["gnss_vel"].innovation_cov, rtol=1e-3, atol=0)
    gnss_only = _gnss(5.0, with_velocity=True)
    on = _run(5.0, gnss_only, FilterPolicies(force_impulse=True), vel0=(0.5, 0.0, 0.0))
    off = _run(5.0, gnss_only, FilterPolicies(force_impulse=False), vel0=(0.5, 0.0, 0.0))
    assert np.array_equal(on.innovations["gnss_vel"].innovation_cov,
                          off.innovations["gnss_vel"].innovation_cov)


def test_policies_come_from_the_filter_config(tmp_path):
    cfg = load_config(None, "consumer")
    assert FilterPolicies.from_config(cfg.filter) == FilterPolicies()
    path = tmp_path / "p.toml"
    path.write_text("[filter]\nvouching = false\nshrink_horizontal_force = false\n"
                    "reacquire_rerun = false\n")
    cfg = load_config(path)
    assert FilterPolicies.from_config(cfg.filter) == FilterPolicies(
        shrink_horizontal_force=False, vouching=False, reacquire_rerun=False)
    assert FilterPolicies.from_config(dataclasses.replace(cfg.filter, force_impulse=False)) \
        .kernel() == (False, False, True, False)  # the fourth: bias_decay, off by default
