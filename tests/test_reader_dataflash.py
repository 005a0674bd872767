"""ArduPilot DataFlash reader: real logs (plausible physics, pymavlink agreement) and synthetic
corner cases (instances, health choice, damage, garbage)."""

from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from pymavlink import DFReader

from insproc.errors import LogFormatError
from insproc.nav.earth import lla_difference_ned
from insproc.readers import ReadOptions, read_log
from insproc.readers.dataflash import NO_IMU_WARNING, read_dataflash
from insproc.readers.dataflash_decode import DataFlashRecords
from tests.bad_files import empty_and_noise_files

from .dataflash_synth import build_log, message_format

DATA = Path(__file__).parent / "data"
COPTER = DATA / "copter-3.3-log171.bin"
PLANE_TRUNCATED = DATA / "plane-3.8-truncated.bin"
PLANE_NO_IMU = DATA / "plane-4.2-no-imu.bin"


@pytest.fixture(scope="module")
def copter():
    return read_log(COPTER)


@pytest.fixture(scope="module")
def plane38():
    return read_log(PLANE_TRUNCATED)


@pytest.fixture(scope="module")
def plane42():
    return read_log(PLANE_NO_IMU)


def _still_window(imu, seconds=5.0):
    """Sample slice of the ``seconds`` window with the least gyro activity."""
    n = int(seconds * imu.rate_hz)
    activity = np.linalg.norm(imu.gyro, axis=1)
    csum = np.concatenate([[0.0], np.cumsum(activity)])
    start = int(np.argmin(csum[n:] - csum[:-n]))
    return slice(start, start + n)


def _matched(t_from, t_to, tol):
    j = np.clip(np.searchsorted(t_from, t_to), 1, len(t_from) - 1)
    j = np.where(np.abs(t_from[j - 1] - t_to) < np.abs(t_from[j] - t_to), j - 1, j)
    return j, np.abs(t_from[j] - t_to) <= tol


# ---------------------------------------------------------------- copter 3.3 (TimeMS layout)

def test_copter_streams_and_rates(copter):
    assert copter.format == "ArduPilot DataFlash"
    assert copter.metadata["firmware"].startswith("APM:Copter V3.3")
    assert copter.metadata["vehicle_type"] == "Copter"
    imus = [copter.imu, *copter.other_imus]
    assert len(imus) == 3 and all(len(i) == 11916 for i in imus)
    assert all(abs(i.rate_hz - 50.0) < 0.5 for i in imus)
    assert copter.imu.name == "imu0" and copter.metadata["imu_instance"] == 0
    assert abs(copter.gnss.time_s.size / (copter.gnss.time_s[-1] - copter.gnss.time_s[0])
               - 5.0) < 0.3
    assert len(copter.baro) == 2383 and len(copter.mag) == 2384
    # TimeMS is the boot clock in ms: the log spans ~243 s starting ~11 s after boot
    t0, t1 = copter.time_span()
    assert 11.0 < t0 < 12.0 and 253.0 < t1 < 255.0
    assert any("50 Hz" in w for w in copter.warnings)
    assert copter.dropped == {}


def test_copter_gravity_at_rest(copter):
    still = _still_window(copter.imu)
    f = copter.imu.accel[still].mean(axis=0)
    assert abs(np.linalg.norm(f) - 9.80) < 0.3
    assert f[2] < -9.3  # level, z down: specific force points up
    assert np.all(np.abs(copter.imu.gyro[still].mean(axis=0)) < 0.01)


def test_copter_gnss_fix_handling_and_position(copter):
    g = copter.gnss
    assert g.fix_type[0] == 0  # Status 1 (NO_FIX) at the start
    usable = g.usable()
    assert 900 < usable.sum() < len(g)
    lat, lon = np.degrees(g.lla[usable, 0]), np.degrees(g.lla[usable, 1])
    # Canberra model aircraft field, within a few hundred metres
    assert np.all(np.abs(lat + 35.362) < 0.01) and np.all(np.abs(lon - 149.165) < 0.01)
    assert np.all((g.lla[usable, 2] > 500) & (g.lla[usable, 2] < 700))
    # old u-blox logs: sigmas from UBX3, of the right size once the fix settles
    assert g.pos_sigma_ned is not None
    assert np.nanmedian(g.pos_sigma_ned[usable, 0]) < 3.0


