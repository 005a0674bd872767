"""NEES per block (position, velocity, attitude, accelerometer bias, gyro bias) in a case whose
covariance is driven by the process noise Q, so that a wrong Q shows.

With precise GNSS all the time, the covariance is mostly set by the measurement noise and
doubling Q barely moves the NEES (at rest the gyro-bias NEES went 3.09 -> 2.18, inside its
bounds). Here a consumer-grade IMU (the ``consumer`` preset, whose bias drift over 30 s is about
half its steady-state sigma) drives laps on precise GNSS and then through a 30 s outage: at the
end of the outage every block's covariance is almost all propagated process noise, so its NEES
scales as 1/factor when the filter's Q is scaled by a factor. The true Q must pass the
chi-square bounds, a doubled or a halved Q must fail them, block by block.
"""

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from insproc import sim
from insproc.config import IMU_PRESETS, Config
from insproc.estimation import ekf
from insproc.estimation import error_model as em
from insproc.estimation import state_index as si
from insproc.nav import attitude, earth
from insproc.nav.strapdown import imu_increments
from insproc.pipeline import gnss_measurements

from .test_ekf_motion import error_state

IMU = dataclasses.replace(IMU_PRESETS["consumer"])
OUTAGE = (60.0, 30.0)  #: start, duration s
RUNS = 60
Q_FACTORS = (0.5, 1.0, 2.0)
#: the white-noise densities of Q (the bias correlation times stay as they are)
PSD = [first + axis for first in (si.NOISE_VRW2, si.NOISE_ARW2, si.NOISE_BA_PSD, si.NOISE_BG_PSD)
       for axis in range(3)]  # each density has one entry per body axis
BLOCKS = {"position": si.POS, "velocity": si.VEL, "attitude": si.ATT,
          "accel bias": si.BA, "gyro bias": si.BG}


def block_nees(seed, outage=OUTAGE, q_factors=Q_FACTORS, policies=None):
    """NEES of each block, for each Q factor, just before the outage and at its end:
    ``{factor: (n_blocks, 2)}`` (``outage``: start, duration s; ``policies``: the filter's,
    None for the defaults)."""
    rng = np.random.default_rng(seed)
    end = outage[0] + outage[1]
    log = sim.simulate(sim.racetrack(end + 1.0, wait_s=10.0, speed=12.0), IMU,
                       imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=rng,
                       gnss=sim.GnssModel(pos_sigma_m=(0.3, 0.3, 0.6), vel_sigma_m_s=(0.05,) * 3,
                                          outages=[outage]))
    layout = em.StateLayout()
    t, dt, dth, dv = imu_increments(log.imu)
    # start at an IMU sample, from the truth perturbed by a draw from the prior covariance
    tr, k0 = log.truth, 200
    att_sigma = np.radians([0.5, 0.5, 3.0])
    pos_sigma, vel_sigma = np.array([0.5, 0.5, 1.0]), 0.1
    P0 = em.initial_covariance(layout, pos_sigma, vel_sigma, att_sigma, IMU)
    q0 = attitude.quat_from_rotation(Rotation.from_rotvec(rng.normal(0, 1, 3) * att_sigma)
                                     * attitude.rotation_from_euler(tr.euler[k0]))
    init = ekf.InitialState(float(t[k0]), earth.ned_to_lla(rng.normal(0, 1, 3) * pos_sigma,
                                                           tr.lla[k0]),
                            tr.vel_ned[k0] + rng.normal(0, vel_sigma, 3), q0, P0)
    meas = gnss_measurements(log.gnss, Config(imu=IMU), [])
    out = {}
    for factor in q_factors:
        noise = em.noise_vector(IMU, layout)
        noise[PSD] *= factor
        kw = {} if policies is None else {"policies": policies}
        with ekf.run_forward(t, dt, dth, dv, init, meas, layout, noise,
                             np.array([outage[0] - 0.1, end - 0.1]), **kw) as run:
            sel = np.flatnonzero(run.is_output)
            nav, corr = np.array(run.store.nav[sel]), np.array(run.store.corr[sel])
            P = np.array(run.store.p_post[sel])
            idx = run.epoch_index[sel]
        truth = dict(lla=tr.lla[idx], euler=tr.euler[idx], vel=tr.vel_ned[idx],
                     ba=log.metadata["true_accel_bias"][idx],
                     bg=log.metadata["true_gyro_bias"][idx])
        e = error_state(nav, corr, truth)
        out[factor] = np.array([np.einsum("ni,nij,nj->n", e[:, b], np.linalg.inv(P[:, b, b]),
                                          e[:, b]) for b in BLOCKS.values()])
    return out


def test_block_nees_passes_with_the_true_q_and_fails_with_a_doubled_or_halved_q():
    per_run = [block_nees(seed) for seed in range(RUNS)]
    mean = {f: np.mean([r[f] for r in per_run], axis=0) for f in Q_FACTORS}
    lo, hi = chi2.ppf([0.005, 0.995], RUNS * 3) / RUNS
    report = {f: dict(zip(BLOCKS, np.round(m[:, 1], 2))) for f, m in mean.items()}
    # the true Q: consistent before the outage (measurement-dominated) and at its end
    assert np.all((mean[1.0] > lo) & (mean[1.0] < hi)), (report, mean[1.0][:, 0], lo, hi)
    # at the end of the outage the covariance is Q's: doubling it halves every block's NEES,
    # halving it doubles it, and both leave the bounds
    assert np.all(mean[2.0][:, 1] < lo), (report, lo)
    assert np.all(mean[0.5][:, 1] > hi), (report, hi)
