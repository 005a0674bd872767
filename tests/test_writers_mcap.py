"""solution.mcap read back with the mcap library: schemas, channels, counts and values."""

import json
import struct

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from insproc.log import Log
from insproc.nav.earth import lla_to_ned
from insproc.writers.run import write_run

from .synthetic import make_reference, make_run

# --- a minimal JSON-schema validator for the keywords our schemas use -----------------------

_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def _type_ok(value, t):
    if t == "null":
        return value is None
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, _TYPES[t])


def validate(value, schema, path="$"):
    """Raise AssertionError naming the path of the first violation."""
    types = schema.get("type")
    if types is not None:
        types = types if isinstance(types, list) else [types]
        assert any(_type_ok(value, t) for t in types), f"{path}: {value!r} is not {types}"
    if "enum" in schema:
        assert value in schema["enum"], f"{path}: {value!r} not in {schema['enum']}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        assert value >= schema.get("minimum", -np.inf), f"{path}: below minimum"
        assert value <= schema.get("maximum", np.inf), f"{path}: above maximum"
    if isinstance(value, dict):
        for k in schema.get("required", []):
            assert k in value, f"{path}: missing {k}"
        props = schema.get("properties", {})
        for k, v in value.items():
            assert k in props, f"{path}: unexpected property {k}"
            validate(v, props[k], f"{path}.{k}")
    if isinstance(value, list):
        assert len(value) >= schema.get("minItems", 0), f"{path}: too few items"
        assert len(value) <= schema.get("maxItems", 10**9), f"{path}: too many items"
        for i, v in enumerate(value):
            validate(v, schema.get("items", {}), f"{path}[{i}]")


def test_validator_rejects_bad_messages():
    schema = {"type": "object", "required": ["a"], "properties": {
        "a": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
        "b": {"type": "integer", "enum": [0, 3]}}}
    validate({"a": [1.0, 2], "b": 3}, schema)
    for bad in ({"a": [1.0]}, {"a": [1.0, "x"]}, {"b": 3}, {"a": [1, 2], "b": 1},
                {"a": [1, 2], "c": 0}, {"a": [1, 2], "b": 3.0}):
        with pytest.raises(AssertionError):
            validate(bad, schema)


# --- fixtures --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run():
    result = make_run(duration=40.0)
    ref = make_reference(result)
    return result, ref


_WRITTEN = {}


def _write(tmp_path, run, flavor):
    """Write the run once per flavor per test session (writing is what takes time)."""
    if flavor not in _WRITTEN:
        result, ref = run
        log = Log(source=str(tmp_path / "missing.bin"), format="test", reference=ref)
        out = tmp_path / flavor
        write_run(result, log, out, mcap_flavor=flavor)
        _WRITTEN[flavor] = out
    return _WRITTEN[flavor]


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=True)]
    return summary, msgs


def _by_topic(msgs):
    out = {}
    for s, c, m in msgs:
        out.setdefault(c.topic, []).append((s, c, m))
    return out


# --- Foxglove flavor -------------------------------------------------------------------------

def test_foxglove_mcap_schemas_channels_counts(tmp_path, run):
    result, ref = run
    out = _write(tmp_path, run, "foxglove")
    summary, msgs = _read(out / "solution.mcap")
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(msgs)
    assert summary.chunk_indexes, "file is chunked"
    assert all(ci.compression in ("zstd", "lz4") for ci in summary.chunk_indexes)
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    for name in ("foxglove.LocationFix", "foxglove.PoseInFrame", "foxglove.FrameTransform",
                 "insproc.NavState", "insproc.Innovation"):
        assert schemas[name] == "jsonschema"
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    topics = _by_topic(msgs)
    n_sm = len(pd.read_csv(out / "solution.csv"))
    n_fw = len(pd.read_csv(out / "solution_forward.csv"))
    for label, n in (("smoothed", n_sm), ("forward", n_fw)):
        for kind in ("fix", "pose", "tf", "state"):
            assert len(topics[f"/insproc/{label}/{kind}"]) == n
    for name, rec in result.innovations.items():
        assert len(topics[f"/insproc/innovations/{name}"]) == len(rec)
    for kind in ("fix", "pose", "tf", "state"):
        assert len(topics[f"/reference/{kind}"]) == len(ref)
    # channel counts in the summary statistics agree
    for cid, count in summary.statistics.channel_message_counts.items():
        assert count == len(topics[summary.channels[cid].topic])
    times = [m.log_time for _, _, m in msgs]
    assert times == sorted(times)


