"""PX4 ULog (``.ulg``) reader, built on pyulog.

Topics used (PX4 body frame is FRD and its navigation frame NED, as ours, so no axis changes):

* IMU: ``vehicle_imu`` (delta-angle / delta-velocity increments) when it was logged at its full
  rate, otherwise ``sensor_combined`` (``gyro_rad`` rad/s, ``accelerometer_m_s2`` m/s^2). PX4's
  logger usually subsamples ``vehicle_imu`` to 2 Hz; then each increment covers only a few ms of
  the 500 ms between samples and cannot be integrated, so ``sensor_combined`` is used.
* GNSS: ``vehicle_gps_position`` (the selected/blended receiver) or ``sensor_gps``; latitude and
  longitude are int32 1e-7 deg (``lat``/``lon``) in older firmware and float64 deg
  (``latitude_deg``/``longitude_deg``) in newer; altitude is int32 mm (``alt`` MSL,
  ``alt_ellipsoid``) or float64 m (``altitude_msl_m``, ``altitude_ellipsoid_m``).
* ``vehicle_air_data`` -> baro, ``vehicle_magnetometer`` (gauss, calibrated, body) -> mag; very old
  logs carry both inside ``sensor_combined``.
* EKF2 output ``vehicle_global_position`` / ``vehicle_local_position`` / ``vehicle_attitude``
  -> :attr:`Log.reference`; the simulator's ``*_groundtruth`` topics -> :attr:`Log.truth`.

Time: every PX4 timestamp is microseconds on the autopilot's boot clock (some SITL logs run it on
Unix time); we use it in seconds, taking ``timestamp_sample`` (the measurement time) when logged.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
from numba import njit
from scipy.spatial.transform import Slerp

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData, Trajectory
from ..nav.attitude import euler_from_rotation, rotation_from_quat
from ..nav.earth import ned_to_lla
from .clean import clean_time
from .gps_time import UNIX_TIME_MIN_S, log_clock_offset, set_utc_offset
from .installation import apply_installation_parameters

GAUSS_TO_TESLA = 1e-4
#: PX4's marker for "this sensor did not update" in sensor_combined *_timestamp_relative fields
RELATIVE_TIMESTAMP_INVALID = 2147483647

IMU_TOPICS = ["sensor_combined", "vehicle_imu"]
GNSS_TOPICS = ["vehicle_gps_position", "sensor_gps"]
REFERENCE_TOPICS = ["vehicle_global_position", "vehicle_local_position", "vehicle_attitude"]
TRUTH_SUFFIX = "_groundtruth"
USED_TOPICS = (IMU_TOPICS + GNSS_TOPICS + ["vehicle_air_data", "vehicle_magnetometer"]
               + REFERENCE_TOPICS + [t + TRUTH_SUFFIX for t in REFERENCE_TOPICS])


def read_ulog(path: Path, options) -> Log:
    """Read a PX4 ULog file into insproc's frames and units (see the module docstring)."""
    from pyulog import ULog

    topic_filter = list(USED_TOPICS)
    for name in (options.imu_topic, options.gnss_topic, options.baro_topic, options.mag_topic):
        if name:
            topic_filter.append(name)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # pyulog prints its corruption notes
            ulog = ULog(str(path), topic_filter, disable_str_exceptions=True)
    except Exception as exc:  # pyulog raises bare exceptions of many kinds on broken files
        raise LogFormatError(f"{path}: not a readable PX4 ULog ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else 'no detail'}); "
                             "the file may be truncated inside its header or corrupt") from None
    if not ulog.data_list:
        raise LogFormatError(f"{path}: the ULog holds no logged data (it ends inside its "
                             "definitions or before any message); nothing to read")
    log = Log(source=str(path), format="PX4 ULog")
    cut = _incomplete_tail_bytes(path)
    if cut:
        log.warnings.append(f"ULog file is truncated: it ends {cut} bytes into a message; read "
                            "everything before it")
    info = ulog.msg_info_dict
    log.metadata.update({k: info[v] for k, v in [("sys_name", "sys_name"), ("ver_sw", "ver_sw"),
                                                    ("hardware", "ver_hw"),
                                                    ("ver_sw_release", "ver_sw_release")]
                         if v in info})
    log.metadata["time_base"] = "PX4 boot clock (timestamp, us) in seconds"
    if getattr(ulog, "file_corruption", False):
        log.warnings.append("ULog file is corrupt in places; pyulog skipped unreadable bytes")
    topics = {(d.name, d.multi_id): d.data for d in ulog.data_list}
    log.metadata["topics"] = sorted({name for name, _ in topics})
    log.assumptions.append("PX4 body frame FRD and local frame NED used as is")
    apply_installation_parameters(log, ulog.initial_parameters, "PX4")

    _read_imu(topics, options, log)
    log.gnss = _read_gnss(topics, options, log)
    log.baro = _read_baro(topics, options, log)
    log.mag = _read_mag(topics, options, log)
    log.reference = _read_trajectory(topics, "", "PX4 EKF2", log)
    log.truth = _read_trajectory(topics, TRUTH_SUFFIX, "simulator truth", log)
    if log.reference is None:
        log.warnings.append("no EKF2 output (vehicle_global_position / vehicle_local_position / "
                            "vehicle_attitude) in the log: no onboard reference")
    return log