def test_copter_gps_velocity_agrees_with_ekf(copter):
    g, ref = copter.gnss, copter.reference
    assert ref.name == "ArduPilot EKF (EKF1)"
    assert ref.lla is None  # no ORGN or POS in 3.3 logs, and that is said
    assert any("no origin" in w for w in copter.warnings)
    usable = g.usable()
    j, ok = _matched(ref.time_s, g.time_s[usable], 0.1)
    dv = g.vel_ned[usable][ok, :2] - ref.vel_ned[j[ok], :2]
    assert np.max(np.linalg.norm(g.vel_ned[usable][:, :2], axis=1)) > 3.0  # it does move
    err = np.linalg.norm(dv, axis=1)
    # the receiver reports ~0.2 s late and the EKF lags in hard manoeuvres: robust statistics
    assert np.median(err) < 0.5 and np.percentile(err, 90) < 1.5


def test_copter_gps_clock(copter):
    # first 3D fix: GPS ms of week 603890000 in week 1871 at boot time T = 52.673 s
    offset = copter.metadata["gps_time_offset_s"]
    assert abs(1871 * 604800 + 603890.0 - 52.673 - offset) < 0.5
    start = datetime.fromisoformat(copter.metadata["start_utc"])
    assert (start.year, start.month) == (2015, 11)


def test_copter_baro_and_mag(copter):
    assert np.all((copter.baro.pressure_pa > 90e3) & (copter.baro.pressure_pa < 100e3))
    assert copter.mag.calibrated
    b = np.linalg.norm(copter.mag.field_t, axis=1)
    assert 40e-6 < np.median(b) < 70e-6  # Earth's field near Canberra is ~58 uT


def test_imu_choice_by_option():
    log = read_dataflash(COPTER, ReadOptions(imu=2))
    assert log.imu.name == "imu2" and [i.name for i in log.other_imus] == ["imu0", "imu1"]
    with pytest.raises(LogFormatError, match="IMU instance 7"):
        read_dataflash(COPTER, ReadOptions(imu=7))


# ------------------------------------------------------------- bulk decoder vs pymavlink

@pytest.mark.parametrize("path, wanted", [
    (COPTER, {"IMU": 400, "IMU2": 400, "GPS": 300, "BARO": 200, "EKF1": 200, "MAG": 100}),
    (PLANE_TRUNCATED, {"IMU": 45, "GPS": 5, "GPA": 5, "NKF1": 24, "POS": 23, "ORGN": 2}),
    (PLANE_NO_IMU, {"GPS": 200, "GPA": 200, "XKF1": 300, "MAG": 300, "POS": 300}),
])
def test_bulk_decoder_equals_pymavlink(path, wanted):
    records = DataFlashRecords(path.read_bytes())
    reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    got = {name: [] for name in wanted}
    while any(len(got[n]) < k for n, k in wanted.items()):
        msg = reader.recv_match(type=list(wanted))
        if msg is None:
            break
        if len(got[msg.get_type()]) < wanted[msg.get_type()]:
            got[msg.get_type()].append(msg.to_dict())
    for name, expected in got.items():
        assert len(expected) == wanted[name], name
        cols = records.columns(name)
        for col in records.formats[name].columns:
            ours = cols[col][:len(expected)]
            theirs = [m[col] for m in expected]
            if ours.dtype.kind in "SU":
                continue
            np.testing.assert_array_equal(ours, np.array(theirs, dtype=float),
                                          err_msg=f"{name}.{col}")


# ----------------------------------------------------- plane 3.8 (TimeUS, truncated file)

def test_truncated_plane_loads(plane38):
    assert plane38.metadata["firmware"].startswith("ArduPlane V3.8.2")
    assert plane38.dropped["DataFlash: truncated final record (bytes)"] > 0
    assert any("truncated" in w for w in plane38.warnings)
    assert len(plane38.imu) == 45 and len(plane38.other_imus) == 1
    assert abs(plane38.imu.rate_hz - 50.0) < 1.0
    assert abs(np.linalg.norm(plane38.imu.accel.mean(axis=0)) - 9.8) < 0.5
    assert plane38.imu.accel[:, 2].mean() < -9.0


