"""MAVLink telemetry log reader: the real SITL tlog and synthetic tlogs written with pymavlink."""

import struct
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from insproc.errors import LogFormatError
from insproc.nav.earth import lla_difference_ned
from insproc.readers import ReadOptions, read_log
from insproc.readers.detect import detect_format
from insproc.readers.tlog import pressure_altitude_m, read_tlog
from tests.bad_files import empty_and_noise_files

SITL = Path(__file__).parent / "data" / "sitl-stationary.tlog"


@pytest.fixture(scope="module")
def sitl():
    return read_log(SITL)


def test_sitl_streams_and_rates(sitl):
    assert detect_format(SITL) == "tlog"
    assert sitl.format == "MAVLink telemetry log"
    assert sitl.metadata["firmware"].startswith("ArduPlane V4.5.0")
    assert sitl.metadata["autopilot"] == "MAV_AUTOPILOT_ARDUPILOTMEGA"
    assert sitl.imu.name == "raw_imu"
    # SCALED_IMU3 is all zeros in this log (no third IMU) and is left out
    assert [i.name for i in sitl.other_imus] == ["scaled_imu2"]
    assert 3.5 < sitl.imu.rate_hz < 4.5 and len(sitl.imu) == 3455
    assert ("IMU at 3.8 Hz in a telemetry log cannot support strapdown navigation; "
            "results will be poor") in sitl.warnings
    t0, t1 = sitl.time_span()
    assert 0 < t0 < 5 and 860 < t1 < 870  # boot clock, 864 s of log


def test_sitl_gravity_and_attitude(sitl):
    f = sitl.imu.accel.mean(axis=0)
    assert abs(np.linalg.norm(f) - 9.80) < 0.2
    assert f[2] < -9.0
    # the plane sits nose-up: the pitch seen by the accelerometer matches the truth pitch
    pitch_from_accel = np.arctan2(f[0], -f[2])
    assert abs(pitch_from_accel - np.median(sitl.truth.euler[:, 1])) < np.radians(1.0)
    assert np.all(np.abs(sitl.imu.gyro.mean(axis=0)) < 0.01)


def test_sitl_gnss_where_the_truth_is(sitl):
    g, truth = sitl.gnss, sitl.truth
    usable = g.usable()
    assert usable.sum() > 3000 and g.fix_type[0] == 0
    j = np.clip(np.searchsorted(truth.time_s, g.time_s[usable]), 0, len(truth) - 1)
    d = lla_difference_ned(g.lla[usable], np.column_stack([truth.lla[j, :2],
                                                           g.lla[usable, 2]]))
    assert np.max(np.linalg.norm(d[:, :2], axis=1)) < 5.0
    assert np.isnan(truth.lla[:, 2]).all()  # SIMSTATE has no altitude
    # GPS_RAW_INT h_acc/v_acc (mm) become sigmas
    assert g.pos_sigma_ned is not None
    assert 0.05 < np.nanmedian(g.pos_sigma_ned[usable, 0]) < 5.0
    assert np.isnan(g.vel_ned[:, 2]).all()  # no vertical velocity in GPS_RAW_INT


def test_sitl_reference_baro_mag_and_clock(sitl):
    ref = sitl.reference
    assert ref.name == "onboard estimator (GLOBAL_POSITION_INT+ATTITUDE)"
    assert sitl.dropped["GLOBAL_POSITION_INT: position not initialised (lat = lon = 0)"] > 0
    d = lla_difference_ned(ref.lla[-100:], sitl.gnss.lla[-100:])
    assert np.max(np.linalg.norm(d, axis=1)) < 5.0
    assert np.max(np.abs(ref.vel_ned)) < 0.5  # stationary
    yaw_err = np.angle(np.exp(1j * (ref.euler[-1, 2] - sitl.truth.euler[-1, 2])))
    assert abs(yaw_err) < np.radians(3.0)
    # standard-atmosphere altitude from SCALED_PRESSURE agrees with the GPS height here
    assert abs(np.median(sitl.baro.alt_m) - np.nanmedian(sitl.gnss.lla[:, 2])) < 10.0
    assert 20e-6 < np.median(np.linalg.norm(sitl.mag.field_t, axis=1)) < 70e-6
    start = datetime.fromisoformat(sitl.metadata["start_utc"])
    assert (start.year, start.month, start.day) == (2024, 4, 22)


def test_pressure_altitude():
    assert abs(pressure_altitude_m(101325.0)) < 1e-9
    assert abs(pressure_altitude_m(89874.6) - 1000.0) < 1.0  # ICAO table value


# ------------------------------------------------------------------------- synthetic

T_UNIX = 1_700_000_000.0


