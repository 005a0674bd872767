"""MCAP reader: the real Husky ROS 2 log and synthetic ROS 2 (cdr, written by hand) / JSON files."""

from pathlib import Path

import numpy as np
import pytest

from insproc.errors import LogFormatError
from insproc.nav.earth import lla_to_ned
from insproc.readers import ReadOptions, read_log
from tests.ros2_mcap import (
    Cdr,
    imu_cdr,
    imu_cdr_bulk,
    json_bytes,
    navsatfix_cdr,
    odometry_cdr,
    twist_cov_cdr,
    write_mcap,
)

DATA = Path(__file__).parent / "data"
HUSKY = DATA / "husky-ros2-imu-navsatfix.zstd.mcap"
T0 = 1_700_000_000.0


def _rate(stream):
    return (len(stream) - 1) / np.ptp(stream.time_s)


def test_husky_streams_counts_and_rates():
    log = read_log(HUSKY)
    assert log.format == "MCAP (ROS 2)"
    assert len(log.imu) == 11865 and _rate(log.imu) == pytest.approx(30, rel=0.01)
    assert len(log.gnss) == 989 and _rate(log.gnss) == pytest.approx(2.5, rel=0.01)
    assert len(log.odometry) == 3952 and _rate(log.odometry) == pytest.approx(10, rel=0.01)
    assert log.reference is None  # wheel odometry is not a reference trajectory
    assert log.metadata["frame_ids"]["/imu/data"] == "imu_link"
    assert log.metadata["mcap_profile"] == "ros2"
    # header stamps, not log_time: the bag's stamps start 36 ms before the first log_time
    assert log.imu.time_s[0] == pytest.approx(1432235497.989, abs=1e-3)


def test_husky_gravity_on_plus_y_warning_and_rotation_fix():
    log = read_log(HUSKY)
    note = next(w for w in log.warnings if "gravity" in w)
    assert "+Y axis" in note and "--imu-rotation 90,0,0" in note
    f = log.imu.accel.mean(axis=0)
    assert f[1] == pytest.approx(-9.8, abs=0.2)  # FLU +Y up -> FRD -Y
    rotated = read_log(HUSKY, ReadOptions(imu_rotation_deg=(90.0, 0.0, 0.0)))
    f = rotated.imu.accel.mean(axis=0)
    assert f[2] == pytest.approx(-9.8, abs=0.15) and np.hypot(f[0], f[1]) < 0.5
    assert not any("gravity" in w for w in rotated.warnings)


def test_husky_gnss_in_boston_and_consistent_with_wheel_odometry():
    log = read_log(HUSKY)
    g = log.gnss
    lat, lon = np.degrees(g.lla[:, 0]), np.degrees(g.lla[:, 1])
    assert np.all((42.37 < lat) & (lat < 42.38)) and np.all((-71.15 < lon) & (lon < -71.14))
    assert np.all(g.fix_type == 4)  # every fix is SBAS-augmented in this bag
    assert np.allclose(g.pos_sigma_ned[0], [0.9, 0.9, 1.8])  # sqrt of the ENU diagonal
    ned = lla_to_ned(g.lla, g.lla[0])
    step = 5  # 2 s baseline
    speed = np.linalg.norm(ned[step:, :2] - ned[:-step, :2], axis=1) / (
        g.time_s[step:] - g.time_s[:-step])
    mid = 0.5 * (g.time_s[step:] + g.time_s[:-step])
    wheel = np.interp(mid, log.odometry.time_s, np.abs(log.odometry.vel_body[:, 0]))
    assert np.median(wheel) == pytest.approx(1.0, abs=0.2)
    assert np.median(np.abs(speed - wheel)) < 0.25
    assert np.allclose(log.odometry.vel_body[:, 1:], 0.0)  # skid steer: no lateral velocity


