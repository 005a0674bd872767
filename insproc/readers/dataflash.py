"""ArduPilot DataFlash (``.bin``) reader.

Records are located and decoded in bulk by :mod:`insproc.readers.dataflash_decode`; this module
maps ArduPilot's messages onto the :class:`insproc.log.Log` model:

* IMU (``IMU[I]`` or ``IMU``/``IMU2``/``IMU3``): GyrX/Y/Z rad/s, AccX/Y/Z m/s^2 specific force,
  already in the body FRD frame;
* GPS + GPA (accuracies), or GPS + UBX3 in old u-blox logs;
* BARO (Alt m above the arming/boot reference, Press Pa), MAG (milligauss, calibrated);
* the onboard estimator (XKF1 / NKF1 / EKF1 with ORGN or POS, else ATT + POS) as the reference.

The log clock is the autopilot's time since boot (``TimeUS``, or ``TimeMS`` in old logs) in
seconds. Old (copter 3.3 era) GPS messages carry the GPS millisecond of week in ``TimeMS`` and
the boot time in ``T``; that is recognised by the presence of ``Week`` and ``T`` columns.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData, Trajectory
from ..nav.attitude import wrap_angle
from ..nav.earth import ned_to_lla
from .clean import clean_time
from .dataflash_decode import Columns, DataFlashRecords
from .gps_time import gps_seconds, gps_to_utc, log_clock_offset
from .installation import apply_installation_parameters

FORMAT_NAME = "ArduPilot DataFlash"
MILLIGAUSS_TO_TESLA = 1e-7
NO_IMU_WARNING = ("no IMU messages: the log was recorded with IMU logging off (LOG_BITMASK); "
                  "enable IMU logging")
#: AP_GPS::GPS_Status -> GnssData.fix_type (NO_GPS and NO_FIX are both "no fix")
_FIX_FROM_STATUS = np.array([0, 0, 2, 3, 4, 5, 6], dtype=float)
_ESTIMATORS = [("XKF1", "EKF3"), ("NKF1", "EKF2"), ("EKF1", "EKF")]
_LOW_IMU_RATE_HZ = 100.0


class _Messages:
    """Decoded columns per message name, decoded once on first use."""

    def __init__(self, records: DataFlashRecords, log: Log):
        self.records = records
        self._log = log
        self._cache: dict[str, Columns | None] = {}

    def get(self, name: str, timed: bool = True) -> Columns | None:
        """Columns of message ``name``; with ``timed``, None (and a warning) when the
        message has no time column (very old firmware), since it cannot be placed in time."""
        if name not in self._cache:
            self._cache[name] = self.records.columns(name)
        cols = self._cache[name]
        if timed and cols is not None and message_time_s(cols) is None:
            warning = f"{name} messages have no time stamp (TimeUS/TimeMS); ignored"
            if warning not in self._log.warnings:
                self._log.warnings.append(warning)
            return None
        return cols

    def instances(self, names: list[str]) -> dict[int, Columns]:
        """Instances of a sensor message: split by the ``I`` column when the first name has
        one (newer firmware), else one instance per name (``IMU``, ``IMU2``, ``IMU3``)."""
        base = self.get(names[0])
        if base is not None and "I" in base:
            found = np.unique(base["I"])
            if len(found) == 1:
                return {int(found[0]): base}
            out = {}
            for inst in found:
                out[int(inst)] = base.subset(base["I"] == inst)
            return out
        return {i: cols for i, name in enumerate(names) if (cols := self.get(name)) is not None}


def message_time_s(cols: Mapping) -> np.ndarray | None:
    """Log clock (s since boot) of each record of one message, or None when it has no time."""
    if "T" in cols and "Week" in cols:  # old GPS layout: TimeMS is GPS ms of week
        return cols["T"] * 1e-3
    if "TimeUS" in cols:
        return cols["TimeUS"] * 1e-6
    if "TimeMS" in cols:
        return cols["TimeMS"] * 1e-3
    return None


def _first(cols: Mapping, *names: str) -> np.ndarray | None:
    for n in names:
        if n in cols:
            return cols[n]
    return None


def read_dataflash(path: Path, options) -> Log:
    """Read an ArduPilot DataFlash ``.bin`` log into insproc's frames and units."""
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise LogFormatError(f"{path}: file is empty; copy the .bin log from the vehicle again")
    records = DataFlashRecords(data)
    data_records = records.record_count - records.count("FMT")
    if not records.formats or data_records <= 0:
        raise LogFormatError(
            f"{path}: no DataFlash records found (no FMT and data records); not an ArduPilot "
            ".bin log, or damaged beyond repair")
    log = Log(source=str(path), format=FORMAT_NAME)
    log.metadata["message_counts"] = {n: records.count(n) for n in sorted(records.formats)
                                      if records.count(n)}
    log.metadata["time_base"] = "seconds since autopilot boot (DataFlash TimeUS / TimeMS)"
    log.assumptions.append("times are the autopilot's clock since boot (TimeUS, or TimeMS in "
                           "old logs), in seconds")
    _note_damage(records, log)
    msgs = _Messages(records, log)
    _read_metadata(msgs, log)

    try:
        log.imu, log.other_imus = _read_imus(msgs, options, log)
        undulation = _geoid_undulation(msgs, log)
        log.gnss = _read_gnss(msgs, undulation, log)
    except KeyError as exc:
        raise LogFormatError(f"{path}: damaged DataFlash format records (an IMU or GPS message "
                             f"lacks its column {exc}); the log cannot be read") from None
    log.baro = _optional(log, "BARO", _read_baro, msgs, log)
    log.mag = _optional(log, "MAG", _read_mag, msgs, log)
    log.reference = _optional(log, "onboard estimator", _read_reference, msgs, undulation, log)
    if "gps_time_offset_s" in log.metadata:
        t0 = log.time_span()[0]
        if np.isfinite(t0):
            start = gps_to_utc(log.metadata["gps_time_offset_s"] + t0)
            log.metadata["start_utc"] = start.isoformat()
    return log