def test_plane38_gnss_matches_ekf_position(plane38):
    g, ref = plane38.gnss, plane38.reference
    assert ref.name == "ArduPilot EKF2 (NKF1+ORGN)"
    assert np.all(g.fix_type == 3)
    np.testing.assert_allclose(g.pos_sigma_ned[0], [1.61, 1.61, 2.41])
    np.testing.assert_allclose(g.vel_sigma_ned[0], [0.51, 0.51, 0.51])
    j, ok = _matched(ref.time_s, g.time_s, 0.05)
    assert ok.sum() >= 4
    d = lla_difference_ned(g.lla[ok], ref.lla[j[ok]])
    assert np.all(np.linalg.norm(d[:, :2], axis=1) < 10.0)
    assert np.all(np.abs(d[:, 2]) < 10.0)
    start = datetime.fromisoformat(plane38.metadata["start_utc"])
    assert start.year == 2017  # GPS week 1973


# -------------------------------------------------------- plane 4.2 (no IMU, instance I)

def test_no_imu_log(plane42):
    assert plane42.imu is None and plane42.other_imus == []
    assert NO_IMU_WARNING in plane42.warnings
    assert "LOG_BITMASK" in NO_IMU_WARNING
    assert plane42.baro is None and plane42.gnss is not None
    assert plane42.metadata["firmware"] == "ArduPlane V4.2.3 (55685c43)"
    assert plane42.metadata["units"]["MAG"]["MagX"] == "0.001 Gauss"
    assert not any("MAG field unit" in w for w in plane42.warnings)


def test_plane42_geoid_and_reference(plane42):
    g, ref = plane42.gnss, plane42.reference
    und = plane42.metadata["geoid_undulation_m"]
    assert -50 < und < -47  # near Bristol the geoid is ~48 m above the ellipsoid
    # first fix: Alt 12.55 m MSL -> ellipsoidal 12.55 - Und
    assert abs(g.lla[0, 2] - (12.55 - und)) < 1e-6
    assert ref.name == "ArduPilot EKF3 (XKF1+POS)"
    ok = np.isfinite(ref.lla[:, 0])
    j, near = _matched(ref.time_s[ok], g.time_s, 0.05)
    d = lla_difference_ned(g.lla[near], ref.lla[ok][j[near]])
    assert near.sum() > 100
    assert np.median(np.linalg.norm(d[:, :2], axis=1)) < 5.0
    assert abs(np.median(d[:, 2])) < 5.0
    assert np.all(np.abs(ref.euler[:, 2]) <= np.pi)


# ------------------------------------------------------------------------ damaged files

def test_corrupt_bytes_resynchronize_and_are_counted(tmp_path):
    data = COPTER.read_bytes()
    records = DataFlashRecords(data)
    starts = np.sort(records._offsets)
    rng = np.random.default_rng(7)
    cuts = sorted(int(starts[k]) for k in (20000, 50000, 80000))
    pieces, prev, inserted = [], 0, 0
    for cut, size in zip(cuts, (17, 300, 5)):
        junk = rng.integers(0, 256, size, dtype=np.uint8)
        junk[0:2] = (0xA3, 0x95)  # a fake header makes resynchronization work for it
        pieces += [data[prev:cut], junk.tobytes()]
        prev, inserted = cut, inserted + size
    pieces.append(data[prev:])
    path = tmp_path / "corrupt.bin"
    path.write_bytes(b"".join(pieces))
    log = read_dataflash(path, ReadOptions())
    key = "DataFlash: bytes skipped to resynchronize (corrupt or undeclared records)"
    assert log.dropped[key] == inserted
    assert len(log.imu) == 11916 and len(log.gnss) == 1199
    assert any("resynchronized" in w for w in log.warnings)


def test_overwritten_bytes_lose_few_records(tmp_path):
    data = bytearray(COPTER.read_bytes())
    data[1_000_000:1_000_400] = bytes(400)
    path = tmp_path / "overwritten.bin"
    path.write_bytes(bytes(data))
    log = read_dataflash(path, ReadOptions())
    assert sum(log.dropped.values()) >= 400
    assert 11916 - 20 < len(log.imu) < 11916


