"""PX4 ULog reader: the real logs (plausible physics, EKF2 reference) and synthetic corner cases."""

from pathlib import Path

import numpy as np
import pytest

from insproc.errors import LogFormatError
from insproc.nav.earth import gravity, lla_difference_ned
from insproc.readers import ReadOptions, read_log
from tests.ulog_writer import write_ulog

DATA = Path(__file__).parent / "data"


def _rest_accel(log, n=200):
    return log.imu.rates()[1][:n].mean(axis=0)


def _nearest(t_ref, t):
    return np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)


def test_sitl_events_streams_rates_and_gravity():
    log = read_log(DATA / "sitl-events.ulg")
    assert log.format == "PX4 ULog"
    assert log.metadata["sys_name"] == "PX4" and log.metadata["hardware"] == "PX4_SITL"
    assert not log.imu.increments and len(log.imu) == 7783
    assert log.imu.rate_hz == pytest.approx(250, rel=0.02)
    assert log.gnss.name == "gnss (vehicle_gps_position)"
    assert (len(log.gnss) - 1) / np.ptp(log.gnss.time_s) == pytest.approx(19.2, rel=0.05)
    assert (len(log.baro) - 1) / np.ptp(log.baro.time_s) == pytest.approx(20, rel=0.05)
    assert (len(log.mag) - 1) / np.ptp(log.mag.time_s) == pytest.approx(15, rel=0.1)
    f = _rest_accel(log)  # before arming: at rest, level
    g = gravity(np.radians(47.4), 488.0)
    assert np.linalg.norm(f) == pytest.approx(g, abs=0.05)
    assert f[2] == pytest.approx(-g, abs=0.1)
    assert np.linalg.norm(log.mag.field_t, axis=1).mean() == pytest.approx(48e-6, abs=10e-6)
    assert log.baro.pressure_pa.mean() == pytest.approx(95600, abs=500)  # 488 m elevation


def test_sitl_events_gnss_agrees_with_ekf2_reference():
    log = read_log(DATA / "sitl-events.ulg")
    ok = log.gnss.usable()
    assert ok.sum() > 400 and set(np.unique(log.gnss.fix_type[ok])) == {3}
    lat, lon = np.degrees(log.gnss.lla[ok, 0]), np.degrees(log.gnss.lla[ok, 1])
    assert np.allclose(lat, 47.3977, atol=1e-3) and np.allclose(lon, 8.5456, atol=1e-3)
    ref = log.reference
    assert ref.name == "PX4 EKF2" and ref.lla is not None and ref.vel_ned is not None
    i = _nearest(ref.time_s, log.gnss.time_s[ok])
    d = lla_difference_ned(log.gnss.lla[ok], ref.lla[i])
    good = np.all(np.isfinite(d), axis=1)
    assert good.sum() > 100
    assert np.max(np.abs(d[good, :2])) < 3.0 and np.max(np.abs(d[good, 2])) < 3.0
    assert np.all(log.gnss.pos_sigma_ned[ok] > 0)
    # attitude is near level while sitting on the ground
    assert np.all(np.abs(ref.euler[np.isfinite(ref.euler[:, 0]), :2]) < np.radians(5))


def test_vtol_cubeorange_real_flight_controller():
    log = read_log(DATA / "vtol-cubeorange-short.ulg")
    assert log.metadata["hardware"] == "CUBEPILOT_CUBEORANGE"
    assert (len(log.imu) - 1) / np.ptp(log.imu.time_s) == pytest.approx(200, rel=0.01)
    # vehicle_imu is logged at 2 Hz only: its increments cannot be used
    assert not log.imu.increments and "sensor_combined" in log.metadata["imu_source"]
    f = _rest_accel(log)
    assert np.linalg.norm(f) == pytest.approx(9.8, abs=0.3) and f[2] < -9.3
    assert (len(log.gnss) - 1) / np.ptp(log.gnss.time_s) == pytest.approx(5, rel=0.05)
    assert np.all(log.gnss.fix_type == 3)
    lat, lon = np.degrees(log.gnss.lla[:, 0]), np.degrees(log.gnss.lla[:, 1])
    assert np.allclose(lat, 63.417, atol=1e-3) and np.allclose(lon, 10.408, atol=1e-3)
    # ellipsoidal height = MSL (about 66 m here) + geoid (about 40 m near Trondheim)
    assert np.all((log.gnss.lla[:, 2] > 90) & (log.gnss.lla[:, 2] < 115))
    # stationary: GNSS velocity small, EKF2 velocity small
    assert np.all(np.linalg.norm(log.gnss.vel_ned, axis=1) < 0.5)
    assert log.reference.lla is None  # no vehicle_global_position, no global origin
    assert np.nanmax(np.abs(log.reference.vel_ned)) < 0.5


