"""Checks of a solve output folder with the readers and schemas its users' tools rely on:
issue 13's "done means" (shared by the tests and ``benchmarks/check_outputs.py``).

* MCAP: opens with the mcap reader; log times are Unix time (the log's real date) when the
  summary says the log knows UTC; the ROS 2 flavour decodes with mcap-ros2-support and its
  ``/tf`` is a tree ``map -> odom -> base_link`` (REP 105), each child with one parent;
* KML: valid against the OGC KML 2.2 schema (the copy fastkml ships), coordinates in range;
* GPX: parses with gpxpy, coordinates in range, point times strictly increasing;
* CSV: ``solution.csv`` (and reference/truth) load with one plain ``pd.read_csv`` into
  numeric columns.

Each check returns a short text: ``"ok ..."`` or the problem (never raises on bad output).
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np


def _summary_utc(run: Path) -> str | None:
    """The run's UTC start (summary.json ``time`` block), None when the log has no UTC."""
    summary = json.loads((run / "summary.json").read_text())
    time_block = summary.get("time") or {}
    if time_block.get("utc_offset_s") is None:
        return None
    return time_block.get("start_utc") or "?"


def _day(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns * 1e-9, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S")


def check_mcap_time(run: Path) -> str:
    """First and last MCAP log time; a failure when the log knows UTC and they are not Unix."""
    from mcap.reader import make_reader

    with open(run / "solution.mcap", "rb") as f:
        stats = make_reader(f).get_summary().statistics
    t0, t1 = stats.message_start_time, stats.message_end_time
    knows_utc = _summary_utc(run) is not None
    if knows_utc and t0 < 946_684_800 * 10**9:  # before 2000-01-01: seconds since boot
        return f"FAIL: log knows UTC but MCAP log_time starts at {t0 * 1e-9:.1f} s"
    if knows_utc:
        return f"ok {_day(t0)} UTC"
    return f"ok log clock ({t0 * 1e-9:.1f}-{t1 * 1e-9:.1f} s, no UTC in the log)"


def check_ros2_tf(run: Path) -> str:
    """Decode the ROS 2 flavour with mcap-ros2-support; the /tf tree."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    parents: dict[str, str] = {}
    count = 0
    with open(run / "solution.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/tf"]):
            for tr in msg.transforms:
                count += 1
                child, parent = tr.child_frame_id, tr.header.frame_id
                if parents.setdefault(child, parent) != parent:
                    return f"FAIL: {child} has two parents ({parents[child]}, {parent})"
                q = tr.transform.rotation
                if abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) > 1e-6:
                    return f"FAIL: {child} rotation is not a unit quaternion"
    if parents.get("odom") != "map" or parents.get("base_link") != "odom":
        return f"FAIL: no map -> odom -> base_link chain in /tf ({parents})"
    for child in parents:  # every frame reaches map
        seen, frame = set(), child
        while frame in parents:
            if frame in seen:
                return f"FAIL: /tf has a loop at {frame}"
            seen.add(frame)
            frame = parents[frame]
        if frame != "map":
            return f"FAIL: {child} does not reach map"
    return f"ok {count} transforms, frames {', '.join(sorted(parents))}"


def _in_range(lat: np.ndarray, lon: np.ndarray) -> bool:
    return bool(len(lat) and np.all(np.abs(lat) <= 90) and np.all(np.abs(lon) <= 180))


def check_kml(run: Path) -> str:
    """track.kml against the OGC KML 2.2 XML schema (fastkml's copy), and its coordinates."""
    import fastkml
    from lxml import etree

    schema_file = Path(fastkml.__file__).parent / "schema" / "ogckml22.xsd"
    schema = etree.XMLSchema(etree.parse(str(schema_file)))
    doc = etree.parse(str(run / "track.kml"))
    if not schema.validate(doc):
        return f"FAIL: KML schema: {schema.error_log.last_error}"
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    lines = doc.findall(".//k:coordinates", ns)
    if not lines:
        return "FAIL: no coordinates"
    pts = np.array([[float(v) for v in p.split(",")] for p in lines[0].text.split()])
    if not _in_range(pts[:, 1], pts[:, 0]):
        return "FAIL: coordinates out of range"
    return f"ok valid KML 2.2, {len(lines)} tracks, {len(pts)} points"


def check_gpx(run: Path) -> str:
    """track.gpx parsed by gpxpy: points, range, time order."""
    import gpxpy

    with open(run / "track.gpx") as fh:
        gpx = gpxpy.parse(fh)
    pts = [p for t in gpx.tracks for s in t.segments for p in s.points]
    if not pts:
        return "FAIL: no track points"
    lat = np.array([p.latitude for p in pts])
    lon = np.array([p.longitude for p in pts])
    if not _in_range(lat, lon):
        return "FAIL: coordinates out of range"
    times = [p.time for p in pts]
    if any(t is None for t in times):
        if _summary_utc(run) is not None:
            return "FAIL: the log knows UTC but GPX points have no time"
        return f"ok {len(pts)} points (no times: no UTC in the log)"
    if any(b <= a for a, b in zip(times, times[1:])):
        return "FAIL: GPX point times not strictly increasing"
    return f"ok {len(pts)} points, {times[0]:%Y-%m-%d %H:%M:%S}..{times[-1]:%H:%M:%S}"


def check_pandas(run: Path) -> str:
    """solution.csv and the reference/truth CSVs with one plain ``pd.read_csv`` each."""
    import pandas as pd

    names = []
    for name in ("solution.csv", "solution_forward.csv", "reference.csv", "truth.csv"):
        path = run / name
        if not path.exists():
            continue
        df = pd.read_csv(path)
        numeric = df.select_dtypes("number")
        if len(df) == 0 or "time_s" not in df or numeric.shape[1] < 4:
            return f"FAIL: {name} loads as {df.shape[1]} columns ({list(df.columns)[:3]})"
        names.append(f"{name.removesuffix('.csv')} {df.shape[0]}x{df.shape[1]}")
    return "ok " + ", ".join(names)


CHECKS = {"mcap_time": check_mcap_time, "kml": check_kml, "gpx": check_gpx,
          "pandas": check_pandas}


def check_run(run: str | Path, ros2_run: str | Path | None = None) -> dict[str, str]:
    """Every check on the folder ``run`` (Foxglove flavour, with kml,gpx exports) and, when
    given, the ROS 2 /tf check on ``ros2_run``."""
    run = Path(run)
    out = {}
    for name, check in CHECKS.items():
        try:
            out[name] = check(run)
        except Exception as exc:  # a file a user's tool cannot read is a failed check
            out[name] = f"FAIL: {type(exc).__name__}: {exc}"
    if ros2_run is not None:
        try:
            out["ros2_tf"] = check_ros2_tf(Path(ros2_run))
            out["ros2_time"] = check_mcap_time(Path(ros2_run))
        except Exception as exc:
            out["ros2_tf"] = f"FAIL: {type(exc).__name__}: {exc}"
    return out