def test_foxglove_every_message_validates(tmp_path, run):
    out = _write(tmp_path, run, "foxglove")
    _, msgs = _read(out / "solution.mcap")
    for schema, channel, message in msgs:
        validate(json.loads(message.data), json.loads(schema.data), channel.topic)


def test_foxglove_fix_values_match_csv_and_covariance_is_enu(tmp_path, run):
    result, _ = run
    out = _write(tmp_path, run, "foxglove")
    _, msgs = _read(out / "solution.mcap")
    topics = _by_topic(msgs)
    for label, csv_name, sol in (("smoothed", "solution.csv", result.smoothed),
                                 ("forward", "solution_forward.csv", result.forward)):
        df = pd.read_csv(out / csv_name)
        fixes = [json.loads(m.data) for _, _, m in topics[f"/insproc/{label}/fix"]]
        lat = np.array([f["latitude"] for f in fixes])
        lon = np.array([f["longitude"] for f in fixes])
        alt = np.array([f["altitude"] for f in fixes])
        t = np.array([f["timestamp"]["sec"] + 1e-9 * f["timestamp"]["nsec"] for f in fixes])
        np.testing.assert_allclose(t, df["time_s"], atol=1e-9)
        np.testing.assert_allclose(lat, df["lat_deg"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(lon, df["lon_deg"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(alt, df["alt_m"], rtol=0, atol=1e-5)
        cov = np.array([f["position_covariance"] for f in fixes]).reshape(-1, 3, 3)
        ned = sol.pos_cov_ned
        assert abs(ned[:, 0, 1]).min() > 0  # the test covariance is not diagonal
        # ENU rows/cols: E = N_ned[1], N = N_ned[0], U = -D
        np.testing.assert_allclose(cov[:, 0, 0], ned[:, 1, 1])
        np.testing.assert_allclose(cov[:, 1, 1], ned[:, 0, 0])
        np.testing.assert_allclose(cov[:, 2, 2], ned[:, 2, 2])
        np.testing.assert_allclose(cov[:, 0, 1], ned[:, 1, 0])
        np.testing.assert_allclose(cov[:, 1, 0], ned[:, 0, 1])
        np.testing.assert_allclose(cov[:, 0, 2], -ned[:, 1, 2])
        np.testing.assert_allclose(cov[:, 1, 2], -ned[:, 0, 2])
        np.testing.assert_allclose(cov[:, 2, 0], -ned[:, 2, 1])
        np.testing.assert_allclose(np.sqrt(cov[:, 0, 0]), df["sigma_e_m"], rtol=1e-8)
        assert {f["position_covariance_type"] for f in fixes} == {3}


def test_foxglove_pose_and_state(tmp_path, run):
    result, _ = run
    sol = result.smoothed
    out = _write(tmp_path, run, "foxglove")
    _, msgs = _read(out / "solution.mcap")
    topics = _by_topic(msgs)
    poses = [json.loads(m.data) for _, _, m in topics["/insproc/smoothed/pose"]]
    pos = np.array([[p["pose"]["position"][k] for k in "xyz"] for p in poses])
    q = np.array([[p["pose"]["orientation"][k] for k in "xyzw"] for p in poses])
    origin = sol.lla[0]
    ned = lla_to_ned(sol.lla, origin)
    np.testing.assert_allclose(pos, np.column_stack([ned[:, 1], ned[:, 0], -ned[:, 2]]),
                               atol=1e-6)
    # body forward axis of the FLU quaternion in ENU vs the ZYX formula in NED
    x, y, z, w = q.T
    fwd_enu = np.column_stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    roll, pitch, yaw = sol.euler.T
    fwd_ned = np.column_stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch),
                               -np.sin(pitch)])
    np.testing.assert_allclose(fwd_enu, np.column_stack([fwd_ned[:, 1], fwd_ned[:, 0],
                                                         -fwd_ned[:, 2]]), atol=1e-9)
    # body left axis: FRD right axis negated; right axis in NED for ZYX angles
    left_enu = np.column_stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])
    right_ned = np.column_stack([
        np.cos(yaw) * np.sin(pitch) * np.sin(roll) - np.sin(yaw) * np.cos(roll),
        np.sin(yaw) * np.sin(pitch) * np.sin(roll) + np.cos(yaw) * np.cos(roll),
        np.cos(pitch) * np.sin(roll)])
    np.testing.assert_allclose(left_enu, -np.column_stack([right_ned[:, 1], right_ned[:, 0],
                                                           -right_ned[:, 2]]), atol=1e-9)
    states = [json.loads(m.data) for _, _, m in topics["/insproc/smoothed/state"]]
    df = pd.read_csv(out / "solution.csv")
    np.testing.assert_allclose([s["attitude_deg"]["yaw"] for s in states], df["yaw_deg"],
                               atol=1e-7)
    np.testing.assert_allclose([s["velocity_ned_m_s"]["east"] for s in states], df["ve_m_s"],
                               atol=1e-7)
    np.testing.assert_allclose([s["sigma"]["down_m"] for s in states], df["sigma_d_m"],
                               rtol=1e-8)
    np.testing.assert_allclose([s["gyro_bias_deg_h"]["z"] for s in states],
                               np.degrees(df["gyro_bias_z_rad_s"]) * 3600, rtol=1e-8)
    inn = [json.loads(m.data) for _, _, m in topics["/insproc/innovations/gnss_pos"]]
    rec = result.innovations["gnss_pos"]
    np.testing.assert_allclose([i["nis"] for i in inn], rec.nis)
    np.testing.assert_allclose([i["innovation"] for i in inn], rec.innovation)
    assert inn[0]["components"] == ["n", "e", "d"]
    assert inn[0]["nis_lower_95"] < 3 < inn[0]["nis_upper_95"]


