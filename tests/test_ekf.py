"""Forward filter and smoother against truth: Monte Carlo consistency, gating, smoothing gain."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from insproc.config import IMU_PRESETS
from insproc.estimation import ekf, smoother
from insproc.estimation import error_model as em
from insproc.estimation.measurements import GnssPosition, GnssVelocity
from insproc.nav import attitude, earth

LLA0 = np.array([np.radians(47.4), np.radians(8.5), 500.0])
IMU = dataclasses.replace(IMU_PRESETS["industrial"], gyro_bias_tau_s=np.inf,
                          accel_bias_tau_s=np.inf)


def stationary_case(rng, duration=120.0, fs=100.0, gnss_hz=5.0, pos_sigma=(1.0, 1.0, 2.0),
                    vel_sigma=0.1, att_sigma=np.radians([0.5, 0.5, 2.0]), jumps=()):
    """IMU at rest with random (consistent with the filter's prior) biases, attitude error,
    noise; GNSS with white noise. Returns what the filter needs and the truth."""
    euler = np.radians([1.0, -2.0, 30.0])
    c = attitude.rotation_from_euler(euler).as_matrix()
    ba = rng.normal(0, IMU.accel_bias_sigma, 3)
    bg = rng.normal(0, IMU.gyro_bias_sigma, 3)
    n = int(duration * fs)
    dt = np.full(n, 1.0 / fs)
    t = np.arange(1, n + 1) / fs
    f_b = c.T @ [0, 0, -earth.gravity(LLA0[0], LLA0[2])] + ba
    w_b = c.T @ earth.earth_rate_ned(LLA0[0]) + bg
    dth = w_b * dt[:, None] + rng.normal(0, IMU.gyro_arw * np.sqrt(1 / fs), (n, 3))
    dv = f_b * dt[:, None] + rng.normal(0, IMU.accel_vrw * np.sqrt(1 / fs), (n, 3))
    tg = np.arange(0.1, duration, 1.0 / gnss_hz)
    m = len(tg)
    ps = np.tile(pos_sigma, (m, 1))
    ned = rng.normal(0, 1, (m, 3)) * ps
    for tj, offset in jumps:
        ned[np.argmin(np.abs(tg - tj))] += offset
    vs = np.full((m, 3), vel_sigma)
    meas = [GnssPosition(tg, earth.ned_to_lla(ned, LLA0), ps, np.zeros(3)),
            GnssVelocity(tg, rng.normal(0, 1, (m, 3)) * vs, vs, np.zeros(3))]
    layout = em.StateLayout()
    pos0_sigma = np.array([2.0, 2.0, 3.0])
    P0 = em.initial_covariance(layout, pos0_sigma, 0.1, att_sigma, IMU)
    # the initial error is drawn from P0, so the filter's prior is honest
    psi0 = rng.normal(0, 1, 3) * att_sigma
    q0 = attitude.quat_from_rotation(Rotation.from_rotvec(psi0) *
                                     attitude.rotation_from_euler(euler))
    pos0 = earth.ned_to_lla(rng.normal(0, 1, 3) * pos0_sigma, LLA0)
    init = ekf.InitialState(0.0, pos0, rng.normal(0, 0.1, 3), q0, P0)
    truth = dict(euler=euler, ba=ba, bg=bg)
    return t, dt, dth, dv, init, meas, layout, truth


def run_case(case, output_rate=5.0, smooth=True):
    t, dt, dth, dv, init, meas, layout, truth = case
    run = ekf.run_forward(t, dt, dth, dv, init, meas, layout, em.noise_vector(IMU, layout),
                          np.arange(0.0, t[-1], 1.0 / output_rate))
    sel = np.flatnonzero(run.is_output)
    st = run.store
    fwd = (np.array(st.nav[sel]), np.array(st.corr[sel]), np.array(st.p_post[sel]))
    sm = smoother.smooth(run) if smooth else None
    return run, sel, fwd, sm


def error_state(nav, corr, truth):
    """Estimate-minus-truth error state (15) at each row."""
    n = len(nav)
    e = np.zeros((n, 15))
    e[:, 0:3] = earth.lla_difference_ned(nav[:, 0:3], np.tile(LLA0, (n, 1)))
    e[:, 3:6] = nav[:, 3:6]
    r_est = attitude.rotation_from_quat(nav[:, 6:10])
    r_true = attitude.rotation_from_euler(np.tile(truth["euler"], (n, 1)))
    e[:, 6:9] = (r_est * r_true.inv()).as_rotvec()
    e[:, 9:12] = corr[:, 0:3] - truth["ba"]
    e[:, 12:15] = corr[:, 3:6] - truth["bg"]
    return e


def nees(e, P):
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)


def test_monte_carlo_nees_forward_and_smoothed_inside_chi_square_bounds():
    rng = np.random.default_rng(7)
    runs, picks = 25, [5, 100, 300, -1]
    f_nees, s_nees = [], []
    for _ in range(runs):
        case = stationary_case(rng, duration=80.0)
        run, sel, (nav, corr, P), (nav_s, corr_s, _, P_s) = run_case(case)
        truth = case[-1]
        f_nees.append(nees(error_state(nav, corr, truth), P[:, :15, :15])[picks])
        s_nees.append(nees(error_state(nav_s, corr_s, truth), P_s[:, :15, :15])[picks])
    lo, hi = chi2.ppf([0.005, 0.995], runs * 15) / runs
    for label, values in (("forward", f_nees), ("smoothed", s_nees)):
        mean = np.mean(values, axis=0)
        assert np.all((mean > lo) & (mean < hi)), (label, mean, lo, hi)


def test_gate_rejects_injected_gnss_jumps_and_nothing_else():
    rng = np.random.default_rng(3)
    jumps = [(20.0, [30.0, 0.0, 0.0]), (40.0, [0.0, -15.0, 5.0]), (60.0, [0.0, 0.0, 25.0])]
    case = stationary_case(rng, duration=80.0, jumps=jumps)
    run, *_ = run_case(case, smooth=False)
    rec = run.innovations["gnss_pos"]
    rejected = rec.time_s[~rec.accepted]
    assert len(rejected) == 3
    for (tj, _), tr in zip(jumps, rejected):
        assert tr == pytest.approx(tj, abs=0.11)
    assert run.stats["updates"]["gnss_pos"]["rejected"] == 3
    # velocities were not disturbed: at a 0.9999 gate only chance rejections (well under 1%)
    assert (~run.innovations["gnss_vel"].accepted).mean() < 0.01


def test_smoother_beats_forward_filter_at_the_start():
    rng = np.random.default_rng(11)
    case = stationary_case(rng, duration=60.0)
    run, sel, (nav, corr, P), (nav_s, corr_s, _, P_s) = run_case(case)
    truth = case[-1]
    e_f = error_state(nav, corr, truth)
    e_s = error_state(nav_s, corr_s, truth)
    first = slice(0, 25)  # the first 5 s, before the forward filter has converged
    assert np.sqrt((e_s[first, 0:3] ** 2).mean()) < 0.6 * np.sqrt((e_f[first, 0:3] ** 2).mean())
    # and its covariance says so: smoothed sigmas never exceed forward ones
    assert np.all(np.einsum("nii->ni", P_s) <= np.einsum("nii->ni", P) * (1 + 1e-9) + 1e-18)


def test_lower_rate_covariance_propagation_costs_no_accuracy():
    """Propagating P every 50 ms instead of every IMU sample changes nothing that matters."""
    rng = np.random.default_rng(5)
    case = stationary_case(rng, duration=60.0)
    t, dt, dth, dv, init, meas, layout, truth = case
    noise = em.noise_vector(IMU, layout)
    results = []
    for step in (0.05, 0.0):  # 0.0: every sample
        run = ekf.run_forward(t, dt, dth, dv, init, meas, layout, noise, np.arange(0, 60, 1.0),
                              max_step=step)
        sel = np.flatnonzero(run.is_output)
        results.append((np.array(run.store.nav[sel]), np.array(run.store.p_post[sel])))
    (nav_a, p_a), (nav_b, p_b) = results
    sig_a, sig_b = np.sqrt(np.einsum("nii->ni", p_a)), np.sqrt(np.einsum("nii->ni", p_b))
    assert np.allclose(sig_a, sig_b, rtol=0.02)
    pos_diff = earth.lla_difference_ned(nav_a[:, :3], nav_b[:, :3])
    assert np.abs(pos_diff).max() < 0.02 * sig_b[:, 0:3].min()


def test_epoch_store_on_disk_gives_the_same_answer():
    rng = np.random.default_rng(2)
    t, dt, dth, dv, init, meas, layout, truth = stationary_case(rng, duration=20.0)
    noise = em.noise_vector(IMU, layout)
    out = []
    for in_memory in (True, False):
        run = ekf.run_forward(t, dt, dth, dv, init, meas, layout, noise, np.arange(0, 20, 0.5),
                              in_memory=in_memory)
        assert run.store.on_disk is (not in_memory)
        nav, corr, aux, P = smoother.smooth(run)
        run.store.close()
        out.append((nav, P))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


def test_filter_reacquires_after_a_persistent_gnss_step_and_smoother_stays_sane():
    """A receiver that jumps 40 m and stays there: the gate first rejects; GNSS velocity keeps
    passing, so the filter takes the step for the receiver's (multipath) for the vouched
    re-acquisition time (30 s), then widens its covariance and follows the GNSS again, and
    neither pass loses its attitude (the real copter log in test_cli_solve.py checks the
    smoother across re-acquisitions against the onboard EKF)."""
    rng = np.random.default_rng(4)
    t, dt, dth, dv, init, meas, layout, truth = stationary_case(rng, duration=90.0)
    pos = meas[0]
    step = pos.time_s >= 30.0
    pos.values[step] = earth.ned_to_lla(np.array([40.0, 0.0, 0.0]), LLA0)  # noise-free step
    run, sel, (nav, corr, P), (nav_s, corr_s, _, P_s) = run_case(
        (t, dt, dth, dv, init, meas, layout, truth))
    u = run.stats["updates"]["gnss_pos"]
    assert u["reacquired"] >= 1
    rec = run.innovations["gnss_pos"]
    assert not rec.accepted[(rec.time_s > 30.0) & (rec.time_s < 59.0)].any()
    late = rec.time_s > 65.0
    assert rec.accepted[late].all()  # following the receiver again, not rejecting forever
    north = earth.lla_difference_ned(nav[:, :3], np.tile(LLA0, (len(nav), 1)))[:, 0]
    assert north[-1] == pytest.approx(40.0, abs=1.0)
    for n, P_ in ((nav, P), (nav_s, P_s)):
        e = error_state(n, corr, truth)[:, 6:8]  # roll/pitch part of psi
        sig = np.sqrt(np.einsum("nii->ni", P_[:, 6:8, 6:8]))
        assert np.all(np.abs(e) < 5 * sig + np.radians(0.05))