def _write_tlog(path, rate_hz=100.0, seconds=5.0, corrupt=False, highres=True):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = bytearray()

    def put(t_boot, msg, sender=mav):
        out.extend(struct.pack(">Q", int((T_UNIX + t_boot + 0.02) * 1e6)) + msg.pack(sender))

    n = int(seconds * rate_hz)
    for k in range(n):
        tb = 1.0 + k / rate_hz
        if highres:
            put(tb, mav.highres_imu_encode(int(tb * 1e6), 0.1, 0.2, -9.8, 0.01, 0.02, 0.03,
                                           0.2, 0.0, 0.4, 1000.0, 0, 0, 20.0, 0))
        put(tb, mav.scaled_imu_encode(int(tb * 1e3), 10, -20, -1000, 5, 0, -5, 200, 0, 400))
        if k % int(rate_hz / 5) == 0:
            fix = 0 if tb < 2.0 else 3
            put(tb, mav.heartbeat_encode(1, 3, 0, 0, 0))
            put(tb, gcs.heartbeat_encode(6, 8, 0, 0, 0), sender=gcs)
            put(tb, mav.gps_raw_int_encode(0, fix, int(-35.3 * 1e7) if fix else 0,
                                           int(149.1 * 1e7) if fix else 0, 600000, 80, 120,
                                           500, 9000, 12, 0, 1500, 2500, 300, 0))
            put(tb, mav.system_time_encode(int((T_UNIX + tb) * 1e6), int(tb * 1e3)))
    if corrupt:
        rng = np.random.default_rng(5)
        out[5000:5000] = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(out))
    return path


def test_synthetic_highres_imu_units_and_choice(tmp_path):
    log = read_log(_write_tlog(tmp_path / "fast.tlog"))
    assert log.imu.name == "highres_imu" and abs(log.imu.rate_hz - 100.0) < 0.5
    np.testing.assert_allclose(log.imu.accel[0], [0.1, 0.2, -9.8], rtol=1e-6)
    np.testing.assert_allclose(log.imu.gyro[0], [0.01, 0.02, 0.03], rtol=1e-6)
    np.testing.assert_allclose(log.mag.field_t[0], [0.2e-4, 0.0, 0.4e-4], rtol=1e-6)
    assert not any("cannot support strapdown" in w for w in log.warnings)
    # SCALED_IMU in mg and mrad/s
    scaled = log.other_imus[0]
    assert scaled.name == "scaled_imu"
    np.testing.assert_allclose(scaled.accel[0], [0.0980665, -0.196133, -9.80665], rtol=1e-9)
    np.testing.assert_allclose(scaled.gyro[0], [0.005, 0.0, -0.005], rtol=1e-9)
    # boot clock from the messages themselves
    assert abs(log.imu.time_s[0] - 1.0) < 1e-9
    chosen = read_tlog(tmp_path / "fast.tlog", ReadOptions(imu=1))
    assert chosen.imu.name == "scaled_imu"
    with pytest.raises(LogFormatError, match="IMU 4"):
        read_tlog(tmp_path / "fast.tlog", ReadOptions(imu=4))


def test_synthetic_gps_fix_velocity_sigma_and_clock(tmp_path):
    log = read_log(_write_tlog(tmp_path / "gps.tlog"))
    g = log.gnss
    assert g.fix_type[0] == 0 and np.isnan(g.lla[0, 0])
    assert g.usable().sum() == np.sum(g.time_s >= 2.0)
    ok = g.usable()
    np.testing.assert_allclose(g.vel_ned[ok][0, :2], [0.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(g.pos_sigma_ned[ok][0], [1.5, 1.5, 2.5])
    np.testing.assert_allclose(g.vel_sigma_ned[ok][0], [0.3, 0.3, 0.3])
    np.testing.assert_allclose(g.lla[ok][0, 2], 600.0)
    # GPS_RAW_INT has no boot time: placed on the boot clock through the receive time
    assert np.all(np.abs(np.diff(g.time_s) - 0.2) < 1e-3)
    assert abs(g.time_s[0] - 1.0) < 1e-3
    start = datetime.fromisoformat(log.metadata["start_utc"]).timestamp()
    assert abs(start - (T_UNIX + 1.0)) < 1e-3
    # the GCS heartbeat does not make the log a GCS log
    assert log.metadata["autopilot"] == "MAV_AUTOPILOT_ARDUPILOTMEGA"


def test_synthetic_low_rate_warning_and_corruption(tmp_path):
    log = read_log(_write_tlog(tmp_path / "slow.tlog", rate_hz=10.0, seconds=20.0,
                               corrupt=True, highres=False))
    assert log.imu.name == "scaled_imu"
    assert any(w.startswith("IMU at 10.0 Hz in a telemetry log cannot support strapdown")
               for w in log.warnings)
    assert log.dropped["MAVLink: bad data (CRC or framing errors)"] >= 1
    assert len(log.imu) >= 199


def test_empty_and_garbage(tmp_path):
    empty, noise = empty_and_noise_files(tmp_path, ".tlog")
    with pytest.raises(LogFormatError, match="empty"):
        read_tlog(empty, ReadOptions())
    with pytest.raises(LogFormatError, match="no MAVLink messages"):
        read_tlog(noise, ReadOptions())
