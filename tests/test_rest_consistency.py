"""Issue 11, consistency at rest: what a stationary alignment knows and what the ZUPT/ZARU
updates may claim on top of it.

- The alignment's attitude and bias errors are correlated (levelling makes the tilt error the
  horizontal accelerometer bias over g; the gyro bias carries the attitude error through the
  Earth rate; both biases drift from the window's start to its mean): the filter's initial
  covariance must say so, or the first updates at rest "split" what the alignment could not
  (a consumer IMU learned its heading from 10 to 6 deg while standing still).
- On a sway-free simulated rest the ZUPT's noise is what the accelerometer's white noise and
  bias drift do not explain (nothing): its NIS and whiteness then pass; with the former fixed
  2 mm/s floor the NIS was 0.28 of its dimension and the innovations correlated at 0.7.
- The ZARU's noise is the white scatter of its window means, not their drift over a rest.
"""

import dataclasses
import math

import numpy as np

from insproc import sim
from insproc.chisquare import chi2
from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import error_model
from insproc.estimation import gnss_error_model as gem
from insproc.estimation.aiding import stationary_updates
from insproc.estimation.align import align
from insproc.estimation.rest_prior import correlate_rest_alignment
from insproc.estimation.state_index import ATT, BA, BG
from insproc.nav.attitude import rotation_from_euler

from .rest_drive import rest_drive_diagnosis

CONSUMER = IMU_PRESETS["consumer"]


def _start_errors(seed):
    """(error vector [psi, db_a, db_g] at the filter start, diagonal P0 block, correlated P0
    block) of a stationary alignment on a simulated 60 s rest."""
    log = sim.simulate(sim.stationary(60.0), CONSUMER, imu_rate_hz=100.0, gnss_rate_hz=5.0,
                       seed=seed)
    true_yaw = log.truth.euler[0, 2]
    al = align(log, CONSUMER, initial_yaw=true_yaw + math.radians(5.0),
               initial_yaw_sigma=math.radians(10.0))
    assert al.stationary and al.window is not None
    k = int(np.searchsorted(log.imu.time_s, al.window[0]))
    e = rotation_from_euler(al.euler).as_matrix() @ rotation_from_euler(
        log.truth.euler[k]).as_matrix().T  # I + [psi x]
    psi = 0.5 * np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    x = np.concatenate([psi, al.accel_bias - log.metadata["true_accel_bias"][k],
                        al.gyro_bias - log.metadata["true_gyro_bias"][k]])
    level = max(al.euler_sigma[:2])
    p0 = error_model.initial_covariance(error_model.StateLayout(), 1.0, 0.05,
                                        np.array([level, level, al.euler_sigma[2]]), CONSUMER,
                                        al.accel_bias_sigma, al.gyro_bias_sigma)
    pc = correlate_rest_alignment(p0, al.euler, log.truth.lla[k, 0], log.truth.lla[k, 2],
                                  CONSUMER, al.window[1] - al.window[0])
    idx = np.r_[np.arange(ATT.start, ATT.stop), np.arange(BA.start, BA.stop),
                np.arange(BG.start, BG.stop)]
    return x, p0[np.ix_(idx, idx)], pc[np.ix_(idx, idx)]


def test_the_start_covariance_of_a_rest_alignment_holds_its_errors():
    nees_diag, nees_corr = [], []
    for seed in range(6):
        x, p_diag, p_corr = _start_errors(seed)
        assert np.all(np.linalg.eigvalsh(p_corr) > 0)
        # the sigmas the alignment reports are kept (the biases' grow by their drift)
        assert np.allclose(np.diag(p_corr)[:3], np.diag(p_diag)[:3], rtol=0.15)
        nees_diag.append(x @ np.linalg.solve(p_diag, x))
        nees_corr.append(x @ np.linalg.solve(p_corr, x))
    lo, hi = chi2.ppf([0.005, 0.995], 9 * 6) / 6
    assert lo < np.mean(nees_corr) < hi, nees_corr  # measured 8.6 over 8 seeds
    assert np.mean(nees_diag) > 20 * hi, nees_diag  # the diagonal one: about 2000


def test_zupt_and_zaru_pass_nis_and_whiteness_on_a_quiet_rest():
    d, result = rest_drive_diagnosis(CONSUMER)
    rest = result.stats["aiding"]["rest_noise"]
    assert rest["zupt"]["identified"] and max(rest["zupt"]["scatter"]) < rest["zupt"]["floor"]
    checks = {(c["section"], c["name"]): c for c in d["checks"]}
    for sec in ("zupt", "zaru"):
        for name in ("NIS mean", "NIS over time", "whiteness"):
            c = checks[(sec, name)]
            assert c["verdict"] == "pass", c