def test_empty_and_garbage_files(tmp_path):
    empty, noise = empty_and_noise_files(tmp_path, ".bin", noise_bytes=50_000, seed=3)
    with pytest.raises(LogFormatError, match="empty"):
        read_dataflash(empty, ReadOptions())
    with pytest.raises(LogFormatError, match="no DataFlash records"):
        read_dataflash(noise, ReadOptions())
    with pytest.raises(LogFormatError):
        read_log(noise)
    header_only = tmp_path / "header.bin"
    header_only.write_bytes(b"\xa3\x95\x80" + bytes(40))
    with pytest.raises(LogFormatError):
        read_log(header_only)


# ------------------------------------------------------------------- synthetic layouts

IMU_I = message_format(10, "IMU", "QBffffffIIfBBHH",
                       "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz")
GPS_I = message_format(11, "GPS", "QBBIHBcLLeffffB",
                       "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U")


def _two_imu_log(tmp_path):
    t = np.arange(1.0, 3.0, 0.0025)
    n = len(t)
    healthy = {"TimeUS": t * 1e6, "I": 1, "AccZ": -9.81, "GyrZ": 0.05, "GH": 1, "AH": 1}
    sick = {"TimeUS": t * 1e6, "I": 0, "AccZ": -9.70, "GH": np.arange(n) % 2, "AH": 1}
    tg = np.arange(1.0, 3.0, 0.2)
    gps = {"TimeUS": tg * 1e6, "I": 0, "Status": [0, 0] + [3] * (len(tg) - 2),
           "GMS": 1000 * tg + 5e8, "GWk": 2300,
           "Lat": [0, 0] + [47.5] * (len(tg) - 2), "Lng": [0, 0] + [8.5] * (len(tg) - 2),
           "Alt": 400.0, "Spd": 2.0, "GCrs": 90.0, "VZ": -0.5}
    # one duplicated IMU time stamp
    dup_t = np.array([t[10]])
    dup = {"TimeUS": dup_t * 1e6, "I": 1, "AccZ": -9.81, "GH": 1, "AH": 1}
    path = tmp_path / "two_imus.bin"
    path.write_bytes(build_log([(IMU_I, healthy, t), (IMU_I, sick, t), (IMU_I, dup, dup_t),
                                (GPS_I, gps, tg)]))
    return path


def test_instance_field_and_health_choice(tmp_path):
    path = _two_imu_log(tmp_path)
    log = read_log(path)
    assert log.imu.name == "imu1"  # instance 0 is unhealthy half the time
    assert abs(log.imu.rate_hz - 400.0) < 1.0
    assert len(log.imu) == 800 and len(log.other_imus[0]) == 800
    assert log.dropped["IMU[1]: duplicated time stamp"] == 1
    np.testing.assert_allclose(log.imu.accel[:, 2], -9.81, atol=1e-6)
    chosen = read_dataflash(path, ReadOptions(imu=0))
    assert chosen.imu.name == "imu0"
    assert not any("50 Hz" in w or "only" in w for w in log.warnings)


def test_synthetic_gps_fix_and_velocity(tmp_path):
    log = read_log(_two_imu_log(tmp_path))
    g = log.gnss
    assert np.isnan(g.lla[:2, 0]).all() and list(g.fix_type[:3]) == [0, 0, 3]
    assert g.usable().sum() == len(g) - 2
    np.testing.assert_allclose(g.vel_ned[5], [0.0, 2.0, -0.5], atol=1e-6)
    np.testing.assert_allclose(np.degrees(g.lla[5, :2]), [47.5, 8.5], atol=1e-7)
    assert g.pos_sigma_ned is None  # no GPA, no UBX3
    assert log.reference is None and log.baro is None


def test_untimed_imu_is_ignored_with_a_warning(tmp_path):
    untimed = message_format(20, "IMU", "ffffff", "GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
    path = tmp_path / "untimed.bin"
    path.write_bytes(build_log([(untimed, {"AccZ": np.full(50, -9.8)}, np.arange(50.0))]))
    log = read_log(path)
    assert log.imu is None
    assert "IMU messages have no time stamp (TimeUS/TimeMS); ignored" in log.warnings
    assert NO_IMU_WARNING not in log.warnings  # IMU logging was on; the layout is the problem