def _optional(log: Log, what: str, read, *args):
    """An optional stream, or None with a warning when damaged format records (FMT) renamed
    one of its columns."""
    try:
        return read(*args)
    except KeyError as exc:
        log.warnings.append(f"{what}: damaged DataFlash format record (no column {exc}); the "
                            "stream is left out")
        return None


def _note_damage(records: DataFlashRecords, log: Log) -> None:
    if records.skipped_bytes:
        log.note_dropped("DataFlash: bytes skipped to resynchronize (corrupt or undeclared "
                         "records)", records.skipped_bytes)
        log.warnings.append(f"{records.skipped_bytes} corrupt or undeclared byte(s) skipped; "
                            "reading resynchronized on the next valid record")
    if records.truncated_bytes:
        log.note_dropped("DataFlash: truncated final record (bytes)", records.truncated_bytes)
        log.warnings.append(f"file ends mid-record (truncated log): the last "
                            f"{records.truncated_bytes} byte(s) were ignored")
    if records.undecodable:
        log.warnings.append("message formats not decodable (ignored): "
                            + ", ".join(sorted(records.undecodable)))


def _strings(cols: Mapping | None, name: str) -> list[str]:
    if cols is None or name not in cols:
        return []
    return [v.split(b"\x00", 1)[0].decode("ascii", "replace") for v in cols[name]]