# --- ROS 2 flavor ----------------------------------------------------------------------------

class CdrReader:
    """Sequential little-endian CDR decoding, independent of the writer's layout code."""

    def __init__(self, data: bytes):
        assert data[:4] == b"\x00\x01\x00\x00", "CDR_LE encapsulation header"
        self.buf, self.pos = data[4:], 0

    def _prim(self, fmt):
        size = struct.calcsize(fmt)
        self.pos += (-self.pos) % size
        (v,) = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return v

    def f64(self, n=None):
        return self._prim("d") if n is None else [self._prim("d") for _ in range(n)]

    def string(self):
        n = self._prim("I")
        s = self.buf[self.pos:self.pos + n]
        self.pos += n
        assert s.endswith(b"\0")
        return s[:-1].decode()

    def header(self):
        return self._prim("i"), self._prim("I"), self.string()

    def done(self):
        return self.pos == len(self.buf)


def decode_navsatfix(data):
    r = CdrReader(data)
    sec, nsec, frame = r.header()
    status, service = r._prim("b"), r._prim("H")
    lat, lon, alt = r.f64(), r.f64(), r.f64()
    cov = r.f64(9)
    ctype = r._prim("B")
    assert r.done()
    return dict(t=sec + 1e-9 * nsec, frame=frame, status=status, service=service, lat=lat,
                lon=lon, alt=alt, cov=np.array(cov), ctype=ctype)


