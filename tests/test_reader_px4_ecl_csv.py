"""PX4-ECL replay CSV reader: the real iris_gps.csv and small synthetic files."""

from pathlib import Path

import numpy as np
import pytest

from insproc.errors import LogFormatError
from insproc.nav.earth import gravity
from insproc.readers import detect, read_log

DATA = Path(__file__).parent / "data"
ECL = DATA / "px4-ecl-iris-gps.csv"


def test_detected_by_content(tmp_path):
    assert detect.detect_format(ECL) == "px4-ecl-csv"
    renamed = tmp_path / "replay.txt"
    renamed.write_bytes(ECL.read_bytes()[:5000])
    assert detect.detect_format(renamed) == "px4-ecl-csv"
    other = tmp_path / "other.csv"
    other.write_text("a,imu,1\nb,mag,2\n")  # sensor names but no microsecond times
    with pytest.raises(LogFormatError):
        detect.detect_format(other)


def test_iris_streams_rates_and_units():
    log = read_log(ECL)
    assert log.format == "PX4-ECL replay CSV"
    assert len(log.imu) == 7062 and (len(log.imu) - 1) / np.ptp(log.imu.time_s) == \
        pytest.approx(205, rel=0.01)
    assert len(log.gnss) == 169 and (len(log.gnss) - 1) / np.ptp(log.gnss.time_s) == \
        pytest.approx(5, rel=0.03)
    assert len(log.baro) == 6883 and len(log.mag) == 6872
    assert log.imu.time_s[-1] == pytest.approx(34.512)
    # landed at the start: IMU at rest measures gravity on -Z (FRD), rates near zero
    rest = log.imu.time_s < 15
    gyro, accel = log.imu.rates()
    f = accel[rest].mean(axis=0)
    assert np.linalg.norm(f) == pytest.approx(gravity(np.radians(47.4), 488.0), abs=0.2)
    assert f[2] < -9.7
    assert np.all(np.abs(gyro[rest].mean(axis=0)) < 0.01)
    assert np.linalg.norm(log.mag.field_t, axis=1).mean() == pytest.approx(48e-6, abs=5e-6)
    assert any("airspeed rows not used" in w for w in log.warnings)
    assert not log.dropped


def test_iris_gps_is_zurich_and_matches_baro():
    log = read_log(ECL)
    g = log.gnss
    lat, lon = np.degrees(g.lla[:, 0]), np.degrees(g.lla[:, 1])
    # PX4 SITL home: 47.3977 N, 8.5456 E (the file stores longitude before latitude)
    assert np.allclose(lat, 47.3977, atol=2e-4) and np.allclose(lon, 8.5456, atol=2e-4)
    baro_at_gps = np.interp(g.time_s, log.baro.time_s, log.baro.alt_m)
    assert np.median(np.abs(g.lla[:, 2] - baro_at_gps)) < 1.0
    # climb after take-off: GPS vertical velocity agrees with the altitude change
    dh = np.diff(g.lla[:, 2]) / np.diff(g.time_s)
    vd_mid = 0.5 * (g.vel_ned[1:, 2] + g.vel_ned[:-1, 2])
    assert np.max(-vd_mid) > 1.0 and np.median(np.abs(dh + vd_mid)) < 0.2
    assert np.all(g.fix_type == 3) and np.allclose(g.pos_sigma_ned[0], [0.5, 0.5, 0.8])


def test_landed_intervals():
    log = read_log(ECL)
    intervals = log.metadata["landed_intervals"]
    assert intervals[0][0] == pytest.approx(0.6) and intervals[0][1] == pytest.approx(20.22)
    assert intervals[-1][1] == pytest.approx(34.512)


def _write(tmp_path, rows: list[str]) -> Path:
    path = tmp_path / "replay.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def test_lat_lon_order_decided_by_motion(tmp_path):
    # moving north at 10 m/s: 1e-7 deg of latitude is 1.11 cm
    rows = ["0,imu,0,0,-9.8,0,0,0", "1000,imu,0,0,-9.8,0,0,0"]
    for k in range(20):
        lat = 473977000 + int(round(k * 0.2 * 10 / 0.0111))
        rows.append(f"{200000 * (k + 1)},gps,500000,{lat},85456000,10.0,0.0,0.0")
    log = read_log(_write(tmp_path, rows))
    assert np.degrees(log.gnss.lla[0, 0]) == pytest.approx(47.3977)
    assert any("latitude first" in a for a in log.assumptions)
    swapped = [r if ",gps," not in r else
               ",".join(r.split(",")[:3] + [r.split(",")[4], r.split(",")[3]] + r.split(",")[5:])
               for r in rows]
    log = read_log(_write(tmp_path, swapped))
    assert np.degrees(log.gnss.lla[0, 0]) == pytest.approx(47.3977)
    assert any("longitude first" in a for a in log.assumptions)


def test_bad_rows_are_counted_and_unknown_sensors_dropped(tmp_path):
    rows = ["1000,imu,0,0,-9.8,0,0,0", "2000,imu,0,0,-9.8,0,0", "3000,imu,0,0,-9.8,0,0,0",
            "3000,imu,0,0,-9.8,0,0,0", "4000,sonar,1", "x,imu,0,0,-9.8,0,0,0",
            "5000,imu,0,0,-9.8,0,0,0", "6000,imu" + ",0" * 11]
    log = read_log(_write(tmp_path, rows))
    assert len(log.imu) == 3
    assert log.dropped["rows with an unknown sensor name"] == 1
    assert log.dropped["rows with more than 10 values"] == 1
    assert log.dropped["imu: rows with missing values"] == 1
    assert sum(v for k, v in log.dropped.items() if "duplicated" in k) == 1
    assert sum(v for k, v in log.dropped.items() if "non-finite time" in k) == 1
    assert log.gnss is None and any("no gps rows" in w for w in log.warnings)