def _read_metadata(msgs: _Messages, log: Log) -> None:
    texts = _strings(msgs.get("MSG", timed=False), "Message")
    log.metadata["messages"] = texts[:100]
    firmware = (_strings(msgs.get("VER", timed=False), "FWS") or [None])[0]
    if not firmware:
        firmware = next((t for t in texts if re.search(r"(Ardu\w+|APM:\w+) V\d", t)), None)
    if firmware:
        log.metadata["firmware"] = firmware
        kind = re.search(r"(Copter|Plane|Rover|Sub|Tracker|Blimp|Heli)", firmware)
        if kind:
            log.metadata["vehicle_type"] = kind.group(1)
    parm = msgs.get("PARM", timed=False)
    if parm is not None:
        log.metadata["parameters"] = dict(zip(_strings(parm, "Name"),
                                              parm["Value"].tolist()))
        apply_installation_parameters(log, log.metadata["parameters"], "ArduPilot")
    units = _field_units(msgs)
    if units:
        log.metadata["units"] = {m: {c: (f"{u}" if k in (0.0, 1.0) else f"{k:.6g} {u}")
                                     for c, (u, k) in cols.items()} for m, cols in units.items()}
        unit, mult = units.get("MAG", {}).get("MagX", (None, None))
        if unit is not None and not (unit == "Gauss" and np.isclose(mult, 1e-3, rtol=1e-4)):
            log.warnings.append(f"MAG field unit declared as {mult:g} {unit}, expected milligauss; "
                                "magnetometer values may be scaled wrongly")


def _field_units(msgs: _Messages) -> dict[str, dict[str, tuple[str, float]]]:
    """(unit label, multiplier) of the columns of the messages we read, from FMTU + UNIT +
    MULT (newer logs); multiplier 0 means "no multiplier"."""
    fmtu = msgs.get("FMTU", timed=False)
    unit = msgs.get("UNIT", timed=False)
    mult = msgs.get("MULT", timed=False)
    if fmtu is None or unit is None:
        return {}
    labels = {chr(int(i) & 0xFF): lab for i, lab in zip(unit["Id"], _strings(unit, "Label"))}
    mults = {} if mult is None else {chr(int(i) & 0xFF): float(m)
                                    for i, m in zip(mult["Id"], mult["Mult"])}
    types = fmtu["FmtType"].astype(int).tolist()
    by_type = dict(zip(types, zip(_strings(fmtu, "UnitIds"), _strings(fmtu, "MultIds"))))
    out = {}
    for name in ("IMU", "GPS", "GPA", "BARO", "MAG", "XKF1", "NKF1", "POS", "ATT"):
        fmt = msgs.records.formats.get(name)
        if fmt is None or fmt.type_id not in by_type:
            continue
        unit_ids, mult_ids = by_type[fmt.type_id]
        mult_ids = mult_ids.ljust(len(unit_ids), "-")
        out[name] = {col: (labels[u], mults.get(m, 0.0))
                     for col, u, m in zip(fmt.columns, unit_ids, mult_ids)
                     if labels.get(u)}
    return out


def _imu_health(cols: Mapping) -> float:
    """Fraction of samples with gyro and accel healthy (1 when the log has no flags)."""
    gh, ah = _first(cols, "GH", "GyHlt"), _first(cols, "AH", "AcHlt")
    ok = np.ones(len(cols["GyrX"]), dtype=bool)
    for flag in (gh, ah):
        if flag is not None:
            ok &= flag > 0
    return float(ok.mean()) if len(ok) else 0.0


def _imu_error_growth(cols: Mapping) -> float:
    growth = 0.0
    for err in (_first(cols, "ErrG", "EG"), _first(cols, "ErrA", "EA")):
        if err is not None and len(err):
            growth += float(err[-1] - err[0])
    return growth