def test_zaru_noise_is_the_white_scatter_not_the_bias_drift():
    log = sim.simulate(sim.stationary(60.0), CONSUMER, imu_rate_hz=200.0, gnss_rate_hz=5.0,
                       seed=5, bias_drift=False)
    imu = log.imu
    # a bias wandering by 0.3 deg/s over the minute (a consumer gyro warming up)
    gyro = imu.gyro.copy()
    ramp = math.radians(0.3) * (imu.time_s - imu.time_s[0]) / 60.0
    gyro[:, 0] += ramp * (imu.sample_intervals() if imu.increments else 1.0)
    drifting = dataclasses.replace(imu, gyro=gyro)
    cfg = load_config(None, "consumer").aiding
    meas = stationary_updates(drifting, [(0.0, 60.0)], cfg, CONSUMER.gyro_arw)
    _, rep = gem.identify_rest_noise(meas, drifting, 0.2, imu_model=CONSUMER)
    arw = CONSUMER.gyro_arw / math.sqrt(0.2)
    assert np.allclose(rep["zaru"]["scatter"], arw, rtol=0.2), rep["zaru"]
    # the scatter about the rest's mean would have counted the ramp (0.3 deg/s / sqrt(12))
    about_mean = np.std(meas[1].values[:, 0])
    assert about_mean > 3 * arw


def test_zupt_sway_leaves_out_the_accelerometer_bias_drift():
    log = sim.simulate(sim.stationary(60.0), CONSUMER, imu_rate_hz=200.0, gnss_rate_hz=5.0,
                       seed=5)
    cfg = load_config(None, "consumer").aiding
    meas = stationary_updates(log.imu, [(0.0, 60.0)], cfg, CONSUMER.gyro_arw)
    _, without = gem.identify_rest_noise(meas, log.imu, 0.2)
    meas = stationary_updates(log.imu, [(0.0, 60.0)], cfg, CONSUMER.gyro_arw)
    _, with_model = gem.identify_rest_noise(meas, log.imu, 0.2, imu_model=CONSUMER)
    # nothing sways: without the bias model the drift's wobble passes for sway
    drift_as_sway, left = without["zupt"]["scatter"][0], with_model["zupt"]["scatter"][0]
    assert drift_as_sway > 0.5 * with_model["zupt"]["floor"] and drift_as_sway > 3 * left
    assert max(with_model["zupt"]["scatter"]) < with_model["zupt"]["floor"]
    assert np.allclose(with_model["zupt"]["sigma"], with_model["zupt"]["floor"])


def test_a_receiver_that_overstates_its_sigma_does_not_turn_a_descent_into_rest(monkeypatch):
    """PX4 SITL reports 0.25 m/s per axis while its fixes read 0.00 at rest: three of those
    sigmas (1.3 m/s in 3D) let the last half second of a 0.73 m/s descent pass for rest, to
    an IMU that (noise-free, constant velocity) cannot tell either. The fixes' own scatter
    is the noise to compare with."""
    from insproc.estimation import stationary as st

    log = sim.simulate(sim.stationary(60.0), CONSUMER, imu_rate_hz=100.0, gnss_rate_hz=10.0,
                       seed=3)
    g = log.gnss
    rng = np.random.default_rng(0)
    g.vel_ned = rng.normal(0.0, 0.01, g.lla.shape)
    g.vel_sigma_ned = np.full(g.lla.shape, 0.25)
    g.vel_ned[(g.time_s >= 20.0) & (g.time_s < 30.0), 2] += 0.73  # descending, touchdown at 30
    assert np.allclose(st.observed_velocity_noise(g.vel_ned), st.MIN_OBSERVED_VEL_NOISE)

    def rest_after_touchdown():
        periods = st.detect_stationary(log.imu, g)
        return min(p.start_s for p in periods if p.end_s > 40.0), periods

    start, periods = rest_after_touchdown()
    assert start >= 29.9, [(p.start_s, p.end_s) for p in periods]
    assert not any(p.start_s < 29.0 and p.end_s > 21.0 for p in periods)
    # with the reported sigma instead, the rest began before the touchdown
    monkeypatch.setattr(st, "observed_velocity_noise", lambda v: np.full(3, np.inf))
    assert rest_after_touchdown()[0] < 29.9