def _imu_messages(n=50, rate=100.0, frame_ids=("imu_link",), big_endian=False):
    t = T0 + np.arange(n) / rate
    gyro = np.column_stack([0.01 * np.arange(n), np.full(n, 0.02), np.full(n, -0.03)])
    msgs = [(int(ti * 1e9), imu_cdr(ti, gyro[i], [0.1, 0.2, 9.8], frame_ids[i % len(frame_ids)],
                                    big_endian))
            for i, ti in enumerate(t)]
    return t, gyro, msgs


def _fix_messages(n=5, status=0):
    t = T0 + 0.2 * np.arange(n)
    return t, [(int(ti * 1e9), navsatfix_cdr(ti, 42.0 + 1e-5 * i, -71.0, 10.0 + i, status,
                                            (4.0, 0, 0, 0, 9.0, 0, 0, 0, 16.0), 2))
               for i, ti in enumerate(t)]


@pytest.mark.parametrize("frame_ids", [("",), ("a", "ab", "abc", "abcd", "abcdefgh", "imu_link",
                                                "abcdefghijk")])
@pytest.mark.parametrize("big_endian", [False, True])
def test_cdr_alignment_for_every_frame_id_length(tmp_path, frame_ids, big_endian):
    t, gyro, msgs = _imu_messages(frame_ids=frame_ids, big_endian=big_endian)
    path = tmp_path / "imu.mcap"
    write_mcap(path, {"/imu": ("sensor_msgs/msg/Imu", msgs)})
    log = read_log(path)
    assert len(log.imu) == len(t) and not log.dropped
    assert np.allclose(log.imu.time_s, t, atol=1e-9)
    assert np.allclose(log.imu.gyro, gyro * [1, -1, -1])  # FLU -> FRD
    assert np.allclose(log.imu.accel, [0.1, -0.2, -9.8])
    assert not any("gravity" in w for w in log.warnings)


def test_bulk_encoder_matches_message_encoder():
    t, gyro, msgs = _imu_messages(n=7)
    bulk = imu_cdr_bulk(t, gyro, np.tile([0.1, 0.2, 9.8], (7, 1)))
    assert [bytes(row) for row in bulk] == [m for _, m in msgs]


@pytest.mark.parametrize("compression,chunked", [("none", False), ("lz4", True), ("zstd", True)])
def test_gnss_velocity_status_covariance_and_odometry(tmp_path, compression, chunked):
    t_fix, fixes = _fix_messages(status=-1)
    _, _, imu = _imu_messages()
    vel = [(int(ti * 1e9), twist_cov_cdr(ti + 0.01, [3.0, 4.0, 0.5])) for ti in t_fix]
    odom = [(int(ti * 1e9), odometry_cdr(ti, [1.5, 0.25, 0.0], child="base_link_long_name"))
            for ti in t_fix]
    path = tmp_path / "all.mcap"
    write_mcap(path, {"/imu": ("sensor_msgs/msg/Imu", imu), "/fix": ("sensor_msgs/msg/NavSatFix",
                                                                      fixes),
                      "/fix_velocity": ("geometry_msgs/msg/TwistWithCovarianceStamped", vel),
                      "/odom": ("nav_msgs/msg/Odometry", odom)},
               compression=compression, chunked=chunked)
    log = read_log(path)
    g = log.gnss
    assert np.allclose(np.degrees(g.lla[:, 0]), 42.0 + 1e-5 * np.arange(5))
    assert np.allclose(g.lla[:, 2], 10.0 + np.arange(5))
    assert np.all(g.fix_type == 0) and not g.usable().any()
    assert any("NO_FIX" in w for w in log.warnings)
    assert np.allclose(g.pos_sigma_ned, [3.0, 2.0, 4.0])  # ENU variances (4, 9, 16) -> N, E, D
    assert np.allclose(g.vel_ned, [4.0, 3.0, -0.5])  # ENU (3, 4, 0.5) -> NED
    assert np.allclose(log.odometry.vel_body, [1.5, -0.25, 0.0])


