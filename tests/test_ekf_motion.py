"""The filter on simulated driving with known truth: Monte Carlo NEES in motion, GNSS-outage
drift against the covariance, smoothing gain across the outage."""

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from insproc import sim
from insproc.config import IMU_PRESETS, Config
from insproc.estimation import ekf, smoother
from insproc.estimation import error_model as em
from insproc.nav import attitude, earth
from insproc.nav.strapdown import imu_increments
from insproc.pipeline import gnss_measurements

IMU = dataclasses.replace(IMU_PRESETS["industrial"])
OUTAGE = (80.0, 30.0)


def simulated_run(seed, duration=150.0, outage=OUTAGE):
    rng = np.random.default_rng(seed)
    traj = sim.racetrack(duration, wait_s=10.0, speed=12.0)
    log = sim.simulate(traj, IMU, imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=rng,
                       gnss=sim.GnssModel(pos_sigma_m=(1.0, 1.0, 2.0), vel_sigma_m_s=(0.1,) * 3,
                                          time_offset_s=0.03, outages=[outage]))
    cfg = Config(imu=IMU)
    layout = em.StateLayout()
    t, dt, dth, dv = imu_increments(log.imu)
    # start at an IMU sample, from the truth perturbed by a draw from the prior covariance
    k0 = 200
    att_sigma = np.radians([0.3, 0.3, 2.0])
    pos_sigma, vel_sigma = np.array([1.5, 1.5, 3.0]), 0.1
    P0 = em.initial_covariance(layout, pos_sigma, vel_sigma, att_sigma, IMU)
    tr = log.truth
    q0 = attitude.quat_from_rotation(Rotation.from_rotvec(rng.normal(0, 1, 3) * att_sigma)
                                     * attitude.rotation_from_euler(tr.euler[k0]))
    init = ekf.InitialState(
        float(t[k0]), earth.ned_to_lla(rng.normal(0, 1, 3) * pos_sigma, tr.lla[k0]),
        tr.vel_ned[k0] + rng.normal(0, vel_sigma, 3), q0, P0)
    run = ekf.run_forward(t, dt, dth, dv, init, gnss_measurements(log.gnss, cfg, []), layout,
                          em.noise_vector(IMU, layout), np.arange(t[k0], t[-1], 0.5))
    sel = np.flatnonzero(run.is_output)
    st = run.store
    forward = (np.array(st.nav[sel]), np.array(st.corr[sel]), np.array(st.p_post[sel]))
    smoothed = smoother.smooth(run)
    idx = run.epoch_index[sel]
    truth = dict(lla=tr.lla[idx], euler=tr.euler[idx], vel=tr.vel_ned[idx],
                 ba=log.metadata["true_accel_bias"][idx], bg=log.metadata["true_gyro_bias"][idx])
    return run.epoch_time_s[sel], forward, smoothed[0:2] + (smoothed[3],), truth


def error_state(nav, corr, truth):
    e = np.zeros((len(nav), 15))
    e[:, 0:3] = earth.lla_difference_ned(nav[:, 0:3], truth["lla"])
    e[:, 3:6] = nav[:, 3:6] - truth["vel"]
    e[:, 6:9] = (attitude.rotation_from_quat(nav[:, 6:10])
                 * attitude.rotation_from_euler(truth["euler"]).inv()).as_rotvec()
    e[:, 9:12] = corr[:, 0:3] - truth["ba"]
    e[:, 12:15] = corr[:, 3:6] - truth["bg"]
    return e


