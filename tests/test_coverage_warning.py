"""The "not navigated" warning is said once, with the final run's interval (review leftover of
session 6: the copter printed it for the first start, 11.5-28.7 s, and again for the start
after the realignment that follows noise identification, 11.5-35.1 s).

A simulated vehicle as the copter: it moves for 8 s, rests from 8 to 40 s, then drives; the
first GNSS fix at 30 s. The alignment is replaced by the true state, first at rest (window
12-38 s: the start is the window's start, 0-12 s not navigated), then in motion at 50 s for
the realignment (a backward pass to 20 s, the earliest start 10 s before the fix: 0-20 s not
navigated)."""

import dataclasses
from functools import lru_cache

import numpy as np
import pytest

from insproc import sim
from insproc.estimation import align as align_module
from insproc.estimation import backward
from insproc.pipeline import SolveOptions, solve

from . import backward_scenario as sc

FIRST_FIX_S = 30.0


@lru_cache(maxsize=None)
def late_fix_log():
    b = sim.CourseBuilder(course0=np.radians(30.0))
    b.accelerate(2.0, 4.0).accelerate(0.0, 4.0).wait(32.0)
    b.accelerate(10.0, 5.0)
    for _ in range(2):
        b.straight(8.0).turn(np.pi / 2, 0.25, 2.0)
    return sim.simulate(b.build(name="late-fix"), sc.IMU, imu_rate_hz=100.0, gnss_rate_hz=5.0,
                        seed=5, gnss=sim.GnssModel(pos_sigma_m=(1.0, 1.0, 2.0),
                                                   vel_sigma_m_s=(0.1, 0.1, 0.1),
                                                   outages=[(0.0, FIRST_FIX_S)]))


def test_not_navigated_is_warned_once_with_the_final_interval(monkeypatch):
    log = late_fix_log()
    epochs = iter([38.0, 50.0])

    def aligned_at_next_epoch(*args, **kwargs):
        t = next(epochs)
        a = sc.true_alignment(log, t)
        if t < 40.0:
            a.stationary, a.window = True, (12.0, t)
        a.stationary_periods = [(12.0, t)]
        return a

    monkeypatch.setattr(align_module, "align", aligned_at_next_epoch)
    config = sc.config()
    # the self-test would restore the first start when it rejects the identified model
    config = dataclasses.replace(config, tuning=dataclasses.replace(config.tuning,
                                                                    self_test_window_s=0.0))
    res = solve(log, config, SolveOptions(tune=True))
    assert next(epochs, None) is None, "the realignment did not run"
    imu_only = res.stats["coverage"]["imu_only"]
    t0 = float(log.imu.time_s[0])
    start = FIRST_FIX_S - backward.MAX_IMU_ONLY_S
    assert imu_only["not_navigated_s"] == pytest.approx([t0, start], abs=0.05)
    (w,) = [w for w in res.warnings if w.startswith("not navigated")]
    assert f"{t0:.1f}-{start:.1f} s" in w