def test_no_gps_log_gives_gnss_none_and_warning():
    log = read_log(DATA / "auav-x21-no-gps.ulg")
    assert log.gnss is None
    assert any("no GNSS topic" in w for w in log.warnings)
    assert log.imu.rate_hz == pytest.approx(248, rel=0.02)
    assert len(log.imu) == 17070
    # moving from the start: the mean specific force is still roughly gravity on -Z
    f = log.imu.accel.mean(axis=0)
    assert np.linalg.norm(f) == pytest.approx(9.8, abs=0.5) and f[2] < -9.0
    assert log.mag is not None and log.mag.name == "mag (sensor_combined mag)"
    assert np.linalg.norm(log.mag.field_t, axis=1).mean() == pytest.approx(48e-6, abs=12e-6)
    assert log.baro is None and any("baro_alt_meter is always zero" in w for w in log.warnings)
    assert log.reference.vel_ned is not None and log.reference.euler is not None


def test_truncated_ulog_reads_what_is_there(tmp_path):
    full = (DATA / "sitl-events.ulg").read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(full[:600_000])
    log = read_log(cut)
    assert any("truncated" in w for w in log.warnings)
    assert 1000 < len(log.imu) < 7783
    empty = tmp_path / "defs-only.ulg"
    empty.write_bytes(full[:3000])
    with pytest.raises(LogFormatError, match="no logged data"):
        read_log(empty)