def test_driving_monte_carlo_consistency_and_outage_drift():
    runs = 12
    nees_f, nees_s, out_f, out_s = [], [], [], []
    rms_f, rms_s = [], []
    for seed in range(runs):
        t, (nav, corr, P), (nav_s, corr_s, P_s), truth = simulated_run(seed)
        ef, es = error_state(nav, corr, truth), error_state(nav_s, corr_s, truth)
        picks = [np.searchsorted(t, x) for x in (30.0, 60.0, OUTAGE[0] + OUTAGE[1] - 0.5, 140.0)]
        nees_f.append(np.einsum("ni,nij,nj->n", ef, np.linalg.inv(P[:, :15, :15]), ef)[picks])
        nees_s.append(np.einsum("ni,nij,nj->n", es, np.linalg.inv(P_s[:, :15, :15]), es)[picks])
        end = picks[2]
        out_f.append(ef[end, 0:2] ** 2 / np.diag(P[end])[0:2])
        out_s.append(es[end, 0:2] ** 2 / np.diag(P_s[end])[0:2])
        inside = (t > OUTAGE[0]) & (t < OUTAGE[0] + OUTAGE[1])
        rms_f.append(np.sqrt((ef[inside, 0:2] ** 2).sum(1).mean()))
        rms_s.append(np.sqrt((es[inside, 0:2] ** 2).sum(1).mean()))
    lo, hi = chi2.ppf([0.005, 0.995], runs * 15) / runs
    for label, values in (("forward", nees_f), ("smoothed", nees_s)):
        mean = np.mean(values, axis=0)
        assert np.all((mean > lo) & (mean < hi)), (label, mean, lo, hi)
    # horizontal drift at the end of the 30 s outage is what the covariance predicts
    lo2, hi2 = chi2.ppf([0.005, 0.995], runs * 2) / (runs * 2)
    for label, values in (("forward", out_f), ("smoothed", out_s)):
        ratio = float(np.mean(values))
        assert lo2 < ratio < hi2, (label, ratio, lo2, hi2)
    # the smoother bridges the outage from both ends: much smaller error inside it
    assert np.mean(rms_s) < 0.5 * np.mean(rms_f), (np.mean(rms_s), np.mean(rms_f))


def test_scale_factor_states_are_consistent_and_the_turns_reveal_the_gyro_z_scale():
    """Optional scale-factor states: estimates within 3 sigma of the simulated scale errors,
    and the laps' turns (yaw rate) make the gyro z scale observable."""
    cfg = Config(imu=dataclasses.replace(IMU_PRESETS["industrial"], estimate_scale_factors=True,
                                         gyro_scale_sigma=2e-3, accel_scale_sigma=2e-3))
    layout = em.StateLayout(scale_factors=True)
    for seed in (11, 12):
        log = sim.simulate(sim.racetrack(300.0, wait_s=10.0), cfg.imu, imu_rate_hz=100.0,
                           gnss_rate_hz=5.0, seed=seed, scale_factors=True,
                           gnss=sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0),
                                              vel_sigma_m_s=(0.05, 0.05, 0.1)))
        t, dt, dth, dv = imu_increments(log.imu)
        tr, k0 = log.truth, 200
        P0 = em.initial_covariance(layout, 0.5, 0.05, np.radians([0.2, 0.2, 1.0]), cfg.imu)
        init = ekf.InitialState(float(t[k0]), tr.lla[k0], tr.vel_ned[k0],
                                attitude.quat_from_euler(tr.euler[k0]), P0)
        run = ekf.run_forward(t, dt, dth, dv, init, gnss_measurements(log.gnss, cfg, []),
                              layout, em.noise_vector(cfg.imu, layout), np.array([t[-1]]))
        last = np.flatnonzero(run.is_output)[-1]
        corr = np.array(run.store.corr[last])
        sig = np.sqrt(np.diag(np.array(run.store.p_post[last])))
        est = np.concatenate([corr[6:9], corr[9:12]])  # accel then gyro scale
        true = np.concatenate([log.metadata["true_accel_scale"],
                               log.metadata["true_gyro_scale"]])
        sigma = np.concatenate([sig[em.SA], sig[em.SG]])
        assert np.all(np.abs(est - true) < 3 * sigma + 1e-6), (seed, est, true, sigma)
        assert sig[em.SG][2] < 0.5 * cfg.imu.gyro_scale_sigma
        run.store.close()
