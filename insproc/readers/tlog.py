"""MAVLink telemetry log (``.tlog``) reader.

A tlog is what a ground station recorded from the telemetry link: each MAVLink packet prefixed
by the 8-byte receive time (microseconds since the UNIX epoch). Packets are parsed with
pymavlink (one Python call per message; tlogs are small) into lists, converted to arrays once.

Clock: the autopilot's time since boot in seconds. Messages carry it themselves
(``time_boot_ms``, or ``time_usec`` for RAW_IMU / HIGHRES_IMU, which ArduPilot fills with its
boot clock); messages without one (GPS_RAW_INT, whose ``time_usec`` is UNIX time; SIMSTATE) are
placed on the boot clock through their receive time and the median offset between receive time
and boot time over all messages that carry both. Without any boot time in the file, receive
times (seconds since the first packet) are the clock.

Units as ArduPilot sends them: RAW_IMU and SCALED_IMU/2/3 in mg, mrad/s and milligauss
(ArduPilot scales accelerations by 1000 / 9.80665 and gyro by 1000), HIGHRES_IMU in SI and gauss,
GPS_RAW_INT lat/lon 1e-7 deg, alt mm MSL, vel cm/s, cog cdeg, accuracies mm and mm/s.
"""

from __future__ import annotations

from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData, Trajectory
from ..nav.attitude import wrap_angle
from .clean import clean_time
from .gps_time import log_clock_offset, set_utc_offset, unix_to_gps_seconds

FORMAT_NAME = "MAVLink telemetry log"
STANDARD_GRAVITY = 9.80665  # ArduPilot's GRAVITY_MSS, used to scale mg
MIN_STRAPDOWN_RATE_HZ = 50.0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
UINT16_UNKNOWN = 65535
UINT8_UNKNOWN = 255
#: MAVLink GPS_FIX_TYPE -> GnssData.fix_type (STATIC counts as 3D, PPP as DGPS-grade)
_FIX_FROM_MAVLINK = np.array([0, 0, 2, 3, 4, 5, 6, 3, 4], dtype=float)

#: IMU message -> (accel scale to m/s^2, gyro scale to rad/s, mag scale to tesla)
_IMU_MESSAGES = {
    "HIGHRES_IMU": (1.0, 1.0, 1e-4),
    "RAW_IMU": (STANDARD_GRAVITY * 1e-3, 1e-3, 1e-7),
    "SCALED_IMU": (STANDARD_GRAVITY * 1e-3, 1e-3, 1e-7),
    "SCALED_IMU2": (STANDARD_GRAVITY * 1e-3, 1e-3, 1e-7),
    "SCALED_IMU3": (STANDARD_GRAVITY * 1e-3, 1e-3, 1e-7),
}
_IMU_FIELDS = ["xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag"]
_WANTED = {*_IMU_MESSAGES, "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE", "SCALED_PRESSURE",
           "SIMSTATE", "HEARTBEAT", "STATUSTEXT", "SYSTEM_TIME"}


def pressure_altitude_m(pressure_pa: np.ndarray) -> np.ndarray:
    """Height (m) above the 1013.25 hPa level in the ICAO standard atmosphere (troposphere)."""
    return 44330.77 * (1.0 - (np.asarray(pressure_pa) / 101325.0) ** 0.190263)


def _collect(path: Path):
    """Parse the tlog: per message type, lists of (receive time s, source system, fields)."""
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    except Exception as exc:  # pymavlink raises plain exceptions for unreadable files
        raise LogFormatError(f"{path}: cannot open as a MAVLink telemetry log ({exc})") from None
    rows: dict[str, list] = defaultdict(list)
    bad = 0
    try:
        while True:
            # recv_msg, not recv_match(type=...): the latter's fast skipping hides bad data
            msg = conn.recv_msg()
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                bad += 1
                continue
            if kind not in _WANTED:
                continue
            rows[kind].append((msg._timestamp, msg.get_srcSystem(), msg.to_dict()))
    finally:
        conn.close()
    return rows, bad


def _vehicle_system(rows: dict) -> int | None:
    """System id of the vehicle: the sender of non-GCS heartbeats (else of most messages)."""
    counts: dict[int, int] = defaultdict(int)
    for _, sysid, fields in rows.get("HEARTBEAT", []):
        if fields.get("type") != MAV_TYPE_GCS:
            counts[sysid] += 1
    if not counts:
        for kind in ("ATTITUDE", "RAW_IMU", "GPS_RAW_INT"):
            for _, sysid, _ in rows.get(kind, []):
                counts[sysid] += 1
    return max(counts, key=counts.get) if counts else None


