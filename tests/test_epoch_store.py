"""The epoch store leaves nothing in the temp folder: closed by its context manager, by a run
that diverges or is interrupted, by the pipeline (also for a failed IMU candidate), and by a
finalizer when it is dropped unclosed."""

import dataclasses
import gc
import os
import tempfile

import numpy as np
import pytest

from insproc import pipeline, sim
from insproc.config import IMU_PRESETS, load_config
from insproc.errors import FilterDivergedError
from insproc.estimation import ekf
from insproc.estimation import error_model as em
from insproc.estimation.measurements import GnssPosition
from insproc.nav import attitude, earth

LLA0 = np.array([np.radians(47.4), np.radians(8.5), 500.0])


@pytest.fixture
def tmp_temp(tmp_path, monkeypatch):
    """The temp folder of this test, empty at the start."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def _still_case(n=2000, fs=100.0, nan_from=None):
    imu = IMU_PRESETS["industrial"]
    dt = np.full(n, 1.0 / fs)
    t = np.arange(1, n + 1) / fs
    f_b = np.array([0.0, 0.0, -earth.gravity(LLA0[0], LLA0[2])])
    w_b = earth.earth_rate_ned(LLA0[0])
    dth, dv = np.tile(w_b / fs, (n, 1)), np.tile(f_b / fs, (n, 1))
    if nan_from is not None:
        dv[nan_from:] = np.nan  # the INS leaves the numbers: the filter must stop
    tg = np.arange(0.2, n / fs, 0.2)
    meas = [GnssPosition(tg, np.tile(LLA0, (len(tg), 1)), np.ones((len(tg), 3)), np.zeros(3))]
    layout = em.StateLayout()
    init = ekf.InitialState(0.0, LLA0, np.zeros(3), attitude.quat_from_euler(np.zeros(3)),
                            em.initial_covariance(layout, 1.0, 0.1, 0.01, imu))
    return t, dt, dth, dv, init, meas, layout, em.noise_vector(imu, layout), t[::20]


def test_store_on_disk_is_a_context_manager(tmp_temp):
    with ekf.EpochStore(10, 15, 0, in_memory=False) as st:
        assert st.on_disk and len(os.listdir(tmp_temp)) == 1
        st.p_post[:] = 1.0
    assert os.listdir(tmp_temp) == [] and st.closed
    st.close()  # idempotent


def test_dropped_store_is_removed_by_its_finalizer(tmp_temp):
    st = ekf.EpochStore(10, 15, 0, in_memory=False)
    assert len(os.listdir(tmp_temp)) == 1
    del st
    gc.collect()
    assert os.listdir(tmp_temp) == []


def test_diverging_run_leaves_no_store(tmp_temp):
    t, dt, dth, dv, init, meas, layout, noise, out_t = _still_case(nan_from=1000)
    with pytest.raises(FilterDivergedError, match="diverged"):
        ekf.run_forward(t, dt, dth, dv, init, meas, layout, noise, out_t, in_memory=False)
    assert os.listdir(tmp_temp) == []


def test_interrupted_run_leaves_no_store(tmp_temp):
    t, dt, dth, dv, init, meas, layout, noise, out_t = _still_case()

    def interrupt(frac):
        if frac > 0.3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ekf.run_forward(t, dt, dth, dv, init, meas, layout, noise, out_t, in_memory=False,
                        progress=interrupt)
    assert os.listdir(tmp_temp) == []
    # and a run that completes keeps its store until it is closed
    with ekf.run_forward(t, dt, dth, dv, init, meas, layout, noise, out_t,
                         in_memory=False) as run:
        assert run.store.on_disk and len(os.listdir(tmp_temp)) == 1
        assert np.all(np.isfinite(run.store.nav))
    assert os.listdir(tmp_temp) == []


@pytest.fixture(scope="module")
def two_imu_log():
    log = sim.simulate(sim.racetrack(60.0, wait_s=20.0), IMU_PRESETS["consumer"],
                       imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=4)
    other = dataclasses.replace(log.imu, name="imu_b", gyro=log.imu.gyro.copy())
    return dataclasses.replace(log, other_imus=[other])


def test_pipeline_failures_leave_no_store(tmp_temp, monkeypatch, two_imu_log):
    """Every store on disk (threshold 0): a failed IMU candidate in choose_imu, an interrupted
    smoother and a completed solve all leave the temp folder empty."""
    monkeypatch.setattr(ekf, "MEMMAP_THRESHOLD_BYTES", 0)
    real = ekf._forward_epochs
    bad_gyro = two_imu_log.other_imus[0].gyro

    def candidate_b_diverges(k0, k1, imu, *args):
        # the forward runs on imu_b's increments diverge at their first epoch
        return 0 if imu.dtheta is bad_gyro else real(k0, k1, imu, *args)

    monkeypatch.setattr(ekf, "_forward_epochs", candidate_b_diverges)
    opts = pipeline.SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(3.0),
                                 choose_imu=True)
    result = pipeline.solve(two_imu_log, load_config(None, "consumer"), opts)
    assert result.stats["imu_choice"]["rejected_fraction"]["imu_b"] == float("inf")
    assert result.stats["epoch_store_on_disk"]
    assert os.listdir(tmp_temp) == []

    monkeypatch.setattr(ekf, "_forward_epochs", real)

    def interrupted(run, *args, **kwargs):  # smooth(run, covariance_rows=True)
        assert len(os.listdir(tmp_temp)) == 1
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "smooth", interrupted)
    with pytest.raises(KeyboardInterrupt):
        pipeline.solve(two_imu_log, load_config(None, "consumer"),
                       dataclasses.replace(opts, choose_imu=False))
    assert os.listdir(tmp_temp) == []