def test_corrupt_bytes_inside_ulog_are_skipped(tmp_path, capsys):
    raw = bytearray((DATA / "sitl-events.ulg").read_bytes())
    raw[len(raw) // 2:len(raw) // 2 + 2000] = np.random.default_rng(3).bytes(2000)
    bad = tmp_path / "corrupt.ulg"
    bad.write_bytes(bytes(raw))
    log = read_log(bad)
    assert any("corrupt" in w for w in log.warnings)
    assert 7000 < len(log.imu) < 7783
    assert capsys.readouterr().out == ""  # pyulog's own prints are kept off the terminal


def test_garbage_ulog_is_a_clear_error(tmp_path):
    bad = tmp_path / "garbage.ulg"
    rng = np.random.default_rng(1)
    bad.write_bytes((DATA / "sitl-events.ulg").read_bytes()[:16] + rng.bytes(20000))
    with pytest.raises(LogFormatError, match="garbage.ulg"):
        read_log(bad)


def _synthetic(tmp_path, vehicle_imu_rate_us=4000):
    n = 500
    t = 1_000_000 + 4000 * np.arange(n)
    gyro = np.tile([0.01, -0.02, 0.03], (n, 1))
    accel = np.tile([0.1, 0.2, -9.8], (n, 1))
    topics = {
        "sensor_combined": ([("uint64_t", "timestamp", 1), ("float", "gyro_rad", 3),
                             ("int32_t", "accelerometer_timestamp_relative", 1),
                             ("float", "accelerometer_m_s2", 3)],
                            {"timestamp": t, "gyro_rad": gyro,
                             "accelerometer_timestamp_relative": np.zeros(n),
                             "accelerometer_m_s2": accel})}
    tv = 1_000_000 + vehicle_imu_rate_us * np.arange(1, n // (vehicle_imu_rate_us // 4000) + 1)
    for m in (0, 1):
        topics[f"vehicle_imu#{m}"] = (
            [("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1),
             ("float", "delta_angle", 3), ("float", "delta_velocity", 3),
             ("uint16_t", "delta_angle_dt", 1), ("uint16_t", "delta_velocity_dt", 1)],
            {"timestamp": tv, "timestamp_sample": tv,
             "delta_angle": np.tile([0.004 * (m + 1), 0, 0], (len(tv), 1)),
             "delta_velocity": np.tile([0, 0, -0.0392], (len(tv), 1)),
             "delta_angle_dt": np.full(len(tv), 4000), "delta_velocity_dt": np.full(len(tv), 4000)},
            m)
    tg = 1_000_000 + 200_000 * np.arange(10)
    topics["vehicle_gps_position"] = (
        [("uint64_t", "timestamp", 1), ("int32_t", "lat", 1), ("int32_t", "lon", 1),
         ("int32_t", "alt", 1), ("int32_t", "alt_ellipsoid", 1), ("float", "s_variance_m_s", 1),
         ("float", "eph", 1), ("float", "epv", 1), ("float", "vel_n_m_s", 1),
         ("float", "vel_e_m_s", 1), ("float", "vel_d_m_s", 1), ("float", "heading", 1),
         ("uint8_t", "fix_type", 1), ("uint8_t", "satellites_used", 1)],
        {"timestamp": tg, "lat": np.full(10, 473977420), "lon": np.full(10, 85455940),
         "alt": np.full(10, 488000), "alt_ellipsoid": np.full(10, 536000),
         "s_variance_m_s": np.full(10, 0.3), "eph": np.full(10, 1.5), "epv": np.full(10, 2.5),
         "vel_n_m_s": np.full(10, 1.0), "vel_e_m_s": np.full(10, -2.0), "vel_d_m_s": np.zeros(10),
         "heading": np.full(10, 0.5), "fix_type": np.array([0, 0, 8] + [3] * 5 + [6, 6]),
         "satellites_used": np.full(10, 12)})
    topics["vehicle_global_position_groundtruth"] = (
        [("uint64_t", "timestamp", 1), ("double", "lat", 1), ("double", "lon", 1),
         ("float", "alt", 1)],
        {"timestamp": tg, "lat": np.full(10, 47.397742), "lon": np.full(10, 8.545594),
         "alt": np.full(10, 488.0)})
    half = np.sqrt(0.5)  # 90 deg yaw: q = (cos 45, 0, 0, sin 45)
    topics["vehicle_attitude_groundtruth"] = (
        [("uint64_t", "timestamp", 1), ("float", "q", 4)],
        {"timestamp": t[::10], "q": np.tile([half, 0, 0, half], (n // 10, 1))})
    path = tmp_path / "synthetic.ulg"
    write_ulog(path, topics, info={"sys_name": "PX4", "ver_hw": "TEST_BOARD"})
    return path


def test_synthetic_ulog_increments_gnss_units_and_truth(tmp_path):
    log = read_log(_synthetic(tmp_path))
    assert log.metadata["hardware"] == "TEST_BOARD"
    # full-rate vehicle_imu: increments preferred, instance 0 by default, instance 1 kept
    assert log.imu.increments and log.imu.name.startswith("imu0")
    assert [i.name for i in log.other_imus] == ["imu1 (vehicle_imu)"]
    gyro, accel = log.imu.rates()
    assert np.allclose(gyro[1:], [1.0, 0, 0], atol=1e-5)
    assert np.allclose(accel[1:], [0, 0, -9.8], atol=1e-4)
    g = log.gnss
    assert np.allclose(np.degrees(g.lla[:, :2]), [47.397742, 8.545594], atol=1e-7)
    assert np.allclose(g.lla[:, 2], 536.0)  # ellipsoidal (mm -> m), not the MSL field
    assert list(g.fix_type) == [0, 0, 1, 3, 3, 3, 3, 3, 6, 6]
    assert np.allclose(g.pos_sigma_ned[0], [1.5, 1.5, 2.5]) and np.allclose(g.vel_sigma_ned, 0.3)
    assert np.allclose(g.vel_ned, [1.0, -2.0, 0.0]) and np.allclose(g.heading_rad, 0.5)
    assert g.num_sats[0] == 12
    assert log.truth is not None and log.truth.name == "simulator truth"
    assert np.allclose(np.degrees(log.truth.lla[:, 0]), 47.397742)
    inside = np.isfinite(log.truth.euler[:, 2])
    assert inside.sum() >= 9 and np.allclose(log.truth.euler[inside, 2], np.pi / 2, atol=1e-6)
    assert log.reference is None and any("no EKF2 output" in w for w in log.warnings)
    second = read_log(_synthetic(tmp_path), ReadOptions(imu=1))
    assert second.imu.name.startswith("imu1")
    assert np.allclose(second.imu.rates()[0][1:], [2.0, 0, 0], atol=1e-5)


def test_subsampled_vehicle_imu_falls_back_and_explains_imu_option(tmp_path):
    path = _synthetic(tmp_path, vehicle_imu_rate_us=500_000)
    log = read_log(path)
    assert not log.imu.increments and log.imu.rate_hz == pytest.approx(250)
    with pytest.raises(LogFormatError, match="subsampled"):
        read_log(path, ReadOptions(imu=1))
