"""Stationary detection follows a drifting accelerometer bias: a consumer IMU standing for ten
minutes (its bias wandering by tens of mg, as the consumer preset models it) is at rest
throughout. Comparing the specific-force magnitude with one value for the whole log cut a
fifth of the time out as "moving"."""

from insproc import sim
from insproc.config import IMU_PRESETS
from insproc.estimation.stationary import detect_stationary


def test_ten_minutes_at_rest_with_drifting_biases_is_one_rest_period():
    log = sim.simulate(sim.stationary(600.0), IMU_PRESETS["consumer"], imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=1)
    periods = detect_stationary(log.imu, None)
    covered = sum(p.end_s - p.start_s for p in periods)
    assert covered > 0.97 * 600.0, [(p.start_s, p.end_s) for p in periods]
    # and a drive is still a drive (with GNSS speed: a straight at constant speed looks like
    # rest to an IMU)
    drive = sim.simulate(sim.racetrack(120.0, wait_s=20.0), IMU_PRESETS["consumer"],
                         imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=1)
    moving = detect_stationary(drive.imu, drive.gnss)
    assert all(p.end_s < 21.0 for p in moving), [(p.start_s, p.end_s) for p in moving]
