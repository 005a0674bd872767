"""The IMU bias corrections can decay with their correlation times between updates, as the
error model's Gauss-Markov biases do (policies.bias_decay, off by default: a real IMU's
turn-on bias does not decay): on a simulated IMU over an outage long against tau, held
constant, the estimate leaves the model and the bias blocks' NEES leaves its bounds."""

import numpy as np
from scipy.stats import chi2

from insproc.config import load_config
from insproc.estimation.policies import FilterPolicies

from .test_nees_blocks import BLOCKS, block_nees

#: a 240 s outage: 0.8 of the consumer gyro bias's correlation time, 0.4 of the accelerometer's
OUTAGE = (60.0, 240.0)
RUNS = 40


def _mean_nees(policies):
    runs = [block_nees(seed, OUTAGE, (1.0,), policies)[1.0] for seed in range(RUNS)]
    return dict(zip(BLOCKS, np.mean(runs, axis=0)))


def test_bias_decay_keeps_the_bias_blocks_consistent_over_a_long_outage():
    lo, hi = chi2.ppf([0.005, 0.995], RUNS * 3) / RUNS
    decayed = _mean_nees(FilterPolicies(bias_decay=True))
    held = _mean_nees(FilterPolicies(bias_decay=False))
    report = {k: (round(float(decayed[k][1]), 2), round(float(held[k][1]), 2)) for k in BLOCKS}
    # at the outage's end (column 1) every block, biases included, is inside its 99 % bounds
    for name, nees in decayed.items():
        assert lo < nees[1] < hi, (name, report, lo, hi)
    # held constant, the gyro bias estimate keeps the value the model says has decayed
    assert held["gyro bias"][1] > decayed["gyro bias"][1], report
    assert held["gyro bias"][1] > hi, (report, hi)


def test_bias_decay_is_a_filter_key_and_off_by_default():
    cfg = load_config(None, "consumer")
    assert not FilterPolicies.from_config(cfg.filter).bias_decay
    cfg.filter.bias_decay = True
    assert FilterPolicies.from_config(cfg.filter).kernel().bias_decay
