"""solution.mcap: the solution for Foxglove (JSON + jsonschema) or for ROS 2 (CDR).

Foxglove flavor (opens with no setup):

* ``/insproc/<label>/fix``   foxglove.LocationFix, for the Map panel; ``position_covariance``
  is the ENU (row-major) form of our NED position covariance, type 3 (known);
* ``/insproc/<label>/pose``  foxglove.PoseInFrame in the local ENU frame ``map`` (origin: the
  first epoch of the best solution; written to the ``insproc`` metadata record);
* ``/insproc/<label>/tf``    foxglove.FrameTransform ``map`` -> ``<label>_body`` (body FLU);
* ``/insproc/<label>/state`` insproc.NavState: position, NED velocity, attitude in degrees,
  sigmas and biases, for the Plot panel;
* ``/insproc/innovations/<name>`` insproc.Innovation: innovation, its sigma, NIS and 95% band;
* ``/reference/fix``, ``/reference/pose``, ``/reference/tf``, ``/reference/state``: the onboard
  estimator, when the log had one; ``/truth/...`` the same for the log's truth (simulator);
* ``/gnss/fix`` foxglove.LocationFix: the receiver's own 3D fixes, as logged (diagonal
  covariance from the receiver's accuracy when it gives one).

ROS 2 flavor (for ``ros2 bag play``, frames as REP 105 has them): ``/tf``
tf2_msgs/msg/TFMessage with ``map -> odom`` (identity: the solution is already globally
referenced) and ``odom -> base_link`` (the best solution, smoothed when there is one),
``odom -> base_link_forward`` (the forward filter), ``odom -> base_link_onboard`` (the onboard
estimator) and ``odom -> base_link_truth``; ``/insproc/<label>/fix`` sensor_msgs/msg/NavSatFix
and ``/insproc/<label>/odom`` nav_msgs/msg/Odometry (pose in ``odom``, which is the local ENU
frame from the map origin, twist in the body FLU frame), the same for ``/reference/...`` and
``/truth/...``; ``/gnss/fix`` NavSatFix of the raw fixes (frame ``gnss``); per measurement
``/insproc/innovations/<name>`` geometry_msgs/msg/Vector3Stamped (the innovation's components
in x, y, z, NaN where it has fewer; frame_id names them and the unit) and
``/insproc/nis/<name>`` Vector3Stamped (x: NIS, y and z: its 95 % chi-square band). CDR
little-endian, ros2msg schemas.

``<label>`` is ``smoothed`` and ``forward``. Time stamps and MCAP log times are Unix time when
the log ties its clock to UTC (:mod:`insproc.writers.timebase`), else the log's own clock.
"""

from __future__ import annotations

import dataclasses
import json
import math
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .. import __version__
from ..chisquare import chi2
from ..log import GnssData, Trajectory
from ..nav.attitude import rotation_from_euler
from ..nav.earth import lla_to_ned
from ..solution import InnovationRecord, NavSolution, RunResult
from .frames import FRD_TO_FLU, cov_ned_to_enu, local_enu, quat_xyzw_flu_enu, stamp
from .mcap_container import ChannelMessages, McapStream
from .textfmt import BOOLEAN, INTEGER, Column, columns, render_json
from .timebase import TimeBase

MAP_FRAME = "map"
ODOM_FRAME = "odom"
#: ROS 2 child frames (REP 105 names the vehicle's frame base_link)
ROS_BODY_FRAMES = {"best": "base_link", "forward": "base_link_forward",
                   "reference": "base_link_onboard", "truth": "base_link_truth"}