class _Table:
    """One message type as arrays: receive time, boot time (NaN when absent), fields."""

    def __init__(self, entries: list, boot_field: str | None, boot_scale: float):
        self.receive_s = np.array([e[0] for e in entries], dtype=float)
        self._entries = entries
        if boot_field:
            boot = self.column(boot_field) * boot_scale
            # time_usec may be UNIX time on some autopilots: only small values are boot times
            self.boot_s = np.where(boot < 1e9, boot, np.nan)
        else:
            self.boot_s = np.full(len(entries), np.nan)

    def __len__(self) -> int:
        return len(self._entries)

    def strings(self, name: str) -> list[str]:
        return [str(e[2].get(name, "")) for e in self._entries]

    def column(self, name: str) -> np.ndarray:
        return np.array([e[2].get(name, np.nan) for e in self._entries], dtype=float)


_BOOT_TIME = {"RAW_IMU": ("time_usec", 1e-6), "HIGHRES_IMU": ("time_usec", 1e-6)}


def read_tlog(path: Path, options) -> Log:
    """Read a MAVLink telemetry log into insproc's frames and units."""
    path = Path(path)
    if path.stat().st_size == 0:
        raise LogFormatError(f"{path}: file is empty; record the telemetry log again")
    rows, errors = _collect(path)
    if not rows:
        raise LogFormatError(f"{path}: no MAVLink messages found; not a telemetry log (.tlog)")
    log = Log(source=str(path), format=FORMAT_NAME)
    log.note_dropped("MAVLink: bad data (CRC or framing errors)", errors)
    sysid = _vehicle_system(rows)
    if sysid is not None:
        rows = {k: [e for e in v if e[1] == sysid] for k, v in rows.items()}
    tables = {}
    for kind, entries in rows.items():
        if entries:
            boot_field, scale = _BOOT_TIME.get(
                kind, ("time_boot_ms", 1e-3) if "time_boot_ms" in entries[0][2] else (None, 1))
            tables[kind] = _Table(entries, boot_field, scale)
    log.metadata["message_counts"] = {k: len(v) for k, v in sorted(tables.items())}
    clock = _clock(tables, log)
    _metadata(tables, log)
    autopilot = log.metadata.get("autopilot_id")
    log.imu, log.other_imus, log.mag = _read_imus(tables, clock, autopilot, options, log)
    log.gnss = _read_gnss(tables, clock, log)
    log.baro = _read_baro(tables, clock, log)
    log.reference = _read_reference(tables, clock, log)
    log.truth = _read_truth(tables, clock, log)
    _utc_clock(tables, clock, log)
    return log


def _clock(tables: dict, log: Log):
    """A function table -> log time (s) for each row, per the module docstring."""
    receive, boot = [], []
    for table in tables.values():
        ok = np.isfinite(table.boot_s) & (table.boot_s > 0)
        receive.append(table.receive_s[ok])
        boot.append(table.boot_s[ok])
    receive, boot = np.concatenate(receive), np.concatenate(boot)
    if len(boot):
        offset = float(np.median(receive - boot))
        log.metadata["time_base"] = "seconds since autopilot boot (time_boot_ms / time_usec)"
        log.metadata["receive_to_boot_offset_s"] = offset
        log.assumptions.append(
            "times are the autopilot's clock since boot (each message's time_boot_ms or "
            "time_usec); messages without one (GPS_RAW_INT, SIMSTATE) are placed on it by their "
            f"tlog receive time minus {offset:.3f} s (median receive-minus-boot offset), so "
            "they carry the telemetry latency (tens of ms)")
        if np.any(np.diff(boot[np.argsort(receive, kind="stable")]) < -1.0):
            log.warnings.append("the autopilot's boot clock jumps back during the log "
                                "(reboot?); streams are sorted by time")

        def to_log(table):
            own = table.boot_s
            return np.where(np.isfinite(own) & (own > 0), own, table.receive_s - offset)
        return to_log
    start = min(float(t.receive_s.min()) for t in tables.values())
    log.metadata["time_base"] = "seconds since the first packet (tlog receive time)"
    log.assumptions.append("no message carries the autopilot's boot time: times are the tlog "
                           "receive times, seconds since the first packet")
    return lambda table: table.receive_s - start


