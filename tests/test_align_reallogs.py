"""Alignment on real (and simulator-recorded) logs against their onboard estimators / truth.

The insproc readers for these formats are written on other branches, so the few messages needed
are read here with pymavlink / pyulog into a :class:`insproc.log.Log` (FRD, NED, SI).
"""

import datetime
import math
from pathlib import Path

import numpy as np
import pytest

from insproc.config import IMU_PRESETS
from insproc.estimation.align import align
from insproc.estimation.stationary import detect_stationary
from insproc.log import GnssData, ImuData, Log, MagData, Trajectory
from insproc.nav.attitude import euler_from_quat, wrap_angle

DATA = Path(__file__).parent / "data"
DEG = math.pi / 180.0
GPS_EPOCH = datetime.datetime(1980, 1, 6, tzinfo=datetime.timezone.utc)


def _mavlink_rows(path, types):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    rows = {t: [] for t in types}
    while True:
        msg = conn.recv_match(type=types)
        if msg is None:
            return rows
        rows[msg.get_type()].append(msg.to_dict())


def _col(rows, *keys, scale=1.0):
    return np.array([[r[k] for k in keys] for r in rows], dtype=float) * scale


@pytest.fixture(scope="module")
def copter_log():
    """ArduCopter 3.3 DataFlash: IMU, GPS (boot time in T), MAG (mGauss), EKF1 (deg)."""
    rows = _mavlink_rows(DATA / "copter-3.3-log171.bin", ["IMU", "GPS", "MAG", "EKF1"])
    imu = rows["IMU"]
    gps = [r for r in rows["GPS"] if r["Status"] >= 3]
    spd, crs = _col(gps, "Spd")[:, 0], _col(gps, "GCrs")[:, 0] * DEG
    vel = np.stack([spd * np.cos(crs), spd * np.sin(crs), _col(gps, "VZ")[:, 0]], axis=1)
    lla = _col(gps, "Lat", "Lng", "Alt")
    lla[:, :2] *= DEG
    first = gps[0]
    start = GPS_EPOCH + datetime.timedelta(weeks=first["Week"],
                                           milliseconds=first["TimeMS"] - first["T"],
                                           seconds=-17)  # GPS-UTC leap seconds in 2015
    t_g = _col(gps, "T", scale=1e-3)[:, 0]
    return Log(
        source="copter-3.3-log171.bin", format="dataflash",
        imu=ImuData(_col(imu, "TimeMS", scale=1e-3)[:, 0], _col(imu, "GyrX", "GyrY", "GyrZ"),
                    _col(imu, "AccX", "AccY", "AccZ")),
        gnss=GnssData(t_g, lla, vel_ned=vel, fix_type=np.full(len(t_g), 3)),
        mag=MagData(_col(rows["MAG"], "TimeMS", scale=1e-3)[:, 0],
                    _col(rows["MAG"], "MagX", "MagY", "MagZ", scale=1e-7), calibrated=True),
        reference=Trajectory(_col(rows["EKF1"], "TimeMS", scale=1e-3)[:, 0],
                             euler=_col(rows["EKF1"], "Roll", "Pitch", "Yaw", scale=DEG),
                             name="EKF1"),
        metadata={"start_utc": start})


def test_copter_handled_then_still(copter_log):
    periods = detect_stationary(copter_log.imu, copter_log.gnss)
    # handled by hand until ~15 s after the log starts at 11.5 s
    assert periods and periods[0].start_s > 15.0
    al = align(copter_log, IMU_PRESETS["consumer"])
    assert al.window is not None and al.window[1] - al.window[0] > 30.0
    assert al.heading_source == "mag" and al.stationary
    rd = al.reference_difference
    assert abs(rd["roll_deg"]) < 3.0 and abs(rd["pitch_deg"]) < 3.0
    # measured: compass heading 13 deg from EKF1 at rest (EKF1 still on its own compass
    # fusion); the GNSS-motion heading during the take-off 7 deg from EKF1, 2.5 sigma
    assert abs(rd["yaw_deg"]) < 15.0
    mo = align(copter_log, IMU_PRESETS["consumer"], heading_source="motion")
    assert not mo.stationary and mo.euler_sigma[2] < 5 * DEG
    assert abs(mo.reference_difference["yaw_deg"]) < 10.0
    assert abs(mo.reference_difference["roll_deg"]) < 5.0
    assert not any("magnetometer disagrees" in w for w in al.warnings)