@njit(cache=True)
def _walk_messages(buf, start):
    """Offset where the ULog message sequence (u16 size, u8 type, payload) from ``start`` stops:
    ``len(buf)`` when the last message is complete."""
    pos = start
    while pos + 3 <= len(buf):
        size = np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8)
        if pos + 3 + size > len(buf):
            return pos
        pos += 3 + size
    return pos


def _incomplete_tail_bytes(path: Path) -> int:
    """Bytes at the end of the file that do not form a complete ULog message (0 = clean end)."""
    buf = np.memmap(path, np.uint8, mode="r")
    return int(len(buf) - _walk_messages(buf, 16)) if len(buf) > 16 else 0


def _sample_time_us(data: dict) -> np.ndarray:
    """Measurement time: ``timestamp_sample`` when the topic has it filled, else ``timestamp``."""
    ts = data.get("timestamp_sample")
    if ts is not None and len(ts) and np.all(ts > 0):
        return ts.astype(np.float64)
    return data["timestamp"].astype(np.float64)


def _vec(data: dict, name: str, n: int = 3) -> np.ndarray:
    return np.column_stack([data[f"{name}[{i}]"].astype(np.float64) for i in range(n)])


def _instances(topics: dict, name: str) -> list[int]:
    return sorted(m for t, m in topics if t == name)


# ---------------------------------------------------------------------------------------- IMU

def _vehicle_imu_is_full_rate(data: dict) -> bool:
    """True when the logged increments tile time (the logger did not subsample the topic)."""
    t = _sample_time_us(data)
    if len(t) < 3:
        return False
    return float(np.median(np.diff(t))) <= 1.5 * float(np.median(data["delta_angle_dt"]))


def _imu_from_vehicle_imu(data: dict, multi_id: int, log: Log) -> ImuData:
    rows = np.column_stack([_sample_time_us(data) * 1e-6, _vec(data, "delta_angle"),
                            _vec(data, "delta_velocity")])
    rows = clean_time(rows, log, f"vehicle_imu {multi_id}")
    for what in ("delta_angle_clipping", "delta_velocity_clipping"):
        if what in data and np.count_nonzero(data[what]):
            log.warnings.append(f"vehicle_imu {multi_id}: {np.count_nonzero(data[what])} samples "
                                f"with {what.replace('_', ' ')} (saturated)")
    return ImuData(rows[:, 0], rows[:, 1:4], rows[:, 4:7], increments=True,
                   name=f"imu{multi_id} (vehicle_imu)")


def _imu_from_sensor_combined(data: dict, log: Log) -> ImuData:
    t_us = data["timestamp"].astype(np.float64)  # the gyro sample time
    gyro = _vec(data, "gyro_rad")
    accel = _vec(data, "accelerometer_m_s2")
    rel = data["accelerometer_timestamp_relative"].astype(np.int64)
    bad = rel == RELATIVE_TIMESTAMP_INVALID
    if bad.any():
        log.note_dropped("sensor_combined: accelerometer not updated", int(bad.sum()))
        t_us, gyro, accel, rel = t_us[~bad], gyro[~bad], accel[~bad], rel[~bad]
    rows = np.column_stack([t_us * 1e-6, gyro, accel])
    if np.any(rel != 0):
        # accel sampled at its own time: put it on the gyro clock
        t_acc = (t_us + rel) * 1e-6
        order = np.argsort(t_acc, kind="stable")
        for i in range(3):
            rows[:, 4 + i] = np.interp(rows[:, 0], t_acc[order], accel[order, i])
        log.assumptions.append("sensor_combined accelerometer interpolated onto the gyro "
                               "timestamps (accelerometer_timestamp_relative is not zero)")
    rows = clean_time(rows, log, "sensor_combined")
    if "accelerometer_clipping" in data and np.count_nonzero(data["accelerometer_clipping"]):
        log.warnings.append(f"sensor_combined: {np.count_nonzero(data['accelerometer_clipping'])}"
                            " samples with accelerometer clipping (saturated)")
    return ImuData(rows[:, 0], rows[:, 1:4], rows[:, 4:7], increments=False,
                   name="imu (sensor_combined)")


