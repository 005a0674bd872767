"""Noise identification made safe: per-axis white noise in the process-noise build, the rest
period's per-axis noise as its shape and its level as a floor, only GNSS innovations scored,
unidentified parameters kept at their start, and the simulated slow rover whose false rest
periods once made the tuned run hold a yaw 15 deg off at a 3 deg sigma."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from insproc import sim
from insproc.config import DEG, load_config, preset_imu
from insproc.estimation import error_model as em
from insproc.estimation import kalman, tuning
from insproc.estimation.state_index import ATT, ERR_ATT, VEL
from insproc.nav import attitude
from insproc.nav import strapdown as sd
from insproc.pipeline import SolveOptions, solve
from insproc.solution import InnovationRecord

#: a car's IMU: the yaw gyro ten times quieter than roll and pitch (root mean square 1)
QUIET_YAW = tuple(np.array([1.0, 1.0, 0.1]) / math.sqrt(np.mean(np.square([1.0, 1.0, 0.1]))))


def _anisotropic(model):
    return dataclasses.replace(model, gyro_arw_axis_factors=QUIET_YAW,
                               accel_vrw_axis_factors=(1.2, 1.0, 0.75))


def test_isotropic_noise_discretises_as_before_and_anisotropic_rotates_with_attitude():
    layout = em.StateLayout()
    rng = np.random.default_rng(1)
    F = rng.normal(0.0, 0.05, (layout.size, layout.size))
    eye = np.eye(layout.size)
    iso = em.noise_vector(preset_imu("consumer"), layout)
    q = em._noise_diag(iso, layout.kernel())
    c = attitude.quat_to_dcm(attitude.quat_from_euler(np.radians([20.0, -10.0, 130.0])))
    phi0, qd0 = kalman.discretise(F, q, 0.05, eye)
    phi1, qd1 = em._discretise_anisotropic(F, q, iso, c, 1.0, 0.05, eye)
    assert np.allclose(phi0, phi1)
    assert np.allclose(qd1, qd0, rtol=1e-9, atol=1e-12 * np.abs(qd0).max())
    # no dynamics: the attitude block is exactly C diag(arw_body^2) C^T dt (a full 3x3 block)
    imu = _anisotropic(preset_imu("consumer"))
    noise = em.noise_vector(imu, layout)
    assert not em._isotropic(noise) and em._isotropic(iso)
    _, qd = em._discretise_anisotropic(np.zeros_like(F), q, noise, c, 2.0, 0.1, eye)
    body = (imu.gyro_arw * np.asarray(QUIET_YAW)) ** 2
    assert np.allclose(qd[ATT, ATT], 2.0 * 0.1 * c @ np.diag(body) @ c.T, rtol=1e-12)
    vb = (imu.accel_vrw * np.array([1.2, 1.0, 0.75])) ** 2
    assert np.allclose(qd[VEL, VEL], 2.0 * 0.1 * c @ np.diag(vb) @ c.T, rtol=1e-12)
    assert abs(qd[ERR_ATT, ERR_ATT + 1]) > 1e-3 * qd[ERR_ATT, ERR_ATT]  # off-diagonal


def test_quiet_yaw_gyro_grows_the_yaw_sigma_slower_on_a_level_imu():
    layout = em.StateLayout()
    n, dt = 2000, 0.01
    nav0 = sd.make_nav_state([0.8, 0.1, 300.0], [0.0, 0.0, 0.0],
                             attitude.quat_from_euler(np.radians([0.0, 0.0, 30.0])))
    dth = np.zeros((n, 3))
    dv = np.tile([0.0, 0.0, -9.81 * dt], (n, 1))
    dts = np.full(n, dt)
    sig = {}
    # white noise alone (no bias driving noise to hide it)
    white = dataclasses.replace(preset_imu("consumer"), gyro_bias_sigma=1e-12,
                                accel_bias_sigma=1e-12)
    for label, imu in (("iso", white), ("quiet", _anisotropic(white))):
        P = np.zeros((layout.size, layout.size))
        em.propagate(nav0.copy(), np.zeros(12), dth, dv, dts, 0, n, P,
                     np.zeros_like(P), em.noise_vector(imu, layout), 0.05, layout.kernel(),
                     np.array([1.0, 2.0, 0.2]), np.full(3, np.nan), 7.292115e-5)
        sig[label] = np.sqrt(np.diag(P)[ATT])
    arw = preset_imu("consumer").gyro_arw
    # level: the body z axis is down, so the quiet gyro is the yaw's
    assert sig["iso"][2] == pytest.approx(arw * math.sqrt(n * dt), rel=0.02)
    assert sig["quiet"][2] == pytest.approx(arw * QUIET_YAW[2] * math.sqrt(n * dt), rel=0.05)
    assert sig["quiet"][0] == pytest.approx(arw * QUIET_YAW[0] * math.sqrt(n * dt), rel=0.05)


def test_rest_period_gives_the_axis_factors_of_an_anisotropic_imu():
    model = dataclasses.replace(_anisotropic(preset_imu("industrial")),
                                gyro_bias_sigma=1e-9, accel_bias_sigma=1e-9)
    log = sim.simulate(sim.stationary(60.0), model, imu_rate_hz=200.0, gnss_rate_hz=5.0,
                       seed=2)
    cfg = load_config(None, None)
    rms = model.gyro_arw
    alignment = SimpleNamespace(window=(1.0, 59.0), gyro_arw_rad_sqrt_s=rms,
                                accel_vrw_m_s_sqrt_s=model.accel_vrw)
    start, sources = tuning.starting_model(cfg, alignment, log.imu)
    assert np.allclose(start.imu.gyro_arw_axis_factors, QUIET_YAW, rtol=0.05)
    assert np.allclose(start.imu.accel_vrw_axis_factors, np.array([1.2, 1.0, 0.75]), rtol=0.05)
    assert sources["gyro_arw_axis_factors"] == "rest period"
    # an isotropic IMU stays isotropic (the sample scatter is not anisotropy)
    iso = sim.simulate(sim.stationary(60.0), preset_imu("industrial"), imu_rate_hz=200.0,
                       gnss_rate_hz=5.0, seed=2)
    start, _ = tuning.starting_model(cfg, alignment, iso.imu)
    assert start.imu.gyro_arw_axis_factors == (1.0, 1.0, 1.0)
    # a value the user fixed in the file is not reshaped
    cfg.fixed_noise = ["imu.gyro_arw"]
    start, _ = tuning.starting_model(cfg, alignment, log.imu)
    assert start.imu.gyro_arw_axis_factors == (1.0, 1.0, 1.0)
    # nor are axis factors the user gave ([imu] gyro_arw_axis_factors)
    cfg.fixed_noise = ["imu.gyro_arw_axis_factors"]
    cfg.imu = dataclasses.replace(cfg.imu, gyro_arw_axis_factors=(1.0, 1.0, 1.0))
    start, sources = tuning.starting_model(cfg, alignment, log.imu)
    assert start.imu.gyro_arw_axis_factors == (1.0, 1.0, 1.0)
    assert sources["gyro_arw_axis_factors"] == "fixed (configuration file)"


def test_per_axis_factors_from_the_toml_file_shape_the_noise_and_bias_covariance(tmp_path):
    from insproc.errors import InsprocError
    from insproc.estimation.state_index import BG, StateLayout

    path = tmp_path / "imu.toml"
    path.write_text("preset = 'industrial'\n[imu]\ngyro_arw_axis_factors = [1.2, 1.2, 0.3]\n"
                    "gyro_bias_axis_factors = [1.0, 1.0, 0.1]\n"
                    "accel_bias_axis_factors = [2.0, 1.0, 1.0]\n")
    cfg = load_config(path)
    assert "imu.gyro_bias_axis_factors" in cfg.fixed_noise
    layout = StateLayout()
    iso = em.noise_vector(preset_imu("industrial"), layout)
    v = em.noise_vector(cfg.imu, layout)
    assert np.allclose(v[em.NOISE_ARW2:em.NOISE_ARW2 + 3] / iso[em.NOISE_ARW2:em.NOISE_ARW2 + 3],
                       [1.44, 1.44, 0.09])
    assert np.allclose(v[em.NOISE_BG_PSD:em.NOISE_BG_PSD + 3]
                       / iso[em.NOISE_BG_PSD:em.NOISE_BG_PSD + 3], [1.0, 1.0, 0.01])
    assert np.allclose(v[em.NOISE_BA_PSD:em.NOISE_BA_PSD + 3]
                       / iso[em.NOISE_BA_PSD:em.NOISE_BA_PSD + 3], [4.0, 1.0, 1.0])
    # the steady-state bias sigma per axis is the initial one
    P0 = em.initial_covariance(layout, 1.0, 0.1, 0.01, cfg.imu)
    assert np.allclose(np.sqrt(np.diag(P0)[BG]), cfg.imu.gyro_bias_sigma * np.array([1, 1, 0.1]))
    for bad in ("[1.0, 1.0]", "[1.0, -1.0, 1.0]"):
        path.write_text(f"[imu]\ngyro_bias_axis_factors = {bad}\n")
        with pytest.raises(InsprocError, match="gyro_bias_axis_factors"):
            load_config(path)


def _record(name, nu, sigma):
    nis = (nu[:, 0] / sigma) ** 2
    return InnovationRecord(name, ["x"], "m", np.arange(len(nu), dtype=float), nu,
                            np.full((len(nu), 1, 1), sigma ** 2), nis, nis < 15.1)


def test_only_gnss_innovations_are_scored():
    nu = np.random.default_rng(0).normal(0.0, 1.0, (400, 1))
    gnss = {"gnss_pos": _record("gnss_pos", nu, 1.0)}
    # a constraint that the motion contradicts (a false rest while moving) scores nothing
    with_zupt = dict(gnss, zupt=_record("zupt", nu + 15.0, 0.02))
    assert tuning.innovation_loglik(with_zupt, 0.9999)[0] == tuning.innovation_loglik(
        gnss, 0.9999)[0]
    assert tuning.innovation_loglik(with_zupt, 0.9999, scored=None)[0] < -1e4


def test_white_noise_floor_and_unidentified_parameters_keep_their_start():
    """A synthetic likelihood that wants the gyro white noise at a third of what the rest
    period measured, and does not depend on the accelerometer bias at all."""
    nu = np.random.default_rng(4).normal(0.0, 1.0, (600, 1))
    cfg = load_config(None, "industrial")
    cfg.tuning.max_evaluations = 40
    rest_arw = 0.3 * DEG / 60.0

    def evaluate(c):
        # the innovation sigma follows the gyro white noise: best at rest_arw / 3
        return {"gnss_pos": _record("gnss_pos", nu, c.imu.gyro_arw / (rest_arw / 3.0)),
                "gnss_vel": _record("gnss_vel", nu, c.gnss.vel_sigma_scale)}

    alignment = SimpleNamespace(window=None, gyro_arw_rad_sqrt_s=rest_arw,
                                accel_vrw_m_s_sqrt_s=None)
    tuned, report = tuning.identify(evaluate, cfg, alignment)
    p = report["parameters"]
    assert tuned.imu.gyro_arw == pytest.approx(rest_arw)  # held at the rest period's floor
    assert p["gyro_arw_deg_sqrt_h"]["floor"] == pytest.approx(0.3)
    assert tuned.imu.accel_bias_sigma == cfg.imu.accel_bias_sigma  # flat: left at its start
    assert not p["accel_bias_sigma_mg"]["identified"]
    assert tuned.gnss.vel_sigma_scale == pytest.approx(1.0, rel=0.1)


def test_slow_rover_tuned_holds_its_yaw_honestly():
    """0.3 m/s from the first sample, never at rest: the rest detector takes straights for
    rest periods, and their ZUPTs once decided the identified model (yaw 15 deg off, 3 deg
    sigma). The default run must be no worse than the preset (the simulation's own model)."""
    log = sim.simulate(sim.slow_rover(240.0), preset_imu("consumer"), imu_rate_hz=200.0,
                       gnss_rate_hz=10.0, seed=0)
    runs = {tune: solve(log, load_config(None, None), SolveOptions(tune=tune))
            for tune in (False, True)}
    yaw = {}
    for tune, r in runs.items():
        sol = r.smoothed
        idx = np.clip(np.searchsorted(log.truth.time_s, sol.time_s), 0, len(log.truth.time_s) - 1)
        err = (sol.euler[:, 2] - log.truth.euler[idx, 2] + np.pi) % (2 * np.pi) - np.pi
        yaw[tune] = (math.degrees(math.sqrt(np.mean(err ** 2))),
                     np.mean(np.abs(err) < 2.0 * sol.euler_sigma[:, 2]))
    assert yaw[True][0] < 1.2 * yaw[False][0] + 0.1, yaw
    assert yaw[True][1] > 0.85, yaw
    assert "noise_model" in runs[True].stats


def test_realignment_keeps_an_in_motion_alignment_it_only_ties():
    """Redone without a rest, same heading source, a near-tie in yaw sigma: the first
    alignment (epoch and heading) stays; a rest alignment or a clearly better heading is taken."""
    from insproc.pipeline import keeps_first_alignment

    def al(sigma_deg, stationary=False, source="course"):
        return SimpleNamespace(stationary=stationary, heading_source=source,
                               euler_sigma=np.radians([1.0, 1.0, sigma_deg]))

    assert keeps_first_alignment(al(10.66), al(10.56))
    assert not keeps_first_alignment(al(10.66), al(3.0))
    assert not keeps_first_alignment(al(10.66), al(10.56, source="magnetometer"))
    assert not keeps_first_alignment(al(0.5, stationary=True), al(0.5, stationary=True))