def test_json_channels(tmp_path):
    t = T0 + np.arange(20) / 50.0
    imu = [(int(ti * 1e9), json_bytes({
        "header": {"stamp": {"sec": int(ti), "nanosec": int(round((ti % 1) * 1e9))},
                   "frame_id": "imu"},
        "angular_velocity": {"x": 0.1, "y": 0.2, "z": 0.3},
        "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 9.81}})) for ti in t]
    fix = [(int(ti * 1e9), json_bytes({
        "timestamp": {"sec": int(ti), "nsec": int(round((ti % 1) * 1e9))},
        "latitude": 50.0, "longitude": 8.0, "altitude": 100.0,
        "position_covariance": [1, 0, 0, 0, 1, 0, 0, 0, 4], "position_covariance_type": 2}))
        for ti in t[::10]]
    path = tmp_path / "json.mcap"
    write_mcap(path, {"/imu": ("sensor_msgs/msg/Imu", imu),
                      "/gps": ("foxglove.LocationFix", fix)}, encoding="json")
    log = read_log(path)
    assert log.format == "MCAP (JSON)"
    assert np.allclose(log.imu.time_s, t, atol=1e-6)
    assert np.allclose(log.imu.gyro, [0.1, -0.2, -0.3]) and np.allclose(log.imu.accel, [0, 0, -9.81])
    assert np.allclose(np.degrees(log.gnss.lla[:, :2]), [50.0, 8.0])
    assert np.allclose(log.gnss.pos_sigma_ned, [1.0, 1.0, 2.0])
    assert np.all(log.gnss.fix_type == 3)


def test_topic_choice_and_override(tmp_path):
    _, gyro, many = _imu_messages(n=60)
    few = [(lt, imu_cdr(lt * 1e-9, [0, 0, 1.0], [0, 0, 9.8], "other")) for lt, _ in many[:10]]
    path = tmp_path / "two.mcap"
    write_mcap(path, {"/imu/a": ("sensor_msgs/msg/Imu", many), "/imu/b": ("sensor_msgs/msg/Imu",
                                                                          few)})
    log = read_log(path)
    assert log.imu.name == "imu (/imu/a)" and len(log.imu) == 60
    assert any("several imu topics" in w and "--imu-topic" in w for w in log.warnings)
    chosen = read_log(path, ReadOptions(imu_topic="/imu/b"))
    assert len(chosen.imu) == 10 and np.allclose(chosen.imu.gyro, [0, 0, -1.0])
    with pytest.raises(LogFormatError, match="'/imu/c'.*topics: /imu/a, /imu/b"):
        read_log(path, ReadOptions(imu_topic="/imu/c"))


def test_missing_imu_topic(tmp_path):
    _, fixes = _fix_messages()
    path = tmp_path / "gps-only.mcap"
    write_mcap(path, {"/fix": ("sensor_msgs/msg/NavSatFix", fixes)})
    log = read_log(path)
    assert log.imu is None and len(log.gnss) == 5
    assert any("no IMU channel (sensor_msgs/msg/Imu)" in w and "--imu-topic" in w
               for w in log.warnings)


def test_zero_header_stamps_fall_back_to_log_time(tmp_path):
    t = T0 + np.arange(10) * 0.01
    msgs = [(int(ti * 1e9), imu_cdr(0.0, [0, 0, 0], [0, 0, 9.8])) for ti in t]
    path = tmp_path / "nostamp.mcap"
    write_mcap(path, {"/imu": ("sensor_msgs/msg/Imu", msgs)})
    log = read_log(path)
    assert np.allclose(log.imu.time_s, t) and any("log_time" in a for a in log.assumptions)


def test_malformed_messages_are_counted(tmp_path):
    _, _, msgs = _imu_messages(n=20)
    msgs[5] = (msgs[5][0], msgs[5][1][:100])  # cut short
    msgs[6] = (msgs[6][0], b"\x00\x07\x00\x00" + msgs[6][1][4:])  # XCDR2: not plain CDR
    path = tmp_path / "bad.mcap"
    write_mcap(path, {"/imu": ("sensor_msgs/msg/Imu", msgs)})
    log = read_log(path)
    assert len(log.imu) == 18 and log.dropped == {"/imu: malformed messages": 2}


def test_truncated_and_garbage_mcap(tmp_path):
    raw = HUSKY.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: int(len(raw) * 0.6)])
    log = read_log(cut)
    assert any("truncated" in w for w in log.warnings)
    assert 0 < len(log.imu) < 11865 and log.gnss is not None
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(raw[:40])
    with pytest.raises(LogFormatError, match="tiny.mcap"):
        read_log(tiny)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(raw[:8] + np.random.default_rng(2).bytes(5000))
    with pytest.raises(LogFormatError, match="garbage.mcap"):
        read_log(garbage)


def test_corrupt_chunk_is_skipped_and_counted(tmp_path):
    raw = bytearray(HUSKY.read_bytes())
    at = len(raw) // 10  # inside the first chunk, which also defines the channels
    raw[at:at + 2000] = np.random.default_rng(3).bytes(2000)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(raw))
    log = read_log(bad)  # the channels are taken from the summary section
    assert log.dropped == {"MCAP chunks that could not be decompressed": 1}
    assert any("could not be decompressed" in w for w in log.warnings)
    assert 0 < len(log.imu) < 11865 and len(log.gnss) > 0


def test_cdr_encoder_alignment_itself():
    # the hand encoder must pad a float64 after a 9-byte string to offset 24 of the payload
    c = Cdr().header(1.5, "imu_link").put("d", 1.0)
    assert len(c.bytes()) == 4 + 24 + 8


def test_magnetic_field_fluid_pressure_and_twist_stamped(tmp_path):
    t = T0 + 0.1 * np.arange(10)
    mag = [(int(ti * 1e9), Cdr().header(ti, "mag").put("3d", 2e-5, 1e-6, -4e-5)
            .put("9d", *([0.0] * 9)).bytes()) for ti in t]
    baro = [(int(ti * 1e9), Cdr().header(ti, "baro").put("d", 89874.6).put("d", 0.0).bytes())
            for ti in t]
    twist = [(int(ti * 1e9), Cdr().header(ti, "gps").put("3d", 1.0, 2.0, 0.0)
              .put("3d", 0, 0, 0).bytes()) for ti in t]
    fixes = [(int(ti * 1e9), navsatfix_cdr(ti, 42.0, -71.0, 5.0)) for ti in t]  # cov unknown
    path = tmp_path / "other.mcap"
    write_mcap(path, {"/mag": ("sensor_msgs/msg/MagneticField", mag),
                      "/pressure": ("sensor_msgs/msg/FluidPressure", baro),
                      "/vel": ("geometry_msgs/msg/TwistStamped", twist),
                      "/fix": ("sensor_msgs/msg/NavSatFix", fixes)})
    log = read_log(path)
    assert np.allclose(log.mag.field_t, [2e-5, -1e-6, 4e-5]) and not log.mag.calibrated
    assert np.allclose(log.baro.pressure_pa, 89874.6)
    assert np.allclose(log.baro.alt_m, 1000.0, atol=1.0)  # ISA: 89874.6 Pa at 1000 m
    assert np.allclose(log.gnss.vel_ned, [2.0, 1.0, 0.0])
    assert log.gnss.pos_sigma_ned is None  # covariance type unknown
    assert np.all(log.gnss.fix_type == 3)


def test_gravity_check_is_robust_to_corrupt_samples():
    from insproc.log import ImuData
    from insproc.readers.mounting import check_gravity_axis

    n = 100
    accel = np.tile([0.0, -9.8, 0.0], (n, 1))  # gravity on FRD -Y = FLU +Y
    accel[:5] = [1e300, 0.0, np.nan]  # corrupt values must not decide the axis
    imu = ImuData(np.arange(n) * 0.01, np.zeros((n, 3)), accel)
    note = check_gravity_axis(imu, "FLU", (1, -1, -1))
    assert "+Y axis" in note and "--imu-rotation 90,0,0" in note
    silent = ImuData(np.arange(n) * 0.01, np.zeros((n, 3)), np.zeros((n, 3)))
    assert check_gravity_axis(silent) is None  # no gravity-like signal: nothing to say