def _read_imu(topics: dict, options, log: Log) -> None:
    vimu = {m: topics[("vehicle_imu", m)] for m in _instances(topics, "vehicle_imu")}
    full_rate = {m: d for m, d in vimu.items() if _vehicle_imu_is_full_rate(d)}
    combined = topics.get(("sensor_combined", 0))
    if options.imu is not None:
        if options.imu not in full_rate:
            found = (f"vehicle_imu instances {sorted(vimu)} are logged subsampled (their "
                     "increments do not cover the time between samples)" if vimu and not full_rate
                     else f"full-rate vehicle_imu instances: {sorted(full_rate) or 'none'}")
            raise LogFormatError(f"{log.source}: no usable vehicle_imu instance {options.imu} "
                                 f"({found}); omit --imu to use sensor_combined")
        chosen = options.imu
    elif full_rate:
        chosen = min(full_rate)
    else:
        chosen = None
    if chosen is not None:
        log.imu = _imu_from_vehicle_imu(full_rate[chosen], chosen, log)
        log.other_imus = [_imu_from_vehicle_imu(d, m, log) for m, d in full_rate.items()
                          if m != chosen]
        log.metadata["imu_source"] = f"vehicle_imu instance {chosen} (increments)"
        return
    if combined is None or len(combined["timestamp"]) == 0:
        log.warnings.append("no IMU topic (sensor_combined or full-rate vehicle_imu): imu=None")
        return
    log.imu = _imu_from_sensor_combined(combined, log)
    log.metadata["imu_source"] = "sensor_combined (rates)"
    if vimu:
        t = _sample_time_us(next(iter(vimu.values())))
        rate = f"{1e6 / np.median(np.diff(t)):.1f} Hz" if len(t) > 1 else f"{len(t)} sample(s)"
        log.assumptions.append(f"vehicle_imu is logged subsampled ({rate}); used "
                               "sensor_combined rates instead of its increments")


# --------------------------------------------------------------------------------------- GNSS

#: PX4 fix_type (0-1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed, 8 extrapolated)
#: indexed -> ours (extrapolated counts as dead reckoning; unknown codes above 6 as RTK fixed)
PX4_FIX_TO_OURS = np.array([0, 0, 2, 3, 4, 5, 6, 6, 1])


def _utc_clock(d: dict, t: np.ndarray, name: str, log: Log) -> None:
    """Log clock to UTC from the receiver's ``time_utc_usec`` (0 until it knows the time)."""
    if "time_utc_usec" not in d:
        return
    unix_s = d["time_utc_usec"].astype(np.float64) * 1e-6
    ok = unix_s > UNIX_TIME_MIN_S
    offset = log_clock_offset(t[ok], unix_s[ok])
    if offset is not None:
        set_utc_offset(log, offset, f"{name}.time_utc_usec (the receiver's UTC; the offset "
                       "includes its reporting latency)")


