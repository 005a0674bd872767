"""MCAP reader for ROS 2 (``cdr``) and JSON-encoded sensor channels.

Channels are found by schema name (``sensor_msgs/msg/Imu``, ``sensor_msgs/msg/NavSatFix``,
``geometry_msgs/msg/TwistWithCovarianceStamped`` or ``TwistStamped`` as GNSS velocity,
``sensor_msgs/msg/MagneticField``, ``sensor_msgs/msg/FluidPressure``, ``nav_msgs/msg/Odometry``;
JSON channels by the same names or foxglove ``LocationFix``), or by topic when the user names one.

Speed: the file is memory-mapped and its records are walked by a compiled scanner (chunks are
decompressed one at a time); the fixed-layout CDR messages are then decoded for all messages of a
channel at once with numpy. No Python runs per message except for JSON channels.

Conventions (REP-103/105): ROS bodies are FLU and local frames ENU; we convert to FRD
(x, -y, -z) and NED (north=y, east=x, down=-z). NavSatFix altitude is ellipsoidal (its message
definition says WGS84 height above the ellipsoid). Time is each message's header stamp
(sec + nanosec), falling back to the MCAP log_time when a channel's stamps are all zero.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import numpy as np
from numba import njit

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData, OdometryData
from .clean import clean_time
from .mounting import check_gravity_axis

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 1, 2, 3, 4, 5, 6, 15
MESSAGE_HEADER_BYTES = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64

# ---------------------------------------------------------------- CDR layouts (XCDR1, ROS 2)
# (name, numpy type or "str", count); a string is a uint32 length (with the NUL) and its bytes
HEADER = [("sec", "i4", 1), ("nanosec", "u4", 1), ("frame_id", "str", 1)]
LAYOUTS = {
    "Imu": HEADER + [("orientation", "f8", 4), ("orientation_covariance", "f8", 9),
                     ("angular_velocity", "f8", 3), ("angular_velocity_covariance", "f8", 9),
                     ("linear_acceleration", "f8", 3),
                     ("linear_acceleration_covariance", "f8", 9)],
    "NavSatFix": HEADER + [("status", "i1", 1), ("service", "u2", 1), ("latitude", "f8", 1),
                           ("longitude", "f8", 1), ("altitude", "f8", 1),
                           ("position_covariance", "f8", 9), ("position_covariance_type", "u1", 1)],
    "TwistWithCovarianceStamped": HEADER + [("linear", "f8", 3), ("angular", "f8", 3),
                                            ("covariance", "f8", 36)],
    "TwistStamped": HEADER + [("linear", "f8", 3), ("angular", "f8", 3)],
    "MagneticField": HEADER + [("magnetic_field", "f8", 3),
                               ("magnetic_field_covariance", "f8", 9)],
    "FluidPressure": HEADER + [("fluid_pressure", "f8", 1), ("variance", "f8", 1)],
    "Odometry": HEADER + [("child_frame_id", "str", 1), ("position", "f8", 3),
                          ("orientation", "f8", 4), ("pose_covariance", "f8", 36),
                          ("linear", "f8", 3), ("angular", "f8", 3),
                          ("twist_covariance", "f8", 36)],
}
#: fields each kind's conversion uses; the rest of a message is skipped, not decoded
_STAMP = {"sec", "nanosec", "frame_id"}
NEEDED_FIELDS = {
    "Imu": _STAMP | {"angular_velocity", "linear_acceleration"},
    "NavSatFix": _STAMP | {"status", "latitude", "longitude", "altitude", "position_covariance",
                           "position_covariance_type"},
    "TwistWithCovarianceStamped": _STAMP | {"linear"}, "TwistStamped": _STAMP | {"linear"},
    "MagneticField": _STAMP | {"magnetic_field"}, "FluidPressure": _STAMP | {"fluid_pressure"},
    "Odometry": _STAMP | {"child_frame_id", "linear"},
}
#: schema short name -> stream kind; JSON foxglove names map onto the ROS ones
KINDS = {"Imu": "imu", "NavSatFix": "gnss", "LocationFix": "gnss",
         "TwistWithCovarianceStamped": "gnss_vel", "TwistStamped": "gnss_vel",
         "MagneticField": "mag", "FluidPressure": "baro", "Odometry": "odometry"}
OPTION_FOR_KIND = {"imu": "imu_topic", "gnss": "gnss_topic", "mag": "mag_topic",
                   "baro": "baro_topic", "odometry": "odometry_topic"}
FLU_TO_FRD = np.array([1.0, -1.0, -1.0])


def schema_short_name(name: str) -> str:
    """``sensor_msgs/msg/Imu`` / ``sensor_msgs/Imu`` / ``foxglove.LocationFix`` -> last part."""
    return name.replace(".", "/").rsplit("/", 1)[-1]


# ------------------------------------------------------------------------ compiled helpers

@njit(cache=True)
def _scan_records(buf, start, end):
    """Walk MCAP records in ``buf[start:end]``: arrays of opcode, content offset, content length,
    and the offset where scanning stopped (== end when every record was complete). Stops early at
    a record that does not fit (truncated file) or has an impossible opcode (corruption)."""
    cap = 1024
    ops = np.empty(cap, np.uint8)
    offs = np.empty(cap, np.int64)
    lens = np.empty(cap, np.int64)
    n = 0
    pos = start
    while pos + 9 <= end:
        op = buf[pos]
        length = np.int64(0)
        for k in range(8):
            length |= np.int64(buf[pos + 1 + k]) << (8 * k)
        if op == 0 or op > 0x0F or length < 0 or pos + 9 + length > end:
            break
        if n == cap:
            cap *= 2
            ops2 = np.empty(cap, np.uint8)
            offs2 = np.empty(cap, np.int64)
            lens2 = np.empty(cap, np.int64)
            ops2[:n] = ops[:n]
            offs2[:n] = offs[:n]
            lens2[:n] = lens[:n]
            ops, offs, lens = ops2, offs2, lens2
        ops[n] = op
        offs[n] = pos + 9
        lens[n] = length
        n += 1
        pos += 9 + length
        if op == 15 or op == 2:  # data end / footer: the summary that follows is not needed
            break
    return ops[:n], offs[:n], lens[:n], pos


@njit(cache=True)
def gather_rows(buf, offsets, nbytes):
    """(N, nbytes) uint8: ``nbytes`` bytes of ``buf`` at each offset."""
    out = np.empty((offsets.shape[0], nbytes), np.uint8)
    for i in range(offsets.shape[0]):
        o = offsets[i]
        for k in range(nbytes):
            out[i, k] = buf[o + k]
    return out


def _read_le(buf: np.ndarray, offsets: np.ndarray, dtype: str) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    return gather_rows(buf, offsets, size).view("<" + dtype).reshape(-1)


# ---------------------------------------------------------------------------- record walking

@dataclass
class ChannelData:
    """One channel and its messages, decoded chunk by chunk into ``pieces`` of
    ``(fields, ok, log_time ns)`` (see :func:`decode_cdr`), so the raw bytes are never kept."""

    topic: str
    encoding: str
    schema: str
    pieces: list = field(default_factory=list)
    count: int = 0

    @property
    def short_name(self) -> str:
        return schema_short_name(self.schema)

    @property
    def decodable(self) -> bool:
        return self.encoding == "json" or (self.encoding == "cdr" and self.short_name in LAYOUTS)

    def decode(self, buf: np.ndarray, offs: np.ndarray, lens: np.ndarray,
               log_time: np.ndarray) -> None:
        if self.encoding == "json":
            fields, ok = decode_json(buf, offs, lens, self.short_name)
        else:
            fields, ok = decode_cdr(buf, offs, lens, LAYOUTS[self.short_name],
                                    NEEDED_FIELDS.get(self.short_name))
        self.pieces.append((fields, ok, log_time))

    def joined(self) -> tuple[dict, np.ndarray, np.ndarray]:
        """All pieces concatenated: (fields of the good messages, ok mask, log_time ns)."""
        if not self.pieces:
            return {}, np.zeros(0, bool), np.zeros(0, np.int64)
        fields = {}
        for name, first in self.pieces[0][0].items():
            fields[name] = first if isinstance(first, str) else np.concatenate(
                [p[0][name] for p in self.pieces])
        return (fields, np.concatenate([p[1] for p in self.pieces]),
                np.concatenate([p[2] for p in self.pieces]))


class _Walker:
    """Collects the messages of the channels we can use while walking the file once."""

    def __init__(self, path: Path, wanted_topics: set[str]):
        self.path = path
        self.wanted_topics = wanted_topics
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, ChannelData] = {}
        self.problems: list[str] = []
        self.bad_chunks = 0
        self.undefined_channel_messages = 0
        self.profile = self.library = ""

    def wanted(self, ch: ChannelData) -> bool:
        if ch.topic in self.wanted_topics:
            return True
        return ch.encoding in ("cdr", "json") and schema_short_name(ch.schema) in KINDS

    def walk(self, buf: np.ndarray) -> None:
        if bytes(buf[:8]) != MAGIC:
            raise LogFormatError(f"{self.path}: no MCAP magic at the start; not an MCAP file")
        self._summary_definitions(buf)
        self._records(buf, 8, len(buf), top_level=True)

    def _summary_definitions(self, buf) -> None:
        """Register the schemas and channels repeated in the summary section (when the file has
        an intact footer), so messages stay decodable when a chunk that defined them is corrupt."""
        n = len(buf)
        footer = n - 8 - 9 - 20  # footer record: opcode, u64 length, 20 bytes; then the magic
        if footer < 8 or bytes(buf[n - 8:]) != MAGIC or buf[footer] != OP_FOOTER:
            return
        summary_start = int.from_bytes(bytes(buf[footer + 9:footer + 17]), "little")
        if not 8 <= summary_start < footer:
            return
        ops, offs, lens, _ = _scan_records(buf, summary_start, footer)
        for op in (OP_SCHEMA, OP_CHANNEL):
            for o, ln in zip(offs[ops == op], lens[ops == op]):
                self._definition(op, bytes(buf[o:o + ln]))

    def _records(self, buf, start, end, top_level: bool) -> None:
        ops, offs, lens, stop = _scan_records(buf, start, end)
        if stop < end and (top_level and not np.any((ops == OP_DATA_END) | (ops == OP_FOOTER))):
            self.problems.append(
                f"file ends or is corrupt at byte {stop} of {end}: the last "
                f"{end - stop} bytes hold no complete record (truncated file?); read what "
                "came before")
        elif stop < end and not top_level:
            self.problems.append("a chunk ends inside a record; its tail was skipped")
        for o, n in zip(offs[ops == OP_HEADER], lens[ops == OP_HEADER]):
            self._header(bytes(buf[o:o + n]))
        for op in (OP_SCHEMA, OP_CHANNEL):
            for o, n in zip(offs[ops == op], lens[ops == op]):
                self._definition(op, bytes(buf[o:o + n]))
        msg = ops == OP_MESSAGE
        if msg.any():
            self._messages(buf, offs[msg], lens[msg])
        for o, n in zip(offs[ops == OP_CHUNK], lens[ops == OP_CHUNK]):
            inner = self._decompress_chunk(buf[o:o + n])
            if inner is not None:
                self._records(inner, 0, len(inner), top_level=False)

    def _header(self, content: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Header

        try:
            header = Header.read(ReadDataStream(BytesIO(content)))
        except Exception:  # a corrupt header only costs us its two names
            return
        self.profile, self.library = header.profile, header.library

    def _definition(self, op: int, content: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        stream = ReadDataStream(BytesIO(content))
        try:
            record = (Schema if op == OP_SCHEMA else Channel).read(stream)
        except Exception as exc:  # corrupt definition: the library raises struct/unicode errors
            self.problems.append(f"a corrupt {'schema' if op == OP_SCHEMA else 'channel'} record "
                                 f"was skipped ({type(exc).__name__})")
            return
        if op == OP_SCHEMA:
            self.schemas[record.id] = (record.name, record.encoding)
        else:
            c = record
            schema = self.schemas.get(c.schema_id, ("", ""))[0]
            self.channels.setdefault(c.id, ChannelData(c.topic, c.message_encoding, schema))

    def _messages(self, buf, offs, lens) -> None:
        channel_id = _read_le(buf, offs, "u2")
        log_time = _read_le(buf, offs + 6, "u8").astype(np.int64)
        for cid in np.unique(channel_id):
            sel = channel_id == cid
            ch = self.channels.get(int(cid))
            if ch is None:
                self.undefined_channel_messages += int(sel.sum())
                continue
            ch.count += int(sel.sum())
            if self.wanted(ch) and ch.decodable:
                ch.decode(buf, offs[sel] + MESSAGE_HEADER_BYTES, lens[sel] - MESSAGE_HEADER_BYTES,
                          log_time[sel])

    def _decompress_chunk(self, content: np.ndarray) -> np.ndarray | None:
        # chunk: start u64, end u64, uncompressed size u64, crc u32, compression str, records
        head = bytes(content[:32])
        size = int.from_bytes(head[16:24], "little")
        name_len = int.from_bytes(head[28:32], "little")
        compression = bytes(content[32:32 + name_len]).decode("ascii", "replace")
        rec_pos = 32 + name_len
        rec_len = int.from_bytes(bytes(content[rec_pos:rec_pos + 8]), "little")
        data = content[rec_pos + 8:rec_pos + 8 + rec_len]
        try:
            if compression == "":
                return np.asarray(data)
            if compression == "zstd":
                import zstandard
                raw = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
            elif compression == "lz4":
                import lz4.frame
                raw = lz4.frame.decompress(bytes(data))
            else:
                self.problems.append(f"chunk compression {compression!r} not supported; skipped")
                self.bad_chunks += 1
                return None
        except Exception as exc:  # corrupt compressed data: count it, keep the other chunks
            self.problems.append(f"a {compression} chunk could not be decompressed "
                                 f"({type(exc).__name__}); skipped")
            self.bad_chunks += 1
            return None
        return np.frombuffer(raw, np.uint8)


# ------------------------------------------------------------------------------ CDR decoding

def decode_cdr(buf: np.ndarray, offs: np.ndarray, lens: np.ndarray, layout,
               needed: set[str] | None = None) -> tuple[dict, np.ndarray]:
    """Decode fixed-layout CDR messages (strings allowed anywhere) for all messages at once;
    only the ``needed`` fields (all when ``None``) are extracted.

    Returns ``(fields, ok)``: arrays per field for the rows where ``ok`` (little- or big-endian
    plain CDR that fits its length); string fields hold the first message's value only.
    Alignment follows XCDR1: each primitive aligned to its size (at most 8) counted from the
    start of the payload, just after the 4-byte encapsulation header.
    """
    n = len(offs)
    kind = buf[offs + 1] if n else np.zeros(0, np.uint8)
    ok = (lens >= 4) & ((kind == 0) | (kind == 1))
    fields: dict = {}
    payload = offs + 4
    big = kind == 0
    positions: dict[str, np.ndarray] = {}
    pos = np.zeros(n, np.int64)
    for name, typ, count in layout:
        if typ == "str":
            pos = (pos + 3) & ~3
            fits = ok & (pos + 4 <= lens - 4)
            ok &= fits
            length = np.zeros(n, np.int64)
            if ok.any():
                raw = gather_rows(buf, np.where(ok, payload + pos, 0), 4)
                length = np.where(big, raw.view(">u4").reshape(-1), raw.view("<u4").reshape(-1))
                length = np.where(ok, length, 0).astype(np.int64)
            positions[name] = pos.copy()
            pos = pos + 4 + length
        else:
            size = np.dtype(typ).itemsize
            pos = (pos + (size - 1)) & ~(size - 1)
            positions[name] = pos.copy()
            pos = pos + size * count
    ok &= pos <= lens - 4
    all_ok = bool(ok.all())  # the usual case: skip masking copies
    for name, typ, count in layout:
        if needed is not None and name not in needed:
            continue
        start = payload + positions[name]
        if not all_ok:
            start = np.where(ok, start, 0)
        if typ == "str":
            first = np.flatnonzero(ok)
            if len(first):
                i = first[0]
                ln = int.from_bytes(bytes(buf[start[i]:start[i] + 4]),
                                    "big" if big[i] else "little")
                fields[name] = bytes(buf[start[i] + 4:start[i] + 4 + ln]).rstrip(b"\0").decode(
                    "utf-8", "replace")
            else:
                fields[name] = ""
            continue
        size = np.dtype(typ).itemsize
        raw = gather_rows(buf, start, size * count)
        values = raw.view("<" + typ).reshape(n, count).astype(np.float64, copy=False)
        if big.any():
            values = values.copy()
            values[big] = raw[big].view(">" + typ).reshape(-1, count)
        fields[name] = values if all_ok else values[ok]
    return fields, ok


def _get(d: dict, *path, default=np.nan):
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def _xyz(d: dict, key: str) -> list[float]:
    v = d.get(key) or {}
    return [float(v.get("x", np.nan)), float(v.get("y", np.nan)), float(v.get("z", np.nan))]


def _json_stamp(msg: dict) -> tuple[float, float]:
    """(sec, nanosec) of a ROS 2 JSON ``header.stamp`` or a foxglove ``timestamp``."""
    stamp = _get(msg, "header", "stamp", default=None) or msg.get("timestamp") or {}
    return float(stamp.get("sec", 0)), float(stamp.get("nanosec", stamp.get("nsec", 0)))


def decode_json(buf, offs, lens, short_name: str) -> tuple[dict, np.ndarray]:
    """The same field arrays as :func:`decode_cdr`, from JSON-encoded messages (one Python call
    per message: JSON has no fixed layout)."""
    rows, ok = [], np.zeros(len(offs), bool)
    for i, (o, n) in enumerate(zip(offs, lens)):
        try:
            rows.append(json.loads(bytes(buf[o:o + n])))
            ok[i] = True
        except (ValueError, UnicodeDecodeError):
            continue
    stamp = [_json_stamp(r) for r in rows]
    fields: dict = {"sec": np.array([[s[0]] for s in stamp], float).reshape(-1, 1),
                    "nanosec": np.array([[s[1]] for s in stamp], float).reshape(-1, 1),
                    "frame_id": (_get(rows[0], "header", "frame_id", default=None)
                                 or rows[0].get("frame_id", "")) if rows else ""}
    vec = {"Imu": ["angular_velocity", "linear_acceleration"], "MagneticField": ["magnetic_field"],
           "TwistStamped": ["linear"], "TwistWithCovarianceStamped": ["linear"],
           "Odometry": ["linear"]}.get(short_name, [])
    for key in vec:
        if short_name.startswith("Twist"):
            fields[key] = np.array([_xyz(r.get("twist", {}).get("twist", r.get("twist", {})), key)
                                    for r in rows]).reshape(-1, 3)
        elif short_name == "Odometry":
            fields[key] = np.array([_xyz(r.get("twist", {}).get("twist", {}), key)
                                    for r in rows]).reshape(-1, 3)
        else:
            fields[key] = np.array([_xyz(r, key) for r in rows]).reshape(-1, 3)
    if short_name in ("NavSatFix", "LocationFix"):
        for key in ("latitude", "longitude", "altitude"):
            fields[key] = np.array([[float(r.get(key, np.nan))] for r in rows]).reshape(-1, 1)
        fields["position_covariance"] = np.array(
            [list(r.get("position_covariance", [np.nan] * 9)) for r in rows], float).reshape(-1, 9)
        fields["position_covariance_type"] = np.array(
            [[r.get("position_covariance_type", 0)] for r in rows], float).reshape(-1, 1)
        fields["status"] = np.array([[_get(r, "status", "status", default=0)] for r in rows],
                                    float).reshape(-1, 1)
    if short_name == "FluidPressure":
        fields["fluid_pressure"] = np.array([[r.get("fluid_pressure", np.nan)] for r in rows],
                                            float).reshape(-1, 1)
    return fields, ok


# ---------------------------------------------------------------------------------- reading

def read_mcap(path: Path, options) -> Log:
    """Read an MCAP file with ROS 2 (cdr) or JSON sensor channels (see the module docstring)."""
    path = Path(path)
    wanted = {getattr(options, o) for o in OPTION_FOR_KIND.values() if getattr(options, o)}
    try:
        buf = np.memmap(path, np.uint8, mode="r")
    except (ValueError, OSError) as exc:
        raise LogFormatError(f"{path}: cannot map the file ({exc}); is it empty?") from None
    walker = _Walker(path, wanted)
    walker.walk(buf)
    if not walker.channels:
        detail = walker.problems[0] if walker.problems else "no channel records"
        raise LogFormatError(f"{path}: no readable MCAP channels ({detail}); the file is cut "
                             "short or corrupt")
    channels = {c.topic: c for c in walker.channels.values()}
    encodings = {c.encoding for c in channels.values() if c.count}
    log = Log(source=str(path),
              format="MCAP (JSON)" if encodings == {"json"} else "MCAP (ROS 2)")
    log.warnings.extend(walker.problems)
    log.note_dropped("MCAP chunks that could not be decompressed", walker.bad_chunks)
    log.note_dropped("MCAP messages on a channel never defined",
                     walker.undefined_channel_messages)
    log.metadata.update({"mcap_profile": walker.profile, "mcap_library": walker.library})
    log.metadata["topics"] = {c.topic: {"schema": c.schema, "encoding": c.encoding,
                                        "messages": c.count} for c in channels.values()}
    log.assumptions.append("ROS REP-103 frames: body FLU -> FRD (x, -y, -z), ENU -> NED")

    chosen = _choose_topics(channels, options, log)
    decoded = {kind: _decode_channel(channels[topic], log) for kind, topic in chosen.items()}
    if "imu" in decoded:
        log.imu = _imu(decoded["imu"], chosen["imu"], log)
        if options.imu_rotation_deg is None:
            note = check_gravity_axis(log.imu, "FLU", FLU_TO_FRD)
            if note:
                log.warnings.append(note)
    else:
        log.warnings.append("no IMU channel (sensor_msgs/msg/Imu) in the file: imu=None; "
                            "name one with --imu-topic")
    if "gnss" in decoded:
        log.gnss = _gnss(decoded["gnss"], chosen["gnss"], decoded.get("gnss_vel"),
                         chosen.get("gnss_vel"), log)
    else:
        log.warnings.append("no GNSS channel (sensor_msgs/msg/NavSatFix) in the file: gnss=None")
    if "mag" in decoded:
        t, f = decoded["mag"]
        rows = clean_time(np.column_stack([t, f["magnetic_field"] * FLU_TO_FRD]), log, chosen["mag"])
        log.mag = MagData(rows[:, 0], rows[:, 1:4], calibrated=False, name=f"mag ({chosen['mag']})")
        log.assumptions.append(f"{chosen['mag']}: MagneticField in tesla, FLU; calibration unknown")
    if "baro" in decoded:
        t, f = decoded["baro"]
        p = f["fluid_pressure"][:, 0]
        alt = 44330.77 * (1.0 - (p / 101325.0) ** 0.190263)
        rows = clean_time(np.column_stack([t, alt, p]), log, chosen["baro"])
        log.baro = BaroData(rows[:, 0], rows[:, 1], rows[:, 2], name=f"baro ({chosen['baro']})")
        log.assumptions.append(f"{chosen['baro']}: pressure altitude from the ISA standard "
                               "atmosphere (101325 Pa at 0 m)")
    if "odometry" in decoded:
        t, f = decoded["odometry"]
        rows = clean_time(np.column_stack([t, f["linear"] * FLU_TO_FRD]), log, chosen["odometry"])
        log.odometry = OdometryData(rows[:, 0], rows[:, 1:4], name=f"odometry ({chosen['odometry']})")
        log.assumptions.append(f"{chosen['odometry']}: nav_msgs/Odometry twist is the velocity in "
                               "its child frame (FLU -> FRD); kept as wheel odometry, not as a "
                               "reference trajectory")
    return log


def _choose_topics(channels: dict[str, ChannelData], options, log: Log) -> dict[str, str]:
    chosen: dict[str, str] = {}
    for kind in ("imu", "gnss", "gnss_vel", "mag", "baro", "odometry"):
        option = OPTION_FOR_KIND.get(kind)
        named = getattr(options, option) if option else None
        if named:
            if named not in channels:
                raise LogFormatError(
                    f"{log.source}: topic {named!r} (--{option.replace('_', '-')}) is not in the "
                    f"file; topics: {', '.join(sorted(channels)) or 'none'}")
            chosen[kind] = named
            continue
        found = sorted((c for c in channels.values()
                        if c.encoding in ("cdr", "json") and c.count
                        and KINDS.get(schema_short_name(c.schema)) == kind),
                       key=lambda c: -c.count)
        if found:
            chosen[kind] = found[0].topic
            if len(found) > 1 and option:
                log.warnings.append(
                    f"several {kind} topics ({', '.join(c.topic for c in found)}); used "
                    f"{found[0].topic} (most messages); choose with --{option.replace('_', '-')}")
    for c in channels.values():
        if c.encoding not in ("cdr", "json") and KINDS.get(schema_short_name(c.schema)):
            log.warnings.append(f"{c.topic}: message encoding {c.encoding!r} is not supported "
                                "(only ROS 2 cdr and json)")
    return chosen


def _decode_channel(ch: ChannelData, log: Log) -> tuple[np.ndarray, dict]:
    """Time (s) and field arrays of one channel; malformed messages are counted and dropped."""
    if not ch.decodable:
        raise LogFormatError(f"{log.source}: topic {ch.topic} has schema {ch.schema!r} "
                             f"({ch.encoding}), which insproc cannot decode; name a topic of a "
                             "supported type")
    fields, ok, log_time = ch.joined()
    log.note_dropped(f"{ch.topic}: malformed messages", int((~ok).sum()))
    if not ok.any():
        return np.zeros(0), fields
    stamp = fields["sec"][:, 0] + 1e-9 * fields["nanosec"][:, 0]
    if np.all(stamp == 0) or not np.all(np.isfinite(stamp)):
        log.assumptions.append(f"{ch.topic}: header stamps are empty; used the MCAP log_time")
        stamp = log_time[ok] * 1e-9
    else:
        log.assumptions.append(f"{ch.topic}: time is the message header stamp (sec + nanosec)")
    log.metadata.setdefault("frame_ids", {})[ch.topic] = fields.get("frame_id", "")
    return stamp, fields


def _imu(decoded, topic: str, log: Log) -> ImuData:
    t, f = decoded
    rows = np.column_stack([t, f["angular_velocity"] * FLU_TO_FRD,
                            f["linear_acceleration"] * FLU_TO_FRD])
    rows = clean_time(rows, log, topic)
    return ImuData(rows[:, 0], rows[:, 1:4], rows[:, 4:7], increments=False, name=f"imu ({topic})")


def _gnss(decoded, topic: str, vel_decoded, vel_topic: str | None, log: Log) -> GnssData:
    t, f = decoded
    lat, lon, alt = f["latitude"][:, 0], f["longitude"][:, 0], f["altitude"][:, 0]
    status = f["status"][:, 0] if "status" in f else np.zeros(len(t))
    # NavSatStatus: -1 no fix, 0 fix, 1 SBAS-augmented, 2 ground-based augmentation
    fix_type = np.where(status < 0, 0, np.where(status >= 1, 4, 3)).astype(float)
    cov = f["position_covariance"]
    known = f["position_covariance_type"][:, 0] > 0
    # ENU covariance, row-major 3x3: east = [0], north = [4], up = [8]
    sigma = np.sqrt(np.abs(np.column_stack([cov[:, 4], cov[:, 0], cov[:, 8]])))
    sigma[~known] = np.nan
    cols = [t[:, None], np.radians(lat)[:, None], np.radians(lon)[:, None], alt[:, None], sigma,
            fix_type[:, None]]
    if vel_decoded is not None and len(vel_decoded[0]):
        tv, fv = vel_decoded
        enu = fv["linear"]
        vel_ned = np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]])
        order = np.argsort(tv, kind="stable")
        # velocity on the fix times: nearest velocity message, if within half a fix interval
        tol = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.1
        idx = np.clip(np.searchsorted(tv[order], t), 1, len(tv) - 1) if len(tv) > 1 else \
            np.zeros(len(t), int)
        cand = np.stack([idx - 1, idx]) if len(tv) > 1 else np.stack([idx, idx])
        best = cand[np.argmin(np.abs(tv[order][cand] - t), axis=0), np.arange(len(t))]
        v = vel_ned[order][best]
        v[np.abs(tv[order][best] - t) > tol] = np.nan
        cols.append(v)
        log.assumptions.append(f"{vel_topic}: GNSS velocity (ENU twist linear) -> NED, nearest "
                               f"message to each {topic} fix")
    rows = clean_time(np.hstack(cols), log, topic)
    no_fix = int((rows[:, 7] < 3).sum())
    if no_fix:
        log.warnings.append(f"{topic}: {no_fix} of {len(rows)} fixes have status NO_FIX")
    log.assumptions.append(f"{topic}: NavSatFix altitude is WGS84 ellipsoidal height")
    sig = rows[:, 4:7]
    return GnssData(rows[:, 0], rows[:, 1:4],
                    vel_ned=rows[:, 8:11] if rows.shape[1] > 8 else None,
                    pos_sigma_ned=sig if np.isfinite(sig).any() else None,
                    fix_type=rows[:, 7].astype(int), name=f"gnss ({topic})")