# --- JSON schemas -------------------------------------------------------------------------

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
TIME_SCHEMA = {"type": "object", "title": "time",
               "properties": {"sec": {"type": "integer", "minimum": 0},
                              "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
               "required": ["sec", "nsec"]}
VECTOR3_SCHEMA = {"type": "object", "title": "foxglove.Vector3",
                  "properties": {k: _NUM for k in "xyz"}, "required": list("xyz")}
QUATERNION_SCHEMA = {"type": "object", "title": "foxglove.Quaternion",
                     "properties": {k: _NUM for k in "xyzw"}, "required": list("xyzw")}


def _obj(title, properties, required=None, description=None):
    schema = {"title": title, "type": "object", "properties": properties,
              "required": list(properties) if required is None else required}
    if description:
        schema["description"] = description
    return schema


LOCATION_FIX_SCHEMA = _obj("foxglove.LocationFix", {
    "timestamp": TIME_SCHEMA,
    "frame_id": {"type": "string"},
    "latitude": _NUM, "longitude": _NUM, "altitude": _NUM,
    "position_covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
    "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
}, description="A navigation satellite fix (here: the insproc solution); covariance ENU, m^2")

POSE_IN_FRAME_SCHEMA = _obj("foxglove.PoseInFrame", {
    "timestamp": TIME_SCHEMA,
    "frame_id": {"type": "string"},
    "pose": _obj("foxglove.Pose", {"position": VECTOR3_SCHEMA, "orientation": QUATERNION_SCHEMA}),
})

FRAME_TRANSFORM_SCHEMA = _obj("foxglove.FrameTransform", {
    "timestamp": TIME_SCHEMA,
    "parent_frame_id": {"type": "string"},
    "child_frame_id": {"type": "string"},
    "translation": VECTOR3_SCHEMA,
    "rotation": QUATERNION_SCHEMA,
})


def _num_obj(title, keys):
    return _obj(title, {k: _NUM_OR_NULL for k in keys}, required=[])


NAV_STATE_SCHEMA = _obj("insproc.NavState", {
    "timestamp": TIME_SCHEMA,
    "source": {"type": "string"},
    "latitude_deg": _NUM_OR_NULL, "longitude_deg": _NUM_OR_NULL, "altitude_m": _NUM_OR_NULL,
    "position_ned_m": _num_obj("position NED from the map origin, m", ["north", "east", "down"]),
    "velocity_ned_m_s": _num_obj("velocity NED, m/s", ["north", "east", "down"]),
    "speed_horizontal_m_s": _NUM_OR_NULL,
    "attitude_deg": _num_obj("ZYX Euler angles, degrees, yaw in [0, 360)",
                             ["roll", "pitch", "yaw"]),
    "sigma": _num_obj("1-sigma", ["north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
                                  "roll_deg", "pitch_deg", "yaw_deg"]),
    "accel_bias_m_s2": _num_obj("body FRD", list("xyz")),
    "accel_bias_sigma_m_s2": _num_obj("body FRD", list("xyz")),
    "gyro_bias_deg_h": _num_obj("body FRD", list("xyz")),
    "gyro_bias_sigma_deg_h": _num_obj("body FRD", list("xyz")),
}, required=["timestamp", "source"], description="insproc navigation state (NED, body FRD)")

INNOVATION_SCHEMA = _obj("insproc.Innovation", {
    "timestamp": TIME_SCHEMA,
    "measurement": {"type": "string"},
    "unit": {"type": "string"},
    "components": {"type": "array", "items": {"type": "string"}},
    "innovation": {"type": "array", "items": _NUM_OR_NULL},
    "sigma": {"type": "array", "items": _NUM_OR_NULL},
    "normalized": {"type": "array", "items": _NUM_OR_NULL},
    "nis": _NUM_OR_NULL,
    "nis_lower_95": _NUM,
    "nis_upper_95": _NUM,
    "accepted": {"type": "boolean"},
}, description="measurement minus prediction, its predicted sigma (sqrt diag S) and the NIS")


# --- shared -------------------------------------------------------------------------------

def _compression() -> str:
    """zstd when its module is installed, else lz4, else none (the reader needs the same)."""
    try:
        import zstandard  # noqa: F401
        return "zstd"
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401
        return "lz4"
    except ImportError:
        return ""


class _Messages:
    """Collects the channels (all their messages at once) in the order they are written.

    With a ``pool``, a JSON prototype is rendered on it as soon as it is added (the kernel
    releases the GIL), so the next channel's prototype is built meanwhile; without one, by
    :meth:`channels`."""

    def __init__(self, offset_ns: int = 0, pool: ThreadPoolExecutor | None = None):
        self.pending: list[tuple] = []
        self.offset_ns = offset_ns  #: log clock to Unix time (0: log times as they are)
        self.pool = pool

    def add(self, topic: str, schema: tuple[str, str, bytes], encoding: str, log_ns: np.ndarray,
            payloads) -> None:
        """``payloads``: the messages' bytes and their (N + 1,) offsets, or a textfmt JSON
        prototype of the messages (rendered on the pool, or by :meth:`channels`)."""
        if len(log_ns):
            if isinstance(payloads, dict) and self.pool is not None:
                payloads = self.pool.submit(render_json, payloads)
            self.pending.append((topic, schema, encoding, log_ns, payloads))

    def channels(self) -> list[ChannelMessages]:
        """The channels, in the order they were added."""
        out = []
        for topic, schema, encoding, log_ns, payloads in self.pending:
            if isinstance(payloads, dict):
                payloads = render_json(payloads)
            data, offsets = payloads.result() if isinstance(payloads, Future) else payloads
            out.append(ChannelMessages(topic, encoding, schema, log_ns, data, offsets))
        return out

    @property
    def counts(self) -> dict[str, int]:
        return {p[0]: len(p[3]) for p in self.pending}


def write_solution_mcap(result: RunResult, path: str | Path, flavor: str = "foxglove",
                        reference: Trajectory | None = None, gnss: GnssData | None = None,
                        truth: Trajectory | None = None,
                        timebase: TimeBase | None = None) -> dict[str, int]:
    """Write ``solution.mcap``; return the number of messages per topic.

    ``flavor``: ``"foxglove"`` (JSON) or ``"ros2"`` (CDR). ``reference``: the onboard
    estimator's trajectory (``Log.reference``), written under ``/reference``; ``truth`` (the
    log's truth) under ``/truth``; ``gnss``: the raw fixes, on ``/gnss/fix``. ``timebase``:
    how the log's clock maps to UTC (message stamps and log times in Unix time when it knows).
    """
    if flavor not in ("foxglove", "ros2"):
        raise ValueError(f"mcap flavor must be 'foxglove' or 'ros2', not {flavor!r}")
    timebase = timebase or TimeBase()
    origin = _origin(result)
    sols = [s for s in (result.smoothed, result.forward) if s is not None]
    others = [(p, t) for p, t in (("reference", reference), ("truth", truth))
              if t is not None and len(t)]
    series = [*sols, *result.innovations.values(), *(t for _, t in others),
              *([gnss] if gnss is not None else [])]
    times = [s.time_s for s in series if len(s.time_s)]
    t0 = min((float(t.min()) for t in times), default=0.0)
    t1 = max((float(t.max()) for t in times), default=0.0)
    # a long log is written a window of log time at a time: its messages are never all held
    edges = np.arange(t0, t1, MCAP_WINDOW_S)[1:] if t1 - t0 > MCAP_WINDOW_S else np.zeros(0)
    counts: dict[str, int] = {}
    with open(path, "wb") as fh:
        stream = McapStream(
            fh, profile="ros2" if flavor == "ros2" else "", library=f"insproc {__version__}",
            compression=_compression(), metadata={"insproc": {
                "version": __version__, "flavor": flavor,
                "map_frame": f"{MAP_FRAME} (local ENU)",
                "map_origin_lat_deg": repr(math.degrees(origin[0])),
                "map_origin_lon_deg": repr(math.degrees(origin[1])),
                "map_origin_alt_m": repr(float(origin[2])),
                "log_time": timebase.as_dict()["mcap_log_time"],
                "log_clock": timebase.log_clock,
                "utc_offset_s": repr(timebase.utc_offset_s),
                "utc_offset_source": timebase.source}})
        # the JSON channels rendered two at a time while the next ones are prepared
        with ThreadPoolExecutor(max_workers=2) as pool:
            for lo, hi in zip([-np.inf, *edges], [*edges, np.inf]):
                whole = not len(edges)
                part = (lambda x: x) if whole else (  # noqa: E731
                    lambda x: _rows_between(x, lo, hi))
                msgs = _Messages(timebase.offset_ns, pool)
                _window_messages(msgs, flavor, origin, [part(s) for s in sols],
                                 {k: part(r) for k, r in result.innovations.items()},
                                 [(p, part(t)) for p, t in others],
                                 None if gnss is None else part(gnss))
                stream.add(msgs.channels())
                for topic, n in msgs.counts.items():
                    counts[topic] = counts.get(topic, 0) + n
                del msgs
        stream.finish()
    return counts


#: log time (s) whose messages solution.mcap renders at a time (longer logs go in windows)
MCAP_WINDOW_S = 1800.0


def _rows_between(series, lo: float, hi: float):
    """``series`` (a dataclass of per-row arrays with ``time_s``) cut to ``lo <= time < hi``:
    every array (and dict of arrays) with a row per time stamp is cut, the rest kept."""
    n = len(series.time_s)
    keep = (series.time_s >= lo) & (series.time_s < hi)

    def cut(value):
        if isinstance(value, np.ndarray) and value.ndim and len(value) == n:
            return value[keep]
        if isinstance(value, dict):
            return {k: cut(v) for k, v in value.items()}
        return value

    return dataclasses.replace(series, **{f.name: cut(getattr(series, f.name))
                                          for f in dataclasses.fields(series)})


def _window_messages(msgs, flavor: str, origin, sols, innovations: dict, others, gnss) -> None:
    """The messages of every channel, from solutions, innovation records, other trajectories
    and raw fixes (all of one time window, or whole)."""
    others = [(p, t) for p, t in others if len(t)]
    if flavor == "foxglove":
        for sol in sols:
            if len(sol.time_s):
                _json_solution(msgs, sol, origin)
        for rec in innovations.values():
            _json_innovations(msgs, rec)
        for prefix, traj in others:
            _json_reference(msgs, traj, origin, prefix)
        if gnss is not None and len(gnss):
            _json_gnss(msgs, gnss)
    else:
        sols = [s for s in sols if len(s.time_s)]
        if sols:
            _ros2_tf(msgs, sols, others, origin)
        for sol in sols:
            _ros2_solution(msgs, sol, origin, best=sol is sols[0])
        for prefix, traj in others:
            _ros2_reference(msgs, traj, origin, prefix)
        if gnss is not None and len(gnss):
            _ros2_gnss(msgs, gnss)
        for rec in innovations.values():
            _ros2_innovations(msgs, rec)


def _origin(result: RunResult) -> np.ndarray:
    lla = result.best.lla
    ok = np.all(np.isfinite(lla), axis=1)
    return lla[np.argmax(ok)] if ok.any() else np.zeros(3)


# --- Foxglove JSON ------------------------------------------------------------------------
# Each message type is a prototype object whose per-message values are textfmt Columns, turned
# into all messages' text at once (non-finite numbers as null: JSON has no NaN).

def _json_schema(schema: dict) -> tuple[str, str, bytes]:
    return schema["title"], "jsonschema", json.dumps(schema).encode()


def _stamps(time_s, offset_ns: int = 0) -> tuple[dict, np.ndarray]:
    """The ``timestamp`` prototype of messages at ``time_s`` (log clock, s; ``offset_ns`` to
    Unix time), and their log times in ns."""
    sec, nsec, ns = stamp(time_s, offset_ns)
    return {"sec": Column(sec, INTEGER), "nsec": Column(nsec, INTEGER)}, ns


def _keyed(values: np.ndarray, keys) -> dict:
    """{key: Column} for the columns of ``values`` (N, len(keys))."""
    return dict(zip(keys, columns(values)))


NED_KEYS = ["north", "east", "down"]


def _json_fix(msgs, topic, time_s, lla, cov_ned, frame_id, ctype=3):
    ok = np.all(np.isfinite(lla), axis=1)
    ts, ns = _stamps(time_s[ok], msgs.offset_ns)
    if cov_ned is None:
        cov, ctype = np.zeros((int(ok.sum()), 9)), 0
    else:
        cov = cov_ned_to_enu(cov_ned[ok]).reshape(-1, 9)
        cov[~np.all(np.isfinite(cov), axis=1)] = 0.0
    proto = {"timestamp": ts, "frame_id": frame_id, "latitude": Column(np.degrees(lla[ok, 0])),
             "longitude": Column(np.degrees(lla[ok, 1])), "altitude": Column(lla[ok, 2]),
             "position_covariance": columns(cov), "position_covariance_type": ctype}
    msgs.add(topic, _json_schema(LOCATION_FIX_SCHEMA), "json", ns, proto)


def _json_pose(msgs, prefix, child_frame, time_s, lla, euler, origin):
    ok = np.all(np.isfinite(lla), axis=1) & np.all(np.isfinite(euler), axis=1)
    ts, ns = _stamps(time_s[ok], msgs.offset_ns)
    pos = _keyed(local_enu(lla[ok], origin), "xyz")
    quat = _keyed(quat_xyzw_flu_enu(euler[ok]), "xyzw")
    pose = {"timestamp": ts, "frame_id": MAP_FRAME,
            "pose": {"position": pos, "orientation": quat}}
    msgs.add(f"{prefix}/pose", _json_schema(POSE_IN_FRAME_SCHEMA), "json", ns, pose)
    tf = {"timestamp": ts, "parent_frame_id": MAP_FRAME, "child_frame_id": child_frame,
          "translation": pos, "rotation": quat}
    msgs.add(f"{prefix}/tf", _json_schema(FRAME_TRANSFORM_SCHEMA), "json", ns, tf)


def nav_state_prototype(source: str, time_s, lla=None, vel_ned=None, euler=None, origin=None,
                        sol: NavSolution | None = None,
                        offset_ns: int = 0) -> tuple[dict, np.ndarray]:
    """insproc.NavState messages as a textfmt prototype, and their log times in ns (any part
    may be None)."""
    ts, ns = _stamps(time_s, offset_ns)
    proto: dict = {"timestamp": ts, "source": source}
    if lla is not None:
        proto["latitude_deg"] = Column(np.degrees(lla[:, 0]))
        proto["longitude_deg"] = Column(np.degrees(lla[:, 1]))
        proto["altitude_m"] = Column(lla[:, 2])
        proto["position_ned_m"] = _keyed(lla_to_ned(lla, origin), NED_KEYS)
    if vel_ned is not None:
        proto["velocity_ned_m_s"] = _keyed(vel_ned, NED_KEYS)
        proto["speed_horizontal_m_s"] = Column(np.hypot(vel_ned[:, 0], vel_ned[:, 1]))
    if euler is not None:
        deg = np.degrees(euler)
        deg[:, 2] %= 360.0
        proto["attitude_deg"] = _keyed(deg, ["roll", "pitch", "yaw"])
    if sol is not None:
        sig = np.hstack([sol.pos_sigma_ned, sol.vel_sigma_ned, np.degrees(sol.euler_sigma)])
        proto["sigma"] = _keyed(sig, NAV_STATE_SCHEMA["properties"]["sigma"]["properties"])
        deg_h = math.degrees(1.0) * 3600.0
        proto["accel_bias_m_s2"] = _keyed(sol.accel_bias, "xyz")
        proto["accel_bias_sigma_m_s2"] = _keyed(sol.accel_bias_sigma, "xyz")
        proto["gyro_bias_deg_h"] = _keyed(sol.gyro_bias * deg_h, "xyz")
        proto["gyro_bias_sigma_deg_h"] = _keyed(sol.gyro_bias_sigma * deg_h, "xyz")
    return proto, ns


def _json_state(msgs, topic, proto, ns):
    msgs.add(topic, _json_schema(NAV_STATE_SCHEMA), "json", ns, proto)


def _json_solution(msgs, sol: NavSolution, origin):
    _json_fix(msgs, f"/insproc/{sol.label}/fix", sol.time_s, sol.lla, sol.pos_cov_ned,
              f"{sol.label}_body")
    _json_pose(msgs, f"/insproc/{sol.label}", f"{sol.label}_body", sol.time_s, sol.lla,
               sol.euler, origin)
    proto, ns = nav_state_prototype(f"insproc {sol.label}", sol.time_s, sol.lla, sol.vel_ned,
                                    sol.euler, origin, sol, msgs.offset_ns)
    _json_state(msgs, f"/insproc/{sol.label}/state", proto, ns)


def _json_innovations(msgs, rec: InnovationRecord):
    ts, ns = _stamps(rec.time_s, msgs.offset_ns)
    sigma = np.sqrt(np.maximum(np.einsum("nii->ni", rec.innovation_cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        normalized = rec.innovation / sigma
    lo, hi = (float(x) for x in chi2.ppf([0.025, 0.975], rec.dim))
    proto = {"timestamp": ts, "measurement": rec.name, "unit": rec.unit,
             "components": list(rec.components), "innovation": columns(rec.innovation),
             "sigma": columns(sigma), "normalized": columns(normalized),
             "nis": Column(rec.nis), "nis_lower_95": lo, "nis_upper_95": hi,
             "accepted": Column(np.asarray(rec.accepted, dtype=bool), BOOLEAN)}
    msgs.add(f"/insproc/innovations/{rec.name}", _json_schema(INNOVATION_SCHEMA), "json", ns,
             proto)


def _json_reference(msgs, ref: Trajectory, origin, prefix: str = "reference"):
    """The onboard estimator (``prefix="reference"``) or the log's truth (``"truth"``)."""
    if ref.lla is not None:
        _json_fix(msgs, f"/{prefix}/fix", ref.time_s, ref.lla, None, f"{prefix}_body")
        if ref.euler is not None:
            _json_pose(msgs, f"/{prefix}", f"{prefix}_body", ref.time_s, ref.lla, ref.euler,
                       origin)
    source = f"onboard {ref.name}" if prefix == "reference" else ref.name
    proto, ns = nav_state_prototype(source, ref.time_s, ref.lla, ref.vel_ned,
                                    ref.euler, origin, offset_ns=msgs.offset_ns)
    _json_state(msgs, f"/{prefix}/state", proto, ns)


def _raw_fixes(gnss: GnssData):
    """Times, positions and diagonal NED covariance (or None) of the receiver's 3D fixes."""
    ok = gnss.usable()
    cov = None
    if gnss.pos_sigma_ned is not None and np.all(np.isfinite(gnss.pos_sigma_ned[ok])):
        cov = np.einsum("ni,ij->nij", gnss.pos_sigma_ned[ok] ** 2, np.eye(3))
    return gnss.time_s[ok], gnss.lla[ok], cov


#: foxglove.LocationFix / NavSatFix covariance type of a diagonal covariance
COVARIANCE_DIAGONAL_KNOWN = 2


def _json_gnss(msgs, gnss: GnssData):
    t, lla, cov = _raw_fixes(gnss)
    _json_fix(msgs, "/gnss/fix", t, lla, cov, "gnss", COVARIANCE_DIAGONAL_KNOWN)


# --- ROS 2 CDR ----------------------------------------------------------------------------

_SEP = "=" * 80 + "\n"
_TIME_MSG = "int32 sec\nuint32 nanosec\n"
_HEADER_MSG = "builtin_interfaces/Time stamp\nstring frame_id\n"
NAVSATFIX_MSG = (
    "std_msgs/Header header\nNavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
    "float64 altitude\nfloat64[9] position_covariance\n"
    "uint8 COVARIANCE_TYPE_UNKNOWN=0\nuint8 COVARIANCE_TYPE_APPROXIMATED=1\n"
    "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN=2\nuint8 COVARIANCE_TYPE_KNOWN=3\n"
    "uint8 position_covariance_type\n"
    + _SEP + "MSG: std_msgs/Header\n" + _HEADER_MSG
    + _SEP + "MSG: builtin_interfaces/Time\n" + _TIME_MSG
    + _SEP + "MSG: sensor_msgs/NavSatStatus\n"
    "int8 STATUS_NO_FIX=-1\nint8 STATUS_FIX=0\nint8 STATUS_SBAS_FIX=1\nint8 STATUS_GBAS_FIX=2\n"
    "int8 status\nuint16 SERVICE_GPS=1\nuint16 SERVICE_GLONASS=2\nuint16 SERVICE_COMPASS=4\n"
    "uint16 SERVICE_GALILEO=8\nuint16 service\n")
ODOMETRY_MSG = (
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n"
    + _SEP + "MSG: std_msgs/Header\n" + _HEADER_MSG
    + _SEP + "MSG: builtin_interfaces/Time\n" + _TIME_MSG
    + _SEP + "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n"
    + _SEP + "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
    + _SEP + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    + _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    + _SEP + "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n"
    + _SEP + "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"
    + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n")

#: variance written for quantities we do not estimate (angular rate in Odometry)
UNKNOWN_VARIANCE = 1e6


class CdrLayout:
    """Fixed layout of a CDR message whose strings are the same in every message.

    With constant strings every field sits at the same offset in each message, so all messages
    are filled at once as one numpy structured array. Offsets follow XCDR1 alignment: each
    primitive at a multiple of its size, counted from the end of the 4-byte encapsulation
    header (CDR little-endian: 00 01 00 00).
    """

    def __init__(self):
        self.names: list[str] = ["encapsulation"]
        self.formats: list = [("u1", (4,))]
        self.offsets: list[int] = [0]
        self.constants: dict[str, object] = {"encapsulation": np.array([0, 1, 0, 0])}
        self.pos = 0  # within the CDR body, after the encapsulation header

    def field(self, name: str, dtype: str, count: int = 1) -> None:
        dt = np.dtype(dtype)
        align = dt.itemsize
        self.pos = -(-self.pos // align) * align
        self.names.append(name)
        self.formats.append((dt, (count,)) if count > 1 else dt)
        self.offsets.append(4 + self.pos)
        self.pos += dt.itemsize * count

    def string(self, name: str, text: str) -> None:
        data = text.encode() + b"\0"
        self.field(name + ".length", "<u4")
        self.constants[name + ".length"] = len(data)
        self.names.append(name)
        self.formats.append(("u1", (len(data),)) if len(data) > 1 else "u1")
        self.offsets.append(4 + self.pos)
        self.constants[name] = np.frombuffer(data, dtype=np.uint8)
        self.pos += len(data)

    def array(self, n: int) -> np.ndarray:
        dtype = np.dtype({"names": self.names, "formats": self.formats, "offsets": self.offsets,
                          "itemsize": 4 + self.pos})
        arr = np.zeros(n, dtype=dtype)
        for k, v in self.constants.items():
            arr[k] = v
        return arr

    @staticmethod
    def payloads(arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The messages' bytes (all of them, one after the other) and their (N + 1,) offsets."""
        data = np.ascontiguousarray(arr).reshape(-1).view(np.uint8)
        return data, np.arange(len(arr) + 1, dtype=np.int64) * arr.dtype.itemsize


def _header(layout: CdrLayout, frame_id: str) -> None:
    layout.field("stamp.sec", "<i4")
    layout.field("stamp.nanosec", "<u4")
    layout.string("frame_id", frame_id)


def navsatfix_cdr(time_s, lla, cov_ned, frame_id: str, offset_ns: int = 0, status=0,
                  cov_type: int = 3) -> tuple[tuple, np.ndarray]:
    """sensor_msgs/msg/NavSatFix CDR payloads (bytes, offsets) and log times (ns); ``status``
    (scalar or per fix): NavSatStatus STATUS_FIX (0), SBAS (1) or GBAS (2)."""
    lay = CdrLayout()
    _header(lay, frame_id)
    lay.field("status.status", "<i1")
    lay.field("status.service", "<u2")
    for k in ("latitude", "longitude", "altitude"):
        lay.field(k, "<f8")
    lay.field("position_covariance", "<f8", 9)
    lay.field("position_covariance_type", "<u1")
    arr = lay.array(len(time_s))
    sec, nsec, ns = stamp(time_s, offset_ns)
    arr["stamp.sec"], arr["stamp.nanosec"] = sec, nsec
    arr["status.status"], arr["status.service"] = status, 1  # STATUS_FIX..., SERVICE_GPS
    arr["latitude"], arr["longitude"] = np.degrees(lla[:, 0]), np.degrees(lla[:, 1])
    arr["altitude"] = lla[:, 2]
    if cov_ned is not None:
        arr["position_covariance"] = cov_ned_to_enu(cov_ned).reshape(-1, 9)
        arr["position_covariance_type"] = cov_type
    return CdrLayout.payloads(arr), ns


def odometry_cdr(time_s, lla, vel_ned, euler, origin, pos_cov_ned=None, vel_sigma_ned=None,
                 euler_sigma=None, child_frame_id="base_link",
                 offset_ns: int = 0) -> tuple[tuple, np.ndarray]:
    """nav_msgs/msg/Odometry CDR payloads (bytes, offsets) and log times (ns).

    Pose: position ENU from ``origin`` in ``odom`` (``map -> odom`` is the identity),
    orientation of body FLU in ENU; covariance rows x, y, z, rot x, rot y, rot z with the ENU
    position covariance and, as an
    approximation, the roll, pitch, yaw variances on the rotation diagonal. Twist: velocity in
    the body FLU frame (ROS convention) with its covariance rotated there; angular rate is not
    estimated: zero with variance ``UNKNOWN_VARIANCE``.
    """
    n = len(time_s)
    lay = CdrLayout()
    _header(lay, ODOM_FRAME)
    lay.string("child_frame_id", child_frame_id)
    lay.field("pose.position", "<f8", 3)
    lay.field("pose.orientation", "<f8", 4)
    lay.field("pose.covariance", "<f8", 36)
    lay.field("twist.linear", "<f8", 3)
    lay.field("twist.angular", "<f8", 3)
    lay.field("twist.covariance", "<f8", 36)
    arr = lay.array(n)
    sec, nsec, ns = stamp(time_s, offset_ns)
    arr["stamp.sec"], arr["stamp.nanosec"] = sec, nsec
    arr["pose.position"] = local_enu(lla, origin)
    arr["pose.orientation"] = quat_xyzw_flu_enu(euler)
    pose_cov = np.zeros((n, 6, 6))
    pose_cov[:, :3, :3] = cov_ned_to_enu(pos_cov_ned) if pos_cov_ned is not None else \
        UNKNOWN_VARIANCE * np.eye(3)
    att_var = euler_sigma**2 if euler_sigma is not None else np.full((n, 3), UNKNOWN_VARIANCE)
    pose_cov[:, [3, 4, 5], [3, 4, 5]] = att_var
    arr["pose.covariance"] = pose_cov.reshape(n, 36)
    r_ned_frd = rotation_from_euler(euler).as_matrix()
    to_flu = FRD_TO_FLU @ np.swapaxes(r_ned_frd, 1, 2)  # NED -> FRD -> FLU
    twist_cov = np.zeros((n, 6, 6))
    if vel_ned is not None:
        arr["twist.linear"] = np.einsum("nij,nj->ni", to_flu, vel_ned)
        vvar = vel_sigma_ned**2 if vel_sigma_ned is not None else np.full((n, 3), UNKNOWN_VARIANCE)
        twist_cov[:, :3, :3] = to_flu @ (vvar[:, :, None] * np.eye(3)) @ np.swapaxes(to_flu, 1, 2)
    else:
        twist_cov[:, [0, 1, 2], [0, 1, 2]] = UNKNOWN_VARIANCE
    twist_cov[:, [3, 4, 5], [3, 4, 5]] = UNKNOWN_VARIANCE
    arr["twist.covariance"] = twist_cov.reshape(n, 36)
    return CdrLayout.payloads(arr), ns


def _ros2_add(msgs, topic, schema, text, payloads_ns):
    payloads, ns = payloads_ns
    msgs.add(topic, (schema, "ros2msg", text.encode()), "cdr", ns, payloads)


def _finite_rows(*arrays):
    ok = None
    for a in arrays:
        if a is not None:
            m = np.all(np.isfinite(a.reshape(len(a), -1)), axis=1)
            ok = m if ok is None else ok & m
    return ok


def _ros2_solution(msgs, sol: NavSolution, origin, best: bool):
    ok = _finite_rows(sol.lla, sol.euler)
    t, lla, cov = sol.time_s[ok], sol.lla[ok], sol.pos_cov_ned[ok]
    frame = ROS_BODY_FRAMES["best" if best else sol.label]
    _ros2_add(msgs, f"/insproc/{sol.label}/fix", "sensor_msgs/msg/NavSatFix", NAVSATFIX_MSG,
              navsatfix_cdr(t, lla, cov, frame, msgs.offset_ns))
    _ros2_add(msgs, f"/insproc/{sol.label}/odom", "nav_msgs/msg/Odometry", ODOMETRY_MSG,
              odometry_cdr(t, lla, sol.vel_ned[ok], sol.euler[ok], origin, cov,
                           sol.vel_sigma_ned[ok], sol.euler_sigma[ok], frame, msgs.offset_ns))


def _ros2_reference(msgs, ref: Trajectory, origin, prefix: str = "reference"):
    if ref.lla is None:
        return
    frame = ROS_BODY_FRAMES[prefix]
    # NavSatFix takes a NaN altitude ("quiet NaN if no altitude is available"): a truth with
    # no heights (ArduPilot's SIMSTATE) still overlays the map
    ok = _finite_rows(ref.lla[:, :2])
    _ros2_add(msgs, f"/{prefix}/fix", "sensor_msgs/msg/NavSatFix", NAVSATFIX_MSG,
              navsatfix_cdr(ref.time_s[ok], ref.lla[ok], None, frame, msgs.offset_ns))
    if ref.euler is not None:
        ok = _finite_rows(ref.lla, ref.euler, ref.vel_ned)
        vel = ref.vel_ned[ok] if ref.vel_ned is not None else None
        _ros2_add(msgs, f"/{prefix}/odom", "nav_msgs/msg/Odometry", ODOMETRY_MSG,
                  odometry_cdr(ref.time_s[ok], ref.lla[ok], vel, ref.euler[ok], origin,
                               child_frame_id=frame, offset_ns=msgs.offset_ns))


def _ros2_gnss(msgs, gnss: GnssData):
    t, lla, cov = _raw_fixes(gnss)
    status = 0
    if gnss.fix_type is not None:
        # ours: 3 3D, 4 DGPS, 5/6 RTK -> NavSatStatus FIX, SBAS (differential), GBAS (RTK)
        status = np.clip(gnss.fix_type[gnss.usable()].astype(int) - 3, 0, 2)
    _ros2_add(msgs, "/gnss/fix", "sensor_msgs/msg/NavSatFix", NAVSATFIX_MSG,
              navsatfix_cdr(t, lla, cov, "gnss", msgs.offset_ns, status,
                            COVARIANCE_DIAGONAL_KNOWN))


TFMESSAGE_MSG = (
    "geometry_msgs/TransformStamped[] transforms\n"
    + _SEP + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\n"
    "string child_frame_id\nTransform transform\n"
    + _SEP + "MSG: std_msgs/Header\n" + _HEADER_MSG
    + _SEP + "MSG: builtin_interfaces/Time\n" + _TIME_MSG
    + _SEP + "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    + _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n")
VECTOR3_STAMPED_MSG = (
    "std_msgs/Header header\nVector3 vector\n"
    + _SEP + "MSG: std_msgs/Header\n" + _HEADER_MSG
    + _SEP + "MSG: builtin_interfaces/Time\n" + _TIME_MSG
    + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n")


def tf_message_cdr(time_s, frames: list[tuple[str, str]], translations, rotations,
                   offset_ns: int = 0) -> tuple[tuple, np.ndarray]:
    """tf2_msgs/msg/TFMessage CDR payloads and log times: at each time, one
    TransformStamped per (parent, child) of ``frames``; ``translations[k]`` (N, 3) m and
    ``rotations[k]`` (N, 4) x, y, z, w of the child in the parent frame."""
    lay = CdrLayout()
    lay.field("transforms.length", "<u4")
    lay.constants["transforms.length"] = len(frames)
    for k, (parent, child) in enumerate(frames):
        lay.field(f"{k}.sec", "<i4")
        lay.field(f"{k}.nanosec", "<u4")
        lay.string(f"{k}.frame_id", parent)
        lay.string(f"{k}.child_frame_id", child)
        lay.field(f"{k}.translation", "<f8", 3)
        lay.field(f"{k}.rotation", "<f8", 4)
    arr = lay.array(len(time_s))
    sec, nsec, ns = stamp(time_s, offset_ns)
    for k in range(len(frames)):
        arr[f"{k}.sec"], arr[f"{k}.nanosec"] = sec, nsec
        arr[f"{k}.translation"] = translations[k]
        arr[f"{k}.rotation"] = rotations[k]
    return CdrLayout.payloads(arr), ns


def vector3_stamped_cdr(time_s, vectors, frame_id: str,
                        offset_ns: int = 0) -> tuple[tuple, np.ndarray]:
    """geometry_msgs/msg/Vector3Stamped CDR payloads and log times; ``vectors`` (N, 3)."""
    lay = CdrLayout()
    _header(lay, frame_id)
    lay.field("vector", "<f8", 3)
    arr = lay.array(len(time_s))
    sec, nsec, ns = stamp(time_s, offset_ns)
    arr["stamp.sec"], arr["stamp.nanosec"] = sec, nsec
    arr["vector"] = vectors
    return CdrLayout.payloads(arr), ns


def _concat_payloads(parts):
    """One channel's payloads and log times from several (payloads, ns) parts."""
    datas, offsets, times, base = [], [], [], 0
    for (data, off), ns in parts:
        datas.append(data)
        offsets.append(off[:-1] + base)
        times.append(ns)
        base += len(data)
    offsets.append(np.array([base], dtype=np.int64))
    return (np.concatenate(datas), np.concatenate(offsets)), np.concatenate(times)


def _ros2_tf(msgs, sols, others, origin):
    """``/tf``: at each solution epoch ``map -> odom`` (identity) and ``odom -> base_link``
    (plus ``odom -> base_link_forward`` when the best solution is the smoothed one); at each
    epoch of the onboard estimator / truth their ``odom -> base_link_onboard`` / ``_truth``."""
    parts = []
    best = sols[0]
    ok = _finite_rows(*[a for s in sols for a in (s.lla, s.euler)])
    n = int(ok.sum())
    frames = [(MAP_FRAME, ODOM_FRAME)]
    trans, rots = [np.zeros((n, 3))], [np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))]
    for sol in sols:
        frames.append((ODOM_FRAME, ROS_BODY_FRAMES["best" if sol is best else sol.label]))
        trans.append(local_enu(sol.lla[ok], origin))
        rots.append(quat_xyzw_flu_enu(sol.euler[ok]))
    parts.append(tf_message_cdr(best.time_s[ok], frames, trans, rots, msgs.offset_ns))
    for prefix, traj in others:
        if traj.lla is None or traj.euler is None:
            continue
        ok = _finite_rows(traj.lla, traj.euler)
        parts.append(tf_message_cdr(traj.time_s[ok], [(ODOM_FRAME, ROS_BODY_FRAMES[prefix])],
                                    [local_enu(traj.lla[ok], origin)],
                                    [quat_xyzw_flu_enu(traj.euler[ok])], msgs.offset_ns))
    payloads, ns = _concat_payloads(parts)
    _ros2_add(msgs, "/tf", "tf2_msgs/msg/TFMessage", TFMESSAGE_MSG, (payloads, ns))


def _ros2_innovations(msgs, rec: InnovationRecord):
    """Innovation (components in x, y, z; NaN beyond its dimension) and NIS with its band."""
    if rec.dim > 3:
        return
    vec = np.full((len(rec), 3), np.nan)
    vec[:, :rec.dim] = np.asarray(rec.innovation, float).reshape(len(rec), rec.dim)
    label = f"{rec.name}: {' '.join(rec.components)} [{rec.unit}]"
    _ros2_add(msgs, f"/insproc/innovations/{rec.name}", "geometry_msgs/msg/Vector3Stamped",
              VECTOR3_STAMPED_MSG, vector3_stamped_cdr(rec.time_s, vec, label, msgs.offset_ns))
    lo, hi = chi2.ppf([0.025, 0.975], rec.dim)
    nis = np.column_stack([rec.nis, np.full(len(rec), lo), np.full(len(rec), hi)])
    _ros2_add(msgs, f"/insproc/nis/{rec.name}", "geometry_msgs/msg/Vector3Stamped",
              VECTOR3_STAMPED_MSG,
              vector3_stamped_cdr(rec.time_s, nis, f"{rec.name}: nis lower_95 upper_95",
                                  msgs.offset_ns))