def _read_gnss(topics: dict, options, log: Log) -> GnssData | None:
    names = [options.gnss_topic] if options.gnss_topic else GNSS_TOPICS
    name = next((n for n in names if (n, 0) in topics), None)
    if name is None:
        log.warnings.append(f"no GNSS topic ({' / '.join(names)}) in the log: gnss=None")
        return None
    d = topics[(name, 0)]
    t = _sample_time_us(d) * 1e-6
    if "latitude_deg" in d:
        lat, lon = d["latitude_deg"].astype(float), d["longitude_deg"].astype(float)
        msl, ell, alt_scale = d.get("altitude_msl_m"), d.get("altitude_ellipsoid_m"), 1.0
    else:
        lat, lon = d["lat"] * 1e-7, d["lon"] * 1e-7
        msl, ell, alt_scale = d.get("alt"), d.get("alt_ellipsoid"), 1e-3
    if ell is not None and np.any(ell != 0):
        alt = ell.astype(float) * alt_scale
        log.assumptions.append(f"{name}: ellipsoidal altitude used (alt_ellipsoid)")
    else:
        alt = msl.astype(float) * alt_scale
        log.assumptions.append(f"{name}: only MSL altitude logged; used as ellipsoidal height "
                               "(offset by the local geoid undulation, constant over a flight)")
    no_position = (lat == 0) & (lon == 0)
    lla = np.column_stack([np.radians(lat), np.radians(lon), alt])
    lla[no_position] = np.nan
    fix_type = PX4_FIX_TO_OURS[np.minimum(d["fix_type"].astype(int), 8)]
    _utc_clock(d, t, name, log)
    vel = np.column_stack([d["vel_n_m_s"], d["vel_e_m_s"], d["vel_d_m_s"]]).astype(float)
    if "vel_ned_valid" in d:
        vel[~d["vel_ned_valid"].astype(bool)] = np.nan
    pos_sigma = np.column_stack([d["eph"], d["eph"], d["epv"]]).astype(float)
    vel_sigma = np.repeat(d["s_variance_m_s"].astype(float)[:, None], 3, axis=1)
    heading = d["heading"].astype(float) if "heading" in d else None
    heading_sigma = d["heading_accuracy"].astype(float) if "heading_accuracy" in d else None
    if heading is None or not np.isfinite(heading).any():
        heading = heading_sigma = None
    # DOPs of 0 mean "not computed" (PX4's simulated receiver sends 0)
    dops = [np.where(d[k] > 0, d[k], np.nan).astype(float) if k in d else np.full(len(t), np.nan)
            for k in ("hdop", "vdop")]
    if "hdop" in d:
        log.assumptions.append(f"{name}: hdop/vdop are dilutions of precision (0 = not given)")
    cols = [t[:, None], lla, vel, pos_sigma, vel_sigma, fix_type[:, None].astype(float),
            d["satellites_used"].astype(float)[:, None], dops[0][:, None], dops[1][:, None]]
    if heading is not None:
        cols += [heading[:, None],
                 (heading_sigma if heading_sigma is not None else np.full(len(t), np.nan))[:, None]]
    rows = clean_time(np.hstack(cols), log, name)
    if int((rows[:, 13] < 3).sum()):
        log.warnings.append(f"{name}: {int((rows[:, 13] < 3).sum())} of {len(rows)} solutions "
                            "without a 3D fix")
    return GnssData(rows[:, 0], rows[:, 1:4], vel_ned=rows[:, 4:7], pos_sigma_ned=rows[:, 7:10],
                    vel_sigma_ned=rows[:, 10:13], fix_type=rows[:, 13].astype(int),
                    num_sats=rows[:, 14].astype(int),
                    hdop=rows[:, 15] if "hdop" in d else None,
                    vdop=rows[:, 16] if "vdop" in d else None,
                    heading_rad=rows[:, 17] if heading is not None else None,
                    heading_sigma_rad=rows[:, 18] if heading is not None else None,
                    name=f"gnss ({name})")


# ------------------------------------------------------------------------------- baro and mag

def _relative_stream(data: dict, field: str, values: np.ndarray):
    """Rows of an old ``sensor_combined`` side stream (mag/baro) at their own update times."""
    rel = data[f"{field}_timestamp_relative"].astype(np.int64)
    ok = rel != RELATIVE_TIMESTAMP_INVALID
    t = (data["timestamp"].astype(np.float64) + rel)[ok] * 1e-6
    values = values[ok]
    # sensor_combined repeats the last mag/baro sample at every IMU row; keep each update once
    new = np.concatenate([[True], np.diff(t) != 0]) if len(t) else np.zeros(0, bool)
    return t[new], values[new]


def _read_baro(topics: dict, options, log: Log) -> BaroData | None:
    name = options.baro_topic or "vehicle_air_data"
    if (name, 0) in topics:
        d = topics[(name, 0)]
        rows = np.column_stack([_sample_time_us(d) * 1e-6, d["baro_alt_meter"],
                                d.get("baro_pressure_pa", np.full(len(d["timestamp"]), np.nan))])
        rows = clean_time(rows.astype(float), log, name)
        return BaroData(rows[:, 0], rows[:, 1], rows[:, 2], name=f"baro ({name})")
    combined = topics.get(("sensor_combined", 0))
    if combined is not None and "baro_alt_meter" in combined:
        if not np.any(combined["baro_alt_meter"]):
            log.warnings.append("sensor_combined: baro_alt_meter is always zero; no baro")
            return None
        t, alt = _relative_stream(combined, "baro", combined["baro_alt_meter"].astype(float))
        rows = clean_time(np.column_stack([t, alt]), log, "sensor_combined baro")
        return BaroData(rows[:, 0], rows[:, 1], None, name="baro (sensor_combined)")
    return None


