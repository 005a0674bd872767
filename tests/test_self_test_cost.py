"""The noise identification's self-test and realignment do no work twice: the whole log is
decimated once per start for the self-test's passes (not once per pass), and the realignment
with the identified model takes the first alignment's rest periods (they depend on the samples
only) instead of detecting them again; the alignment is the same either way."""

import numpy as np

from insproc import pipeline, sim
from insproc.config import IMU_PRESETS, load_config
from insproc.estimation import align as align_module
from insproc.pipeline import SolveOptions, solve


def _log():
    return sim.simulate(sim.racetrack(200.0, wait_s=30.0), IMU_PRESETS["industrial"],
                        imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=4)


def test_self_test_decimates_once_and_realignment_reuses_the_rest_periods(monkeypatch):
    log = _log()
    passes, detections = [], []
    filter_and_smooth = pipeline._filter_and_smooth
    detect = align_module.detect_stationary

    def spy(t, dt, dth, dv, start, meas, lay, cfg, out_t, *args, **kwargs):
        passes.append((t, out_t))
        return filter_and_smooth(t, dt, dth, dv, start, meas, lay, cfg, out_t, *args, **kwargs)

    def counted(*args, **kwargs):
        detections.append(args)
        return detect(*args, **kwargs)

    monkeypatch.setattr(pipeline, "_filter_and_smooth", spy)
    monkeypatch.setattr(align_module, "detect_stationary", counted)
    res = solve(log, load_config(None, None), SolveOptions(tune=True))
    st = res.stats["noise_model"]["self_test"]
    assert st["passes"] == 3 and st["scores"], st
    # the self-test's passes: the IMU decimated to 50 Hz, outputs in the windows
    self_test = [t for t, out_t in passes
                 if len(out_t) > 1 and np.median(np.diff(t)) > 1.5 / log.imu.rate_hz]
    assert len(self_test) == 2 * st["passes"]
    starts = {float(t[0]) for t in self_test}
    assert len({id(t) for t in self_test}) == len(starts)  # one decimation per start
    # the first alignment detected the rest periods; the realignment took them
    assert res.stats["stage_wall_s"].get("realignment") is not None
    assert len(detections) == 1


def test_alignment_with_the_periods_given_is_the_alignment():
    log = _log()
    model = IMU_PRESETS["tactical"]
    first = align_module.align(log, IMU_PRESETS["consumer"])
    again = align_module.align(log, model)
    reused = align_module.align(log, model, periods=first.stationary_periods)
    assert reused.stationary_periods == again.stationary_periods
    for name in ("time_s", "euler", "euler_sigma", "gyro_bias", "accel_bias", "gyro_bias_sigma",
                 "accel_bias_sigma", "vel_ned"):
        assert np.array_equal(getattr(reused, name), getattr(again, name)), name
    assert reused.heading_source == again.heading_source and reused.window == again.window