def _read_imus(msgs: _Messages, options, log: Log) -> tuple[ImuData | None, list[ImuData]]:
    instances = msgs.instances(["IMU", "IMU2", "IMU3"])
    if not instances:
        if not any(msgs.records.count(n) for n in ("IMU", "IMU2", "IMU3")):
            log.warnings.append(NO_IMU_WARNING)
        return None, []
    streams, scores = {}, {}
    for inst, cols in instances.items():
        t = message_time_s(cols)
        rows = np.column_stack([t, cols["GyrX"], cols["GyrY"], cols["GyrZ"],
                                cols["AccX"], cols["AccY"], cols["AccZ"]])
        rows = clean_time(rows, log, f"IMU[{inst}]")
        streams[inst] = ImuData(rows[:, 0].copy(), rows[:, 1:4].copy(), rows[:, 4:7].copy(),
                                increments=False, name=f"imu{inst}")
        health = _imu_health(cols)
        # healthy first, then most samples, then fewest new errors, then lowest instance
        scores[inst] = (health >= 0.95, len(rows), -_imu_error_growth(cols), -inst)
    if options is not None and options.imu is not None:
        if options.imu not in streams:
            raise LogFormatError(
                f"{log.source}: IMU instance {options.imu} not in the log; it has "
                f"{', '.join(str(i) for i in sorted(streams))} (use --imu with one of these)")
        chosen = options.imu
        log.assumptions.append(f"IMU instance {chosen} used (--imu)")
    else:
        chosen = max(scores, key=scores.get)
        if len(streams) > 1:
            log.assumptions.append(
                f"IMU instance {chosen} used of {sorted(streams)} (healthy, most samples; "
                "choose another with --imu)")
    log.metadata["imu_instance"] = chosen
    imu = streams.pop(chosen)
    if len(imu) > 1 and imu.rate_hz < _LOW_IMU_RATE_HZ:
        log.warnings.append(
            f"IMU logged at only {imu.rate_hz:.0f} Hz (ArduPilot's default); strapdown accuracy "
            "suffers during manoeuvres: enable fast IMU logging (LOG_BITMASK IMU_FAST) for "
            "400 Hz logs")
    log.assumptions.append("ArduPilot IMU axes are the vehicle body frame (FRD), board "
                           "orientation already applied; accelerations are specific force")
    return imu, [streams[i] for i in sorted(streams)]


def _match_nearest(t_from: np.ndarray, t_to: np.ndarray, tol_s: float) -> np.ndarray:
    """Index into ``t_from`` nearest each ``t_to`` (within ``tol_s``), -1 where none."""
    if len(t_from) == 0:
        return np.full(len(t_to), -1)
    order = np.argsort(t_from, kind="stable")
    ts = t_from[order]
    j = np.clip(np.searchsorted(ts, t_to), 1, max(len(ts) - 1, 1))
    j0 = np.clip(j - 1, 0, len(ts) - 1)
    j1 = np.clip(j, 0, len(ts) - 1)
    pick = np.where(np.abs(ts[j1] - t_to) < np.abs(ts[j0] - t_to), j1, j0)
    idx = order[pick]
    return np.where(np.abs(t_from[idx] - t_to) <= tol_s, idx, -1)