def _metadata(tables: dict, log: Log) -> None:
    from pymavlink import mavutil

    hb = tables.get("HEARTBEAT")
    if hb is not None:
        # the flight controller's heartbeat; gimbals, cameras etc. send MAV_AUTOPILOT_INVALID
        autopilots = hb.column("autopilot")
        flight = autopilots != MAV_AUTOPILOT_INVALID
        enums = mavutil.mavlink.enums
        if flight.any():
            autopilot = int(np.median(autopilots[flight]))
            vtype = int(np.median(hb.column("type")[flight]))
            log.metadata["autopilot_id"] = autopilot
            if autopilot in enums["MAV_AUTOPILOT"]:
                log.metadata["autopilot"] = enums["MAV_AUTOPILOT"][autopilot].name
            if vtype in enums["MAV_TYPE"]:
                log.metadata["vehicle_type"] = enums["MAV_TYPE"][vtype].name
    st = tables.get("STATUSTEXT")
    if st is not None:
        texts = st.strings("text")
        log.metadata["messages"] = texts[:100]
        fw = next((t for t in texts if "Ardu" in t and " V" in t), None)
        if fw:
            log.metadata["firmware"] = fw


def _imu_table(kind: str, table: _Table, clock, log: Log):
    acc_s, gyro_s, mag_s = _IMU_MESSAGES[kind]
    cols = [table.column(f) for f in _IMU_FIELDS]
    rows = np.column_stack([clock(table), *cols])
    if not np.any(rows[:, 1:7]):
        return None  # an instance the autopilot lacks is sent as all zeros
    rows = clean_time(rows, log, kind)
    t = rows[:, 0].copy()
    imu = ImuData(t, rows[:, 4:7] * gyro_s, rows[:, 1:4] * acc_s, name=kind.lower())
    mag = None
    if np.any(rows[:, 7:10]):
        mag = MagData(t.copy(), rows[:, 7:10] * mag_s, calibrated=True, name="mag")
    return imu, mag


def _read_imus(tables: dict, clock, autopilot, options, log: Log):
    found = []
    for kind in _IMU_MESSAGES:
        if kind not in tables:
            continue
        if kind == "RAW_IMU" and autopilot not in (None, MAV_AUTOPILOT_ARDUPILOTMEGA):
            log.warnings.append("RAW_IMU from a non-ArduPilot autopilot holds raw sensor "
                                "counts in unknown units; ignored")
            continue
        got = _imu_table(kind, tables[kind], clock, log)
        if got is not None:
            found.append(got)
    if not found:
        log.warnings.append("no IMU messages (HIGHRES_IMU, RAW_IMU, SCALED_IMU*) in the "
                            "telemetry log: request the RAW_SENSORS stream")
        return None, [], None
    if options is not None and options.imu is not None:
        if not 0 <= options.imu < len(found):
            names = ", ".join(f"{i}={imu.name}" for i, (imu, _) in enumerate(found))
            raise LogFormatError(f"{log.source}: IMU {options.imu} not in the log; it has "
                                 f"{names} (use --imu with one of these)")
        chosen = options.imu
    else:
        # HIGHRES_IMU (float SI) first when present, then the one with most samples
        chosen = max(range(len(found)), key=lambda i: (found[i][0].name == "highres_imu",
                                                       len(found[i][0]), -i))
    imu, mag = found[chosen]
    log.metadata["imu_instance"] = chosen
    log.metadata["imu_streams"] = [f[0].name for f in found]
    log.assumptions.append(
        f"IMU from {imu.name.upper()} (choose with --imu among "
        f"{', '.join(f'{i}={f[0].name}' for i, f in enumerate(found))}); ArduPilot sends "
        "RAW_IMU/SCALED_IMU* in mg (x 9.80665e-3 m/s^2), mrad/s and milligauss, body FRD, "
        "calibration applied")
    if len(imu) > 1 and imu.rate_hz < MIN_STRAPDOWN_RATE_HZ:
        log.warnings.append(f"IMU at {imu.rate_hz:.1f} Hz in a telemetry log cannot support "
                            "strapdown navigation; results will be poor")
    if mag is None:
        mag = next((m for _, m in found if m is not None), None)
    others = [f[0] for i, f in enumerate(found) if i != chosen]
    return imu, others, mag


