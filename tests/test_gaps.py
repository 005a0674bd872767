"""One definition of a gap in the IMU samples (insproc.sanity.GAP_FACTOR): the intervals that
``info`` and the warnings count as gaps are exactly those the filter widens its covariance
across. (They used to differ: 2.5 median intervals in ``info``, 5 in the filter.)"""

import dataclasses

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, Config
from insproc.estimation import error_model as em
from insproc.estimation.ekf import InitialState
from insproc.log import ImuData
from insproc.nav import attitude
from insproc.nav.strapdown import imu_increments
from insproc.pipeline import _filter_and_smooth
from insproc.sanity import GAP_FACTOR, find_gaps, gap_threshold_s

RATE_HZ = 100.0
#: first lost sample, samples lost: 1 lost (2 intervals) is not a gap; 2, 3, 6 lost are
LOST = [(500, 1), (1000, 2), (1500, 3), (1800, 6)]


def gappy_imu():
    """A simulated IMU at rest with the samples of LOST taken out, and its simulated log."""
    log = sim.simulate(sim.stationary(20.0), IMU_PRESETS["industrial"], imu_rate_hz=RATE_HZ,
                       gnss_rate_hz=None, seed=1)
    keep = np.ones(len(log.imu), bool)
    for k, n in LOST:
        keep[k:k + n] = False
    imu = log.imu
    return ImuData(imu.time_s[keep], imu.gyro[keep], imu.accel[keep], increments=True), log


def test_the_filter_widens_across_exactly_the_gaps_info_counts():
    imu, log = gappy_imu()
    assert Config().filter.gap_factor == GAP_FACTOR
    gaps = find_gaps(imu.time_s)
    assert gaps.count == 3  # 2, 3 and 6 samples lost; the single lost sample is no gap
    assert gap_threshold_s(imu.time_s) == pytest.approx(GAP_FACTOR / RATE_HZ)

    t, dt, dth, dv = imu_increments(imu)
    layout = em.StateLayout()
    cfg = Config(imu=IMU_PRESETS["industrial"])
    P0 = em.initial_covariance(layout, 1.0, 0.1, np.radians([0.5, 0.5, 2.0]), cfg.imu)
    tr = log.truth
    init = InitialState(float(t[0]), tr.lla[0], tr.vel_ned[0],
                        attitude.quat_from_euler(tr.euler[0]), P0)
    var = []
    for accel_sigma in (2.0, 0.0):  # velocity widening at gaps on / off, attitude off
        flt = dataclasses.replace(cfg.filter, gap_accel_sigma_m_s2=accel_sigma,
                                  gap_rate_sigma_rad_s=0.0)
        fwd = _filter_and_smooth(t, dt, dth, dv, init, [], layout,
                                 dataclasses.replace(cfg, filter=flt), t, False, None)[0]
        var.append(fwd.vel_sigma_ned[:, 0] ** 2)
    # without measurements the widening adds (accel_sigma * interval)^2, once per gap
    step = np.diff(var[0] - var[1])
    widened = np.flatnonzero(step > 1e-6)
    assert len(widened) == 3, widened
    long_dt = np.diff(fwd.time_s)[widened]
    np.testing.assert_allclose(long_dt, np.array([3, 4, 7]) / RATE_HZ, rtol=1e-6)
    np.testing.assert_allclose(step[widened], (2.0 * long_dt) ** 2, rtol=0.02)