def decode_odometry(data):
    r = CdrReader(data)
    sec, nsec, frame = r.header()
    child = r.string()
    pos, quat, pcov = r.f64(3), r.f64(4), r.f64(36)
    lin, ang, tcov = r.f64(3), r.f64(3), r.f64(36)
    assert r.done()
    return dict(t=sec + 1e-9 * nsec, frame=frame, child=child, pos=np.array(pos),
                quat=np.array(quat), pcov=np.array(pcov).reshape(6, 6), lin=np.array(lin),
                ang=np.array(ang), tcov=np.array(tcov).reshape(6, 6))


def test_ros2_mcap_decodes(tmp_path, run):
    result, ref = run
    out = _write(tmp_path, run, "ros2")
    summary, msgs = _read(out / "solution.mcap")
    assert summary.statistics.message_count == len(msgs)
    assert summary.chunk_indexes
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        "sensor_msgs/msg/NavSatFix": "ros2msg", "nav_msgs/msg/Odometry": "ros2msg",
        "tf2_msgs/msg/TFMessage": "ros2msg", "geometry_msgs/msg/Vector3Stamped": "ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    topics = _by_topic(msgs)
    assert set(topics) == ({f"/insproc/{lab}/{k}" for lab in ("smoothed", "forward")
                            for k in ("fix", "odom")} | {"/reference/fix", "/reference/odom", "/tf"}
                           | {f"/insproc/{k}/{n}" for k in ("innovations", "nis")
                              for n in result.innovations})
    sol = result.smoothed
    df = pd.read_csv(out / "solution.csv")
    fixes = [decode_navsatfix(m.data) for _, _, m in topics["/insproc/smoothed/fix"]]
    assert len(fixes) == len(df)
    assert {f["frame"] for f in fixes} == {"base_link"}
    np.testing.assert_allclose([f["t"] for f in fixes], df["time_s"], atol=1e-9)
    np.testing.assert_allclose([f["lat"] for f in fixes], np.degrees(sol.lla[:, 0]), atol=1e-12)
    np.testing.assert_allclose([f["alt"] for f in fixes], sol.lla[:, 2], atol=1e-9)
    cov = np.array([f["cov"] for f in fixes]).reshape(-1, 3, 3)
    np.testing.assert_allclose(cov[:, 0, 1], sol.pos_cov_ned[:, 1, 0])
    np.testing.assert_allclose(cov[:, 0, 2], -sol.pos_cov_ned[:, 1, 2])
    assert {f["ctype"] for f in fixes} == {3}
    odo = [decode_odometry(m.data) for _, _, m in topics["/insproc/smoothed/odom"]]
    assert len(odo) == len(df)
    # REP 105: odometry in odom (map -> odom is the identity), the vehicle is base_link
    assert odo[0]["frame"] == "odom" and odo[0]["child"] == "base_link"
    ned = lla_to_ned(sol.lla, sol.lla[0])
    np.testing.assert_allclose([o["pos"] for o in odo],
                               np.column_stack([ned[:, 1], ned[:, 0], -ned[:, 2]]), atol=1e-6)
    np.testing.assert_allclose([np.linalg.norm(o["quat"]) for o in odo], 1.0, atol=1e-12)
    np.testing.assert_allclose([np.linalg.norm(o["lin"]) for o in odo],
                               np.linalg.norm(sol.vel_ned, axis=1), rtol=1e-9)
    np.testing.assert_allclose([o["pcov"][:3, :3] for o in odo], cov)
    np.testing.assert_allclose([np.trace(o["tcov"][:3, :3]) for o in odo],
                               np.sum(sol.vel_sigma_ned**2, axis=1), rtol=1e-9)
    ref_fix = [decode_navsatfix(m.data) for _, _, m in topics["/reference/fix"]]
    assert len(ref_fix) == len(ref)
    assert {f["ctype"] for f in ref_fix} == {0}
    np.testing.assert_allclose([f["lon"] for f in ref_fix], np.degrees(ref.lla[:, 1]),
                               atol=1e-12)