def _read_gnss(tables: dict, clock, log: Log) -> GnssData | None:
    gps = tables.get("GPS_RAW_INT")
    if gps is None:
        log.warnings.append("no GPS_RAW_INT messages in the telemetry log")
        return None
    t = clock(gps)
    fix = _FIX_FROM_MAVLINK[np.clip(gps.column("fix_type").astype(int), 0, 8)]
    lat, lon = gps.column("lat") * 1e-7, gps.column("lon") * 1e-7
    unset = (lat == 0) & (lon == 0)
    lat[unset], lon[unset] = np.nan, np.nan
    alt_ell = gps.column("alt_ellipsoid") * 1e-3
    alt_msl = gps.column("alt") * 1e-3
    ellipsoidal = np.isfinite(alt_ell) & (alt_ell != 0)
    if ellipsoidal.any():
        alt = np.where(ellipsoidal, alt_ell, np.nan)
        undulation = float(np.median(alt_msl[ellipsoidal] - alt_ell[ellipsoidal]))
        log.metadata["geoid_undulation_m"] = undulation
        log.assumptions.append(
            "GNSS height from GPS_RAW_INT.alt_ellipsoid (WGS84); the onboard reference's MSL "
            f"heights are shifted by the same receiver undulation ({undulation:.2f} m)")
    else:
        alt = alt_msl
        log.assumptions.append(
            "GPS_RAW_INT gives only MSL altitude (alt_ellipsoid is 0): heights are kept as MSL; "
            "the constant geoid offset shifts absolute heights only, and the onboard reference "
            "(GLOBAL_POSITION_INT, also MSL) is consistent with it")
    speed, cog = gps.column("vel"), gps.column("cog")
    vel_known = (speed != UINT16_UNKNOWN) & (cog != UINT16_UNKNOWN)
    course = np.radians(cog * 0.01)
    vn = np.where(vel_known, speed * 0.01 * np.cos(course), np.nan)
    ve = np.where(vel_known, speed * 0.01 * np.sin(course), np.nan)
    vd = np.full(len(t), np.nan)
    h_acc, v_acc, s_acc = (np.where(c > 0, c * 1e-3, np.nan)
                           for c in (gps.column("h_acc"), gps.column("v_acc"),
                                     gps.column("vel_acc")))
    # eph/epv are HDOP/VDOP in hundredths (not metres, despite the names), UINT16_MAX unknown
    hdop, vdop = (np.where((c > 0) & (c != UINT16_UNKNOWN), c * 0.01, np.nan)
                  for c in (gps.column("eph"), gps.column("epv")))
    sats = gps.column("satellites_visible")
    sats = np.where((sats > 0) & (sats != UINT8_UNKNOWN), sats, np.nan)
    rows = np.column_stack([t, np.radians(lat), np.radians(lon), alt, vn, ve, vd, fix,
                            sats, h_acc, h_acc, v_acc, s_acc, s_acc, s_acc, hdop, vdop])
    rows = clean_time(rows, log, "GPS_RAW_INT")
    have_sigma = np.isfinite(rows[:, 9:12]).any()
    log.assumptions.append(
        "GPS_RAW_INT velocity: horizontal from vel and cog; it has no vertical velocity, so vD is "
        "NaN. Sigmas from h_acc (north and east), v_acc (down), vel_acc (each axis) when sent")
    log.assumptions.append(
        "GPS_RAW_INT eph/epv are HDOP/VDOP x 100 (65535 = unknown); satellites_visible taken as "
        "the satellites in the solution (0 and 255 = unknown)")
    return GnssData(rows[:, 0].copy(), rows[:, 1:4].copy(), vel_ned=rows[:, 4:7].copy(),
                    pos_sigma_ned=rows[:, 9:12].copy() if have_sigma else None,
                    vel_sigma_ned=rows[:, 12:15].copy() if have_sigma else None,
                    fix_type=rows[:, 7].copy(), num_sats=rows[:, 8].copy(),
                    hdop=rows[:, 15].copy(), vdop=rows[:, 16].copy(), name="gnss")


def _utc_clock(tables: dict, clock, log: Log) -> None:
    """Map the log clock to GPS time / UTC from SYSTEM_TIME.time_unix_usec (else from
    GPS_RAW_INT.time_usec, which ArduPilot fills with UNIX time once the receiver has it)."""
    for kind, field in (("SYSTEM_TIME", "time_unix_usec"), ("GPS_RAW_INT", "time_usec")):
        table = tables.get(kind)
        if table is None:
            continue
        t = clock(table)
        unix_s = table.column(field) * 1e-6
        plausible = unix_s > 1e9  # after 2001: a real UNIX time, not a boot time or 0
        offset = log_clock_offset(t[plausible], unix_s[plausible])
        if offset is None:
            continue
        t0 = log.time_span()[0]
        log.metadata["gps_time_offset_s"] = unix_to_gps_seconds(offset + t0) - t0
        log.metadata["start_utc"] = datetime.fromtimestamp(offset + t0,
                                                           tz=timezone.utc).isoformat()
        set_utc_offset(log, offset, f"{kind}.{field} (UNIX time)")
        log.assumptions.append(f"gps_time_offset_s from {kind}.{field} (UNIX time): GPS time "
                               "(s since 1980-01-06) = log time + offset")
        return