def _read_mag(topics: dict, options, log: Log) -> MagData | None:
    name = options.mag_topic or "vehicle_magnetometer"
    if (name, 0) in topics:
        d = topics[(name, 0)]
        rows = np.column_stack([_sample_time_us(d) * 1e-6, _vec(d, "magnetometer_ga")])
    else:
        combined = topics.get(("sensor_combined", 0))
        if combined is None or "magnetometer_ga[0]" not in combined:
            return None
        name = "sensor_combined mag"
        rows = np.column_stack(_relative_stream(combined, "magnetometer",
                                                _vec(combined, "magnetometer_ga")))
    rows = clean_time(rows, log, name)
    log.assumptions.append(f"{name}: calibrated field in body FRD, gauss converted to tesla")
    return MagData(rows[:, 0], rows[:, 1:4] * GAUSS_TO_TESLA, calibrated=True, name=f"mag ({name})")


# ----------------------------------------------------------------------- reference and truth

def _read_trajectory(topics: dict, suffix: str, label: str, log: Log) -> Trajectory | None:
    """EKF2 output (``suffix=""``) or simulator truth (``"_groundtruth"``) on one time base: the
    global position times when logged, else the local position's, else the attitude's; the other
    topics are interpolated onto it (linear for velocity, slerp for attitude, NaN outside)."""
    glob = topics.get(("vehicle_global_position" + suffix, 0))
    local = topics.get(("vehicle_local_position" + suffix, 0))
    att = topics.get(("vehicle_attitude" + suffix, 0))
    base = next((d for d in (glob, local, att) if d is not None and len(d["timestamp"])), None)
    if base is None:
        return None
    t = np.unique(_sample_time_us(base)) * 1e-6
    lla = vel = euler = None
    if glob is not None:
        alt_name = "alt_ellipsoid" if "alt_ellipsoid" in glob else "alt"
        if alt_name == "alt":
            log.assumptions.append(f"{label}: altitude is AMSL (no alt_ellipsoid logged)")
        tg = _sample_time_us(glob) * 1e-6
        lla = np.column_stack([_interp(t, tg, np.radians(glob["lat"].astype(float))),
                               _interp(t, tg, np.radians(glob["lon"].astype(float))),
                               _interp(t, tg, glob[alt_name].astype(float))])
    if local is not None:
        tl = _sample_time_us(local) * 1e-6
        vel = np.column_stack([_interp(t, tl, local[k].astype(float)) for k in ("vx", "vy", "vz")])
        if lla is None and "xy_global" in local:
            lla = _local_to_lla(local, t, tl)
    if att is not None and len(att["timestamp"]) > 1:
        ta, first = np.unique(_sample_time_us(att) * 1e-6, return_index=True)
        rot = rotation_from_quat(_vec(att, "q", 4)[first])
        inside = (t >= ta[0]) & (t <= ta[-1])
        euler = np.full((len(t), 3), np.nan)
        if inside.any():
            euler[inside] = euler_from_rotation(Slerp(ta, rot)(t[inside]))
    return Trajectory(t, lla=lla, vel_ned=vel, euler=euler, name=label)


def _local_to_lla(local: dict, t: np.ndarray, tl: np.ndarray) -> np.ndarray | None:
    """Geodetic position from EKF2's local NED position and its origin, where the origin is
    valid (``xy_global`` and ``z_global``); NaN elsewhere; ``None`` when never valid."""
    valid = local["xy_global"].astype(bool) & local["z_global"].astype(bool) \
        & np.isfinite(local["ref_lat"])
    if not valid.any():
        return None
    ned = np.column_stack([local[k].astype(float) for k in "xyz"])
    refs = np.column_stack([np.radians(local["ref_lat"]), np.radians(local["ref_lon"]),
                            local["ref_alt"].astype(float)])
    lla_samples = np.full((len(tl), 3), np.nan)
    for ref in np.unique(refs[valid], axis=0):  # one group per origin reset
        rows = valid & np.all(refs == ref, axis=1)
        lla_samples[rows] = ned_to_lla(ned[rows], ref)
    return np.column_stack([_interp(t, tl, lla_samples[:, i]) for i in range(3)])


def _interp(t: np.ndarray, ts: np.ndarray, v: np.ndarray) -> np.ndarray:
    order = np.argsort(ts, kind="stable")
    return np.interp(t, ts[order], v[order], left=np.nan, right=np.nan)

