"""Writers for synthetic ROS 2 MCAP files (tests and benchmarks): CDR encoding done by hand, so
that the reader is checked against an independent encoder."""

from __future__ import annotations

import json
import struct

import numpy as np
from mcap.writer import CompressionType, Writer


class Cdr:
    """XCDR1 encoder: 4-byte encapsulation header, then primitives aligned to their size
    (counted from the end of the encapsulation header)."""

    def __init__(self, big_endian: bool = False):
        self.big = big_endian
        self.buf = bytearray(b"\x00\x00\x00\x00" if big_endian else b"\x00\x01\x00\x00")

    def _align(self, n: int) -> None:
        while (len(self.buf) - 4) % n:
            self.buf.append(0)

    def put(self, fmt: str, *values) -> "Cdr":
        size = struct.calcsize("<" + fmt.lstrip("0123456789"))
        self._align(min(size, 8))
        self.buf += struct.pack((">" if self.big else "<") + fmt, *values)
        return self

    def string(self, s: str) -> "Cdr":
        raw = s.encode() + b"\0"
        self.put("I", len(raw))
        self.buf += raw
        return self

    def header(self, t: float, frame_id: str) -> "Cdr":
        sec = int(np.floor(t))
        return self.put("i", sec).put("I", int(round((t - sec) * 1e9))).string(frame_id)

    def bytes(self) -> bytes:
        return bytes(self.buf)


def imu_cdr(t, gyro_flu, accel_flu, frame_id="imu_link", big_endian=False) -> bytes:
    c = Cdr(big_endian).header(t, frame_id)
    c.put("4d", 0.0, 0.0, 0.0, 1.0).put("9d", *([0.0] * 9))
    c.put("3d", *gyro_flu).put("9d", *([0.0] * 9))
    c.put("3d", *accel_flu).put("9d", *([0.0] * 9))
    return c.bytes()


def navsatfix_cdr(t, lat_deg, lon_deg, alt_m, status=0, cov_enu=(0.0,) * 9, cov_type=0,
                  frame_id="gps") -> bytes:
    c = Cdr().header(t, frame_id).put("b", status).put("H", 1)
    c.put("3d", lat_deg, lon_deg, alt_m).put("9d", *cov_enu).put("B", cov_type)
    return c.bytes()


def twist_cov_cdr(t, linear_enu, frame_id="gps") -> bytes:
    return Cdr().header(t, frame_id).put("3d", *linear_enu).put("3d", 0, 0, 0) \
        .put("36d", *([0.0] * 36)).bytes()


def odometry_cdr(t, linear_flu, frame_id="odom", child="base_link") -> bytes:
    c = Cdr().header(t, frame_id).string(child)
    c.put("3d", 0, 0, 0).put("4d", 0, 0, 0, 1).put("36d", *([0.0] * 36))
    return c.put("3d", *linear_flu).put("3d", 0, 0, 0).put("36d", *([0.0] * 36)).bytes()


def imu_cdr_bulk(t: np.ndarray, gyro_flu: np.ndarray, accel_flu: np.ndarray,
                 frame_id: str = "imu_link") -> np.ndarray:
    """(N, L) uint8: the same bytes as :func:`imu_cdr` for N messages at once (for big files)."""
    fid = frame_id.encode() + b"\0"
    head = 12 + len(fid)
    start = (head + 7) & ~7
    length = 4 + start + 37 * 8
    out = np.zeros((len(t), length), np.uint8)
    out[:, 1] = 1
    sec = np.floor(t).astype("<i4")
    nsec = np.round((t - sec) * 1e9).astype("<u4")
    out[:, 4:8] = sec.view(np.uint8).reshape(-1, 4)
    out[:, 8:12] = nsec.view(np.uint8).reshape(-1, 4)
    out[:, 12:16] = np.frombuffer(struct.pack("<I", len(fid)), np.uint8)
    out[:, 16:16 + len(fid)] = np.frombuffer(fid, np.uint8)
    floats = np.zeros((len(t), 37))
    floats[:, 3] = 1.0
    floats[:, 13:16] = gyro_flu
    floats[:, 25:28] = accel_flu
    out[:, 4 + start:] = floats.astype("<f8").view(np.uint8).reshape(len(t), -1)
    return out


def write_mcap(path, channels: dict, compression: str = "zstd", chunked: bool = True,
               encoding: str = "cdr") -> None:
    """``channels``: topic -> (schema name, list of (log_time_ns, message bytes)); messages are
    written in log-time order over all channels."""
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    with open(path, "wb") as fh:
        w = Writer(fh, compression=comp, use_chunking=chunked, chunk_size=1 << 20)
        w.start(profile="ros2" if encoding == "cdr" else "", library="insproc tests")
        ids, events = {}, []
        for topic, (schema, msgs) in channels.items():
            sid = w.register_schema(schema, "ros2msg" if encoding == "cdr" else "jsonschema", b"")
            ids[topic] = w.register_channel(topic, encoding, sid)
            events += [(int(lt), topic, data) for lt, data in msgs]
        events.sort(key=lambda e: e[0])
        for lt, topic, data in events:
            w.add_message(ids[topic], lt, data, lt)
        w.finish()


def json_bytes(msg: dict) -> bytes:
    return json.dumps(msg).encode()