@pytest.fixture(scope="module")
def sitl_tlog():
    """ArduPilot SITL telemetry, stationary, noise-free: RAW_IMU (mg, mrad/s, mGauss),
    GPS_RAW_INT, SIMSTATE (truth), SYSTEM_TIME (date)."""
    rows = _mavlink_rows(DATA / "sitl-stationary.tlog",
                         ["RAW_IMU", "GPS_RAW_INT", "SIMSTATE", "SYSTEM_TIME"])
    raw = rows["RAW_IMU"]
    t = _col(raw, "time_usec", scale=1e-6)[:, 0]
    keep = np.concatenate([[True], np.diff(t) > 0])
    g0 = 9.80665e-3
    gps = [r for r in rows["GPS_RAW_INT"] if r["fix_type"] >= 3 and r["time_usec"] > 0]
    t_g = _col(gps, "time_usec", scale=1e-6)[:, 0]
    lla = _col(gps, "lat", "lon", "alt", scale=1.0)
    lla[:, :2] *= 1e-7 * DEG
    lla[:, 2] *= 1e-3
    spd, cog = _col(gps, "vel", scale=0.01)[:, 0], _col(gps, "cog", scale=0.01 * DEG)[:, 0]
    vel = np.stack([spd * np.cos(cog), spd * np.sin(cog), 0 * spd], axis=1)
    clock = next(r for r in rows["SYSTEM_TIME"] if r["time_unix_usec"] > 0)
    start = clock["time_unix_usec"] * 1e-6 - clock["time_boot_ms"] * 1e-3
    sim = rows["SIMSTATE"]
    # SIMSTATE carries no time of its own: it is sent with RAW_IMU, one per RAW_IMU here
    n = min(len(sim), len(raw))
    truth = Trajectory(t[:n], euler=_col(sim[:n], "roll", "pitch", "yaw"), name="SIMSTATE")
    return Log(
        source="sitl-stationary.tlog", format="tlog",
        imu=ImuData(t[keep], _col(raw, "xgyro", "ygyro", "zgyro", scale=1e-3)[keep],
                    _col(raw, "xacc", "yacc", "zacc", scale=g0)[keep]),
        gnss=GnssData(t_g, lla, vel_ned=vel, fix_type=np.full(len(t_g), 3)),
        mag=MagData(t[keep], _col(raw, "xmag", "ymag", "zmag", scale=1e-7)[keep],
                    calibrated=True),
        truth=truth, metadata={"start_utc": start})


def test_sitl_tlog_against_simulator_truth(sitl_tlog):
    periods = detect_stationary(sitl_tlog.imu, sitl_tlog.gnss)
    span = sitl_tlog.imu.time_s[-1] - sitl_tlog.imu.time_s[0]
    assert sum(p.duration_s for p in periods) > 0.8 * span
    al = align(sitl_tlog, IMU_PRESETS["consumer"])
    truth = sitl_tlog.truth
    e_true = np.array([np.interp(al.time_s, truth.time_s, np.unwrap(truth.euler[:, k]))
                       for k in range(3)])
    err = np.degrees(wrap_angle(al.euler - e_true))
    assert abs(err[0]) < 0.3 and abs(err[1]) < 0.3  # noise-free: only mg quantization
    assert al.heading_source == "mag"
    assert abs(err[2]) < 3 * math.degrees(al.euler_sigma[2])


def _ulog_log(name):
    from pyulog import ULog

    u = ULog(str(DATA / name), ["sensor_combined", "vehicle_gps_position", "sensor_gps",
                                 "vehicle_magnetometer", "vehicle_attitude"])
    topics = {d.name: d.data for d in u.data_list if d.multi_id == 0}
    sc = topics["sensor_combined"]
    t = sc["timestamp"] * 1e-6
    imu = ImuData(t, np.stack([sc[f"gyro_rad[{k}]"] for k in range(3)], 1).astype(float),
                  np.stack([sc[f"accelerometer_m_s2[{k}]"] for k in range(3)], 1).astype(float))
    g = topics.get("vehicle_gps_position") or topics["sensor_gps"]
    if "latitude_deg" in g:
        lat, lon, alt = g["latitude_deg"], g["longitude_deg"], g["altitude_msl_m"]
    else:
        lat, lon, alt = g["lat"] * 1e-7, g["lon"] * 1e-7, g["alt"] * 1e-3
    lla = np.stack([np.radians(lat), np.radians(lon), alt], 1).astype(float)
    vel = np.stack([g["vel_n_m_s"], g["vel_e_m_s"], g["vel_d_m_s"]], 1).astype(float)
    gnss = GnssData(g["timestamp"] * 1e-6, lla, vel_ned=vel, fix_type=g["fix_type"].astype(int))
    m = topics["vehicle_magnetometer"]
    mag = MagData(m["timestamp"] * 1e-6,
                  np.stack([m[f"magnetometer_ga[{k}]"] for k in range(3)], 1) * 1e-4,
                  calibrated=True)
    a = topics["vehicle_attitude"]
    q = np.stack([a[f"q[{k}]"] for k in range(4)], 1).astype(float)
    ref = Trajectory(a["timestamp"] * 1e-6, euler=euler_from_quat(q), name="vehicle_attitude")
    utc = g["time_utc_usec"][g["time_utc_usec"] > 0]
    meta = {"start_utc": float(utc[0]) * 1e-6} if len(utc) else {}
    return Log(source=name, format="ulog", imu=imu, gnss=gnss, mag=mag, reference=ref,
               metadata=meta)


@pytest.mark.parametrize("name", ["vtol-cubeorange-short.ulg", "sitl-events.ulg"])
def test_px4_logs_against_ekf2(name):
    log = _ulog_log(name)
    al = align(log, IMU_PRESETS["consumer"])
    assert al.stationary and al.heading_source == "mag"
    rd = al.reference_difference
    assert abs(rd["roll_deg"]) < 2.0 and abs(rd["pitch_deg"]) < 2.0
    assert abs(rd["yaw_deg"]) < 3 * math.degrees(al.euler_sigma[2])
