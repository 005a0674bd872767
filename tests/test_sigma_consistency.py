"""The attitude sigmas the solution reports are those of its errors (issue 11: 2-sigma fractions
in 85-99.5 %), on a Monte Carlo of short simulated drives given the true IMU model.

One run is no test of that: its attitude errors are correlated over minutes (a 600 s drive has
a few independent yaw errors at most), so even a consistent filter puts a single run's yaw
fraction outside 85-99.5 % in about half the runs (benchmarks/sigma_consistency.py shows the
spread). Pooled over seeds the fractions and the mean squared error/sigma (the NEES of each
angle, 1 when consistent) are a test.

The consumer IMU is the case that failed: the velocity corrections of every GNSS update were
fed into the specific force of the dynamics as impulses (policy ``force_impulse``), i.e. as
accelerations that did not happen, from which the filter learned a heading it did not have:
yaw NEES 3.5 forward and 5.8 smoothed here (2.5 and 3.4 over 24 seeds of 600 s), smoothed yaw
fraction 85.7 %. The impulse now applies at rest only, where the ZUPT pins the corrected
trajectory to the truth.

The position sigmas with a receiver whose errors are correlated over a minute (issue 11 asks
for white and correlated GNSS errors): the GNSS error model had left the slow share out when
its correlation time sat at the longest the log's stretches can show, or below three jackknife
sigmas, and the filter averaged it down as white noise (smoothed position NEES 19-28).
"""

import dataclasses

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.pipeline import SolveOptions, solve

from .tuning_grid import errors

SEEDS = range(6)
DURATION_S = 240.0
#: 60 s GNSS outages every 180 s from 120 s (one in a 240 s drive)
OUTAGES = [(120.0, 60.0, 180.0)]


@pytest.fixture(scope="module")
def attitude_scores():
    """Per solution (forward, smoothed): the per-seed mean of (error / sigma)^2 and 2-sigma
    fraction of roll, pitch and yaw after the first 30 s, ``(seeds, 3)`` each."""
    model = IMU_PRESETS["consumer"]
    z2 = {"forward": [], "smoothed": []}
    frac = {"forward": [], "smoothed": []}
    for seed in SEEDS:
        log = sim.simulate(sim.racetrack(DURATION_S, wait_s=30.0), model, imu_rate_hz=100.0,
                           gnss_rate_hz=5.0, seed=seed)
        cfg = load_config(None, None)
        cfg.imu = dataclasses.replace(model)
        result = solve(log, cfg, SolveOptions(gnss_outages=OUTAGES))
        for label in z2:
            err, sig = errors(log, getattr(result, label))["att"]
            z2[label].append(np.mean((err / sig) ** 2, axis=0))
            frac[label].append(np.mean(np.abs(err) < 2.0 * sig, axis=0))
    return {label: (np.array(z2[label]), np.array(frac[label])) for label in z2}


@pytest.mark.parametrize("label", ["forward", "smoothed"])
def test_attitude_two_sigma_fractions_pooled_over_seeds_lie_in_85_to_99_5_percent(
        attitude_scores, label):
    _, frac = attitude_scores[label]
    pooled = frac.mean(axis=0)
    assert np.all((pooled > 0.85) & (pooled < 0.995)), (label, np.round(100 * pooled, 1))


@pytest.mark.parametrize("label", ["forward", "smoothed"])
def test_attitude_nees_per_angle_is_near_one(attitude_scores, label):
    """Mean (error / sigma)^2 per angle over the seeds: 1 when the sigmas are right; 0.5-2 leaves
    room for the few independent errors per run (the yaw's was 3.5 forward, 5.8 smoothed)."""
    z2, _ = attitude_scores[label]
    nees = z2.mean(axis=0)
    assert np.all((nees > 0.5) & (nees < 2.0)), (label, np.round(nees, 2),
                                                 np.round(z2[:, 2], 2))


# ---- position sigmas with a receiver whose errors are correlated over a minute ---------------

#: a receiver with 1.5 m / 60 s Gauss-Markov position errors on top of the white ones, and 60 s
#: GNSS outages every 180 s: the outages cut the fixes into 120 s stretches, so the longest
#: correlation time the log can show (half a stretch) is the true one
CORRELATED_GNSS = sim.GnssModel(pos_gm_sigma_m=(1.5, 1.5, 1.5), pos_gm_tau_s=60.0)


@pytest.fixture(scope="module")
def correlated_position_scores():
    """Per solution: the per-seed mean of (error / sigma)^2 and 2-sigma fraction of the N/E/D
    position over 600 s drives (industrial IMU given its true model, 50 Hz), ``(seeds, 3)``."""
    model = IMU_PRESETS["industrial"]
    out = {"forward": ([], []), "smoothed": ([], [])}
    applied = []
    for seed in range(6):
        log = sim.simulate(sim.racetrack(600.0, wait_s=30.0), model, imu_rate_hz=50.0,
                           gnss_rate_hz=5.0, seed=seed, gnss=CORRELATED_GNSS)
        cfg = load_config(None, None)
        cfg.imu = dataclasses.replace(model)
        result = solve(log, cfg, SolveOptions(gnss_outages=OUTAGES))
        applied.append(result.stats["gnss_error_model"].get("applied"))
        for label, (z2, frac) in out.items():
            err, sig = errors(log, getattr(result, label))["pos"]
            z2.append(np.mean((err / sig) ** 2, axis=0))
            frac.append(np.mean(np.abs(err) < 2.0 * sig, axis=0))
    return {label: (np.array(z2), np.array(frac)) for label, (z2, frac) in out.items()}, applied


@pytest.mark.parametrize("label", ["forward", "smoothed"])
def test_position_sigmas_hold_with_correlated_receiver_errors(correlated_position_scores, label):
    """The slow error is modelled (its correlation time at the bound the stretches allow, or
    found at two jackknife sigmas), not averaged down as white: before, 4 of these 6 drives had
    it left out and the pooled smoothed position NEES was 19-28, its 2-sigma fraction 50-53 %
    (now 0.8-0.9 and 94-97 %)."""
    scores, applied = correlated_position_scores
    z2, frac = scores[label]
    nees, pooled = z2.mean(axis=0), frac.mean(axis=0)
    assert np.all((pooled > 0.85) & (pooled < 0.995)), (label, np.round(100 * pooled, 1), applied)
    assert np.all((nees > 0.5) & (nees < 2.0)), (label, np.round(nees, 2), applied)


def test_white_receivers_cut_into_stretches_are_not_given_a_correlated_error():
    """The lower significance (two jackknife sigmas) and the correlation time at its bound do
    not turn a white receiver into a correlated one (the share-of-white test keeps it out)."""
    from insproc.estimation import gnss_error_model as gem

    taken = []
    for seed in range(5):
        log = sim.simulate(sim.racetrack(600.0, wait_s=30.0), None, imu_rate_hz=10.0,
                           gnss_rate_hz=5.0, seed=seed, gnss=sim.GnssModel())
        for outages in ([(120.0 + 180.0 * k, 60.0) for k in range(3)], []):
            _, rep = gem.configure(log.gnss, load_config(None, None), outages)
            if rep["significant"]:
                taken.append((seed, bool(outages), gem.significance_text(rep)))
    assert not taken, taken