def _read_baro(tables: dict, clock, log: Log) -> BaroData | None:
    sp = tables.get("SCALED_PRESSURE")
    if sp is None:
        return None
    pressure = sp.column("press_abs") * 100.0
    rows = np.column_stack([clock(sp), pressure_altitude_m(pressure), pressure])
    rows = clean_time(rows[pressure > 0], log, "SCALED_PRESSURE")
    log.assumptions.append("barometric altitude from SCALED_PRESSURE.press_abs (hPa) with the "
                           "ICAO standard atmosphere, above the 1013.25 hPa level")
    return BaroData(rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy(), name="baro")


def _interp_euler(t: np.ndarray, t_att: np.ndarray, euler: np.ndarray) -> np.ndarray:
    out = np.full((len(t), 3), np.nan)
    inside = (t >= t_att[0]) & (t <= t_att[-1])
    for j in range(3):
        out[inside, j] = np.interp(t[inside], t_att, np.unwrap(euler[:, j]))
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def _read_reference(tables: dict, clock, log: Log) -> Trajectory | None:
    gpi, att = tables.get("GLOBAL_POSITION_INT"), tables.get("ATTITUDE")
    euler_att = None
    if att is not None:
        a = np.column_stack([clock(att), att.column("roll"), att.column("pitch"),
                             att.column("yaw")])
        a = clean_time(a, log, "ATTITUDE")
        euler_att = (a[:, 0], a[:, 1:4])
    if gpi is None:
        if euler_att is None:
            return None
        return Trajectory(euler_att[0].copy(), euler=euler_att[1].copy(),
                          name="onboard estimator (ATTITUDE)")
    lat, lon = gpi.column("lat") * 1e-7, gpi.column("lon") * 1e-7
    undulation = log.metadata.get("geoid_undulation_m", 0.0)
    rows = np.column_stack([clock(gpi), np.radians(lat), np.radians(lon),
                            gpi.column("alt") * 1e-3 - undulation, gpi.column("vx") * 0.01,
                            gpi.column("vy") * 0.01, gpi.column("vz") * 0.01])
    # until its estimator has an origin the autopilot sends positions near lat = lon = 0 (its
    # local offsets); nobody flies within a kilometre of that point in the Gulf of Guinea
    valid = (np.abs(lat) > 0.01) | (np.abs(lon) > 0.01)
    log.note_dropped("GLOBAL_POSITION_INT: position not initialised (lat = lon = 0)",
                     int((~valid).sum()))
    rows = clean_time(rows[valid], log, "GLOBAL_POSITION_INT")
    t = rows[:, 0].copy()
    euler = _interp_euler(t, *euler_att) if euler_att is not None and len(euler_att[0]) > 1 \
        else None
    name = "onboard estimator (GLOBAL_POSITION_INT" + ("+ATTITUDE)" if euler is not None else ")")
    return Trajectory(t, lla=rows[:, 1:4].copy(), vel_ned=rows[:, 4:7].copy(), euler=euler,
                      name=name)


def _read_truth(tables: dict, clock, log: Log) -> Trajectory | None:
    sim = tables.get("SIMSTATE")
    if sim is None:
        return None
    lat, lon = sim.column("lat") * 1e-7, sim.column("lng") * 1e-7
    rows = np.column_stack([clock(sim), np.radians(lat), np.radians(lon),
                            np.full(len(sim), np.nan), sim.column("roll"),
                            sim.column("pitch"), sim.column("yaw")])
    rows = clean_time(rows, log, "SIMSTATE")
    log.assumptions.append("truth from SIMSTATE (ArduPilot SITL): lat/lng 1e-7 deg, attitude "
                           "in rad; SIMSTATE has no altitude, so truth heights are NaN")
    return Trajectory(rows[:, 0].copy(), lla=rows[:, 1:4].copy(), euler=rows[:, 4:7].copy(),
                      name="simulator truth (SIMSTATE)")