def _gathered(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    out = np.where(idx >= 0, values[np.maximum(idx, 0)], np.nan)
    return np.where(out > 0, out, np.nan)  # 0 accuracy means "not reported"


def _primary_gps(msgs: _Messages) -> tuple[int, dict] | None:
    gps = msgs.instances(["GPS", "GPS2"])
    if not gps:
        return None
    best = max(gps, key=lambda i: (int((gps[i]["Status"] >= 3).sum()), -i))
    return best, gps[best]


def _geoid_undulation(msgs: _Messages, log: Log) -> float | None:
    """Geoid undulation (MSL height minus ellipsoidal height, ArduPilot's sign) reported by the
    receiver in GPA.Und, or None when the log has none."""
    found = _primary_gps(msgs)
    gpa = msgs.instances(["GPA", "GPA2"]).get(found[0]) if found else None
    if gpa is not None and "Und" in gpa:
        und = gpa["Und"][np.isfinite(gpa["Und"]) & (gpa["Und"] != 0)]
        if len(und):
            value = float(np.median(und))
            log.assumptions.append(
                "GPS altitude is above mean sea level; converted to WGS84 ellipsoidal height "
                f"with the receiver's geoid undulation GPA.Und = {value:.2f} m (h = Alt - Und); "
                "the same correction is applied to the onboard estimator's heights")
            log.metadata["geoid_undulation_m"] = value
            return value
    log.assumptions.append(
        "GPS altitude is above mean sea level and the log reports no geoid undulation: heights "
        "are kept as MSL (not ellipsoidal). The geoid offset is constant over a flight area, so "
        "it shifts absolute heights only; relative heights and the comparison with the onboard "
        "estimator (also MSL) are unaffected")
    return None


def _read_gnss(msgs: _Messages, undulation: float | None, log: Log) -> GnssData | None:
    found = _primary_gps(msgs)
    if found is None:
        log.warnings.append("no GPS messages in the log")
        return None
    inst, gps = found
    t = message_time_s(gps)
    lat, lon = gps["Lat"].copy(), gps["Lng"].copy()
    unset = (lat == 0) & (lon == 0)
    lat[unset], lon[unset] = np.nan, np.nan
    alt = gps["Alt"] - (undulation or 0.0)
    course = np.radians(gps["GCrs"])
    vel = np.column_stack([gps["Spd"] * np.cos(course), gps["Spd"] * np.sin(course), gps["VZ"]])
    status = np.clip(gps["Status"].astype(int), 0, len(_FIX_FROM_STATUS) - 1)
    fix = _FIX_FROM_STATUS[status]
    pos_sigma, vel_sigma = _gnss_sigmas(msgs, inst, t, log)
    hdop, vdop = _gnss_dops(msgs, inst, gps, t, log)
    # a 3D fix without satellites cannot be: NSats 0 means the driver does not report them
    sats = np.where(gps["NSats"] > 0, gps["NSats"], np.nan)
    rows = np.column_stack([t, np.radians(lat), np.radians(lon), alt, vel, fix,
                            sats, pos_sigma, vel_sigma,
                            np.full(len(t), np.nan) if hdop is None else hdop,
                            np.full(len(t), np.nan) if vdop is None else vdop])
    rows = clean_time(rows, log, f"GPS[{inst}]")
    have_sigma = np.isfinite(rows[:, 9:12]).any()
    gnss = GnssData(rows[:, 0].copy(), rows[:, 1:4].copy(), vel_ned=rows[:, 4:7].copy(),
                    pos_sigma_ned=rows[:, 9:12].copy() if have_sigma else None,
                    vel_sigma_ned=rows[:, 12:15].copy() if have_sigma else None,
                    fix_type=rows[:, 7].copy(), num_sats=rows[:, 8].copy(),
                    hdop=None if hdop is None else rows[:, 15].copy(),
                    vdop=None if vdop is None else rows[:, 16].copy(), name="gnss")
    log.assumptions.append("GPS velocity from ground speed, ground course and VZ (down "
                           "positive): vN = Spd cos(GCrs), vE = Spd sin(GCrs), vD = VZ")
    _gps_clock(gps, t, log)
    return gnss


def _gnss_sigmas(msgs: _Messages, inst: int, t: np.ndarray, log: Log):
    """(N, 3) position and velocity 1-sigma for each GPS row from GPA (or UBX3 in old logs)."""
    nan3 = np.full((len(t), 3), np.nan)
    gpa = msgs.instances(["GPA", "GPA2"]).get(inst)
    if gpa is not None:
        idx = _match_nearest(message_time_s(gpa), t, 0.1)
        h, v, s = (_gathered(gpa[c], idx) for c in ("HAcc", "VAcc", "SAcc"))
        source = "GPA HAcc/VAcc/SAcc"
    else:
        ubx = msgs.get("UBX3")
        if ubx is None:
            return nan3, nan3
        ubx = ubx.subset(ubx["Instance"] == inst)
        idx = _match_nearest(message_time_s(ubx), t, 0.1)
        h, v, s = (_gathered(ubx[c], idx) for c in ("hAcc", "vAcc", "sAcc"))
        source = "UBX3 hAcc/vAcc/sAcc"
    log.assumptions.append(
        f"GNSS sigmas from {source}: horizontal accuracy used as the 1-sigma of north and of "
        "east, vertical accuracy for down, speed accuracy for each velocity axis")
    return np.column_stack([h, h, v]), np.column_stack([s, s, s])


#: ArduPilot's GPS_UNKNOWN_DOP (UINT16_MAX hundredths): the driver has no DOP to give
_UNKNOWN_DOP = 655.35


def _dop(values: np.ndarray) -> np.ndarray:
    """DOP values with "not reported" (0, or ArduPilot's unknown marker) as NaN. 99.99, which
    receivers send while they have no usable geometry, is kept: it means a bad DOP."""
    v = np.asarray(values, dtype=float)
    return np.where((v > 0) & (v < _UNKNOWN_DOP - 0.005), v, np.nan)


def _gnss_dops(msgs: _Messages, inst: int, gps: Mapping, t: np.ndarray, log: Log):
    """HDOP from GPS.HDop and VDOP from GPA.VDop (nearest GPA record), each None when absent."""
    hdop = _dop(gps["HDop"]) if "HDop" in gps else None
    vdop = None
    gpa = msgs.instances(["GPA", "GPA2"]).get(inst)
    if gpa is not None and "VDop" in gpa:
        idx = _match_nearest(message_time_s(gpa), t, 0.1)
        vdop = _dop(np.where(idx >= 0, gpa["VDop"][np.maximum(idx, 0)], np.nan))
    if hdop is not None:
        log.assumptions.append(
            "GNSS dilution of precision from GPS.HDop" + (" and GPA.VDop" if vdop is not None
                                                          else "")
            + " (logged in hundredths, decoded to plain DOP); 0 and 655.35 mean not reported")
    return hdop, vdop


def _gps_clock(gps: Mapping, t: np.ndarray, log: Log) -> None:
    """GPS time (week, ms of week) to log clock offset, stored in ``log.metadata``."""
    week = _first(gps, "GWk", "Week")
    ms = _first(gps, "GMS") if "GMS" in gps else gps.get("TimeMS")
    if week is None or ms is None:
        return
    good = (gps["Status"] >= 3) & (week > 0)
    offset = log_clock_offset(t[good], gps_seconds(week[good], ms[good]))
    if offset is not None:
        log.metadata["gps_time_offset_s"] = offset
        log.assumptions.append(
            "gps_time_offset_s: GPS time (s since 1980-01-06) = log time + offset, the median "
            "over 3D fixes; it includes the receiver's reporting latency (~0.1-0.2 s)")


def _read_baro(msgs: _Messages, log: Log) -> BaroData | None:
    baro = msgs.instances(["BARO", "BAR2", "BAR3"])
    if not baro:
        log.warnings.append("no BARO messages in the log")
        return None
    inst = min(baro)
    cols = baro[inst]
    rows = np.column_stack([message_time_s(cols), cols["Alt"], cols["Press"]])
    rows = clean_time(rows, log, f"BARO[{inst}]")
    log.assumptions.append("BARO Alt is the barometric height above the pressure reference "
                           f"taken at boot/arming; instance {inst} used")
    return BaroData(rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy(), name="baro")


def _read_mag(msgs: _Messages, log: Log) -> MagData | None:
    mags = msgs.instances(["MAG", "MAG2", "MAG3"])
    if not mags:
        return None
    inst = min(mags)
    cols = mags[inst]
    rows = np.column_stack([message_time_s(cols), cols["MagX"], cols["MagY"], cols["MagZ"]])
    rows = clean_time(rows, log, f"MAG[{inst}]")
    log.assumptions.append(
        "MAG MagX/Y/Z are milligauss in the body frame with ArduPilot's compass calibration "
        "(offsets OfsX/Y/Z, scale, motor compensation) already applied; 1 mGauss = 1e-7 T; "
        f"instance {inst} used")
    return MagData(rows[:, 0].copy(), rows[:, 1:4] * MILLIGAUSS_TO_TESLA, calibrated=True,
                   name="mag")


def _estimator_message(msgs: _Messages, params: dict) -> tuple[str, str] | None:
    """The estimator message the autopilot used (AHRS_EKF_TYPE), else the newest present."""
    preferred = {3: "XKF1", 2: "NKF1"}.get(int(params.get("AHRS_EKF_TYPE", 0)))
    candidates = [(m, label) for m, label in _ESTIMATORS if msgs.records.has(m)]
    for m, label in candidates:
        if m == preferred:
            return m, label
    return candidates[0] if candidates else None


def _position_source(msgs: _Messages, t: np.ndarray, ekf: dict | None, undulation: float | None):
    """(N, 3) lat, lon (rad), height (m) of the estimator at times ``t`` and the source name."""
    shift = undulation or 0.0
    orgn = msgs.get("ORGN")
    if ekf is not None and orgn is not None and "Type" in orgn:
        ekf_origin = orgn["Type"] == 0
        if ekf_origin.any():
            k = int(np.flatnonzero(ekf_origin)[0])
            origin = np.array([np.radians(orgn["Lat"][k]), np.radians(orgn["Lng"][k]),
                               orgn["Alt"][k] - shift])
            ned = np.column_stack([ekf["PN"], ekf["PE"], ekf["PD"]])
            return ned_to_lla(ned, origin), "ORGN"
    pos = msgs.get("POS")
    if pos is not None:
        keep = np.isfinite(pos["Lat"]) & ~((pos["Lat"] == 0) & (pos["Lng"] == 0))
        if "RelOriginAlt" in pos:  # NaN until the EKF origin is set: position not valid yet
            keep &= np.isfinite(pos["RelOriginAlt"])
        tp = message_time_s(pos)[keep]
        if len(tp) >= 2:
            order = np.argsort(tp, kind="stable")
            tp = tp[order]
            lla = np.full((len(t), 3), np.nan)
            inside = (t >= tp[0]) & (t <= tp[-1])
            for j, col in enumerate(("Lat", "Lng", "Alt")):
                values = pos[col][keep][order]
                if j < 2:
                    values = np.radians(values)
                lla[inside, j] = np.interp(t[inside], tp, values)
            lla[:, 2] -= shift
            return lla, "POS"
    return None, None


def _read_reference(msgs: _Messages, undulation: float | None, log: Log) -> Trajectory | None:
    found = _estimator_message(msgs, log.metadata.get("parameters", {}))
    if found is not None:
        name, label = found
        ekf = msgs.get(name)
        if "C" in ekf:  # EKF3 / newer EKF2: one row per core; report core 0
            ekf = ekf.subset(ekf["C"] == ekf["C"].min())
        t = message_time_s(ekf)
        euler = np.radians(np.column_stack([ekf["Roll"], ekf["Pitch"], ekf["Yaw"]]))
        vel = np.column_stack([ekf["VN"], ekf["VE"], ekf["VD"]])
    elif msgs.records.has("ATT"):
        name, label, ekf = "ATT", "AHRS", None
        att = msgs.get("ATT")
        t = message_time_s(att)
        euler = np.radians(np.column_stack([att["Roll"], att["Pitch"], att["Yaw"]]))
        vel = None
    else:
        return None
    euler[:, 2] = wrap_angle(euler[:, 2])
    lla, pos_source = _position_source(msgs, t, ekf, undulation)
    parts = "+".join(p for p in (name, pos_source) if p)
    if lla is None:
        log.warnings.append(f"onboard estimator {name} has no origin (no ORGN or POS message): "
                            "reference positions are omitted")
    ncol = 3 + (3 if vel is not None else 0) + (3 if lla is not None else 0)
    rows = np.column_stack([t, euler] + ([vel] if vel is not None else [])
                           + ([lla] if lla is not None else [])).reshape(len(t), ncol + 1)
    rows = clean_time(rows, log, f"reference {name}")
    col = 4
    vel_out = lla_out = None
    if vel is not None:
        vel_out, col = rows[:, col:col + 3].copy(), col + 3
    if lla is not None:
        lla_out = rows[:, col:col + 3].copy()
    return Trajectory(rows[:, 0].copy(), lla=lla_out, vel_ned=vel_out,
                      euler=rows[:, 1:4].copy(), name=f"ArduPilot {label} ({parts})")
