"""solution.mcap and the CSV files as other tools read them: the official Foxglove JSON schemas
(vendored, tests/data/foxglove_schemas/), the ROS 2 decoder of mcap-ros2-support, plain
pandas; UTC derived from the logs' own clocks."""

from __future__ import annotations

import copy
import datetime as dt
import json
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from insproc.log import GnssData, Log
from insproc.readers import read_log
from insproc.readers.gps_time import GPS_EPOCH
from insproc.writers.run import write_run

from .synthetic import make_reference, make_run

DATA = Path(__file__).parent / "data"
SCHEMAS = DATA / "foxglove_schemas"
UTC_OFFSET = 1_600_000_000.25  # 2020-09-13T12:26:40.25Z at log time 0


def _strict(schema: dict) -> dict:
    """The official schema with every property it lists required and no others allowed (the
    official files list properties only; Foxglove's panels need them all)."""
    s = copy.deepcopy(schema)

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "object" and "properties" in node:
                node["required"] = list(node["properties"])
                node["additionalProperties"] = False
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(s)
    return s


OFFICIAL = {f"foxglove.{p.stem}": _strict(json.loads(p.read_text()))
            for p in SCHEMAS.glob("*.json")}
VALIDATORS = {name: jsonschema.validators.validator_for(s)(s) for name, s in OFFICIAL.items()}


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    result = make_run(duration=20.0)
    ref = make_reference(result)
    truth = make_reference(result, offset_ned=(0.0, 0.0, 0.0))
    truth.name = "simulation truth"
    t = result.best.time_s[::2]
    gnss = GnssData(time_s=t, lla=result.best.lla[::2] + [1e-7, 0, 0.3],
                    pos_sigma_ned=np.tile([1.0, 1.2, 2.5], (len(t), 1)),
                    fix_type=np.where(np.arange(len(t)) % 10 == 0, 2.0, 3.0))
    log = Log(source="x.bin", format="test", reference=ref, truth=truth, gnss=gnss,
              utc_offset_s=UTC_OFFSET, utc_offset_source="test")
    base = tmp_path_factory.mktemp("outputs")
    for flavor in ("foxglove", "ros2"):
        write_run(result, log, base / flavor, mcap_flavor=flavor)
    return result, log, base


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=True)]


def test_official_schema_check_can_fail():
    schema = OFFICIAL["foxglove.LocationFix"]
    good = {"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "f", "latitude": 1.0,
            "longitude": 2.0, "altitude": 3.0, "position_covariance": [0.0] * 9,
            "position_covariance_type": 2}
    jsonschema.validate(good, schema)
    for bad in ({**good, "position_covariance": [0.0] * 8}, {**good, "position_covariance_type": 5},
                {k: v for k, v in good.items() if k != "altitude"},
                {**good, "timestamp": {"sec": 1, "nsec": 10**9}}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)


def test_foxglove_messages_validate_against_official_schemas(outputs):
    result, log, base = outputs
    msgs = _messages(base / "foxglove" / "solution.mcap")
    seen = {}
    for schema, channel, message in msgs:
        if schema.name in OFFICIAL:
            VALIDATORS[schema.name].validate(json.loads(message.data))
            seen[schema.name] = seen.get(schema.name, 0) + 1
    assert set(seen) == set(OFFICIAL)
    topics = {}
    for _, c, m in msgs:
        topics.setdefault(c.topic, []).append(json.loads(m.data))
    # the raw fixes (3D ones only) and the truth on their own LocationFix channels
    assert len(topics["/gnss/fix"]) == int(log.gnss.usable().sum())
    assert {m["position_covariance_type"] for m in topics["/gnss/fix"]} == {2}
    np.testing.assert_allclose([m["position_covariance"][0] for m in topics["/gnss/fix"]], 1.2**2)
    assert len(topics["/truth/fix"]) == len(log.truth)
    np.testing.assert_allclose([m["latitude"] for m in topics["/truth/fix"]],
                               np.degrees(log.truth.lla[:, 0]))
    assert topics["/truth/tf"][0]["child_frame_id"] == "truth_body"


def test_mcap_log_time_and_stamps_are_unix_time(outputs):
    result, log, base = outputs
    df = pd.read_csv(base / "foxglove" / "solution.csv")
    fixes = [(m.log_time, json.loads(m.data)["timestamp"])
             for _, c, m in _messages(base / "foxglove" / "solution.mcap")
             if c.topic == "/insproc/smoothed/fix"]
    want = np.round((df["time_s"].to_numpy() + UTC_OFFSET) * 1e6).astype(np.int64) * 1000
    assert [f[0] for f in fixes] == list(want)
    assert [f[1]["sec"] * 10**9 + f[1]["nsec"] for f in fixes] == list(want)
    # Foxglove shows the real date
    first = dt.datetime.fromtimestamp(fixes[0][0] * 1e-9, dt.timezone.utc)
    assert first.isoformat().startswith("2020-09-13T12:26:40.25")
    summary = json.loads((base / "foxglove" / "summary.json").read_text())
    assert summary["time"]["utc_offset_s"] == UTC_OFFSET
    assert summary["time"]["start_utc"].startswith("2020-09-13T12:26:40.25")
    assert summary["time"]["gps_minus_utc_s"] == 18


def test_csv_files_load_with_plain_read_csv_and_carry_utc(outputs):
    result, log, base = outputs
    for name in ("solution.csv", "solution_forward.csv", "reference.csv", "truth.csv"):
        df = pd.read_csv(base / "foxglove" / name)
        assert df.columns[0] == "time_s" and df["time_s"].dtype == float, name
        utc = pd.to_datetime(df["utc"], utc=True)
        unix = (utc - pd.Timestamp("1970-01-01", tz="UTC")) / pd.Timedelta(seconds=1)
        np.testing.assert_allclose(unix, df["time_s"] + UTC_OFFSET, atol=1e-6)
        # GPS time runs 18 s ahead of UTC since 2017
        np.testing.assert_allclose(df["gps_time_s"], unix - GPS_EPOCH.timestamp() + 18, atol=1e-5)
    ref = pd.read_csv(base / "foxglove" / "reference.csv")
    np.testing.assert_allclose(ref["lat_deg"], np.degrees(log.reference.lla[:, 0]), atol=1e-9)


def test_csv_without_utc_has_no_utc_columns(tmp_path):
    result = make_run(duration=5.0)
    write_run(result, Log(source="x", format="test"), tmp_path / "run")
    df = pd.read_csv(tmp_path / "run" / "solution.csv")
    assert "utc" not in df.columns and "gps_time_s" not in df.columns
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["time"]["utc_offset_s"] is None
    assert "not UTC" in summary["time"]["mcap_log_time"]


# --- ROS 2, decoded by mcap-ros2-support ------------------------------------------------------

def _ros(path):
    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


def test_ros2_tf_tree_is_rep105_and_frames_are_distinct(outputs):
    result, log, base = outputs
    topics = _ros(base / "ros2" / "solution.mcap")
    parents = {}
    smoothed_at = {}
    for m in topics["/tf"]:
        for tr in m.transforms:
            child, parent = tr.child_frame_id, tr.header.frame_id
            assert parents.setdefault(child, parent) == parent, f"{child} has two parents"
            if child == "base_link":
                t = tr.header.stamp.sec + 1e-9 * tr.header.stamp.nanosec
                smoothed_at[round(t, 3)] = tr.transform
    assert parents == {"odom": "map", "base_link": "odom", "base_link_forward": "odom",
                       "base_link_onboard": "odom", "base_link_truth": "odom"}
    # base_link is the smoothed solution, at each epoch, in the local ENU frame
    sol = result.smoothed
    t_unix = np.round(sol.time_s + UTC_OFFSET, 3)
    assert sorted(smoothed_at) == sorted(t_unix)
    from insproc.nav.earth import lla_to_ned
    ned = lla_to_ned(sol.lla, sol.lla[0])
    last = smoothed_at[t_unix[-1]]
    np.testing.assert_allclose([last.translation.x, last.translation.y, last.translation.z],
                               [ned[-1, 1], ned[-1, 0], -ned[-1, 2]], atol=1e-6)
    odo = {m.child_frame_id for k in ("/insproc/smoothed/odom", "/insproc/forward/odom")
           for m in topics[k]}
    assert odo == {"base_link", "base_link_forward"}
    assert {m.header.frame_id for m in topics["/insproc/smoothed/odom"]} == {"odom"}


def test_ros2_raw_fixes_innovations_reference_truth(outputs):
    result, log, base = outputs
    topics = _ros(base / "ros2" / "solution.mcap")
    fixes = topics["/gnss/fix"]
    ok = log.gnss.usable()
    assert len(fixes) == int(ok.sum())
    assert {m.status.status for m in fixes} == {0}
    np.testing.assert_allclose([m.altitude for m in fixes], log.gnss.lla[ok, 2])
    assert {m.position_covariance_type for m in fixes} == {2}
    for name, rec in result.innovations.items():
        inn = topics[f"/insproc/innovations/{name}"]
        assert len(inn) == len(rec)
        v = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in inn])
        np.testing.assert_allclose(v[:, :rec.dim], rec.innovation.reshape(len(rec), -1))
        assert np.all(np.isnan(v[:, rec.dim:]))
        nis = np.array([m.vector.x for m in topics[f"/insproc/nis/{name}"]])
        np.testing.assert_allclose(nis, rec.nis)
    assert len(topics["/reference/odom"]) == len(log.reference)
    assert len(topics["/truth/fix"]) == len(log.truth)


# --- the clock each reader finds ----------------------------------------------------------------

@pytest.mark.parametrize("name, date, source", [
    ("vtol-cubeorange-short.ulg", "2021-04-21T06:30", "time_utc_usec"),
    ("copter-3.3-log171.bin", "2015-11-21T23:43", "GPS week"),
    ("husky-ros2-imu-navsatfix.zstd.mcap", "2015-05-21T19:11", "Unix time"),
])
def test_readers_tie_the_log_clock_to_utc(name, date, source):
    log = read_log(DATA / name)
    assert log.utc_offset_s is not None and source in log.utc_offset_source
    t0 = log.time_span()[0]
    start = dt.datetime.fromtimestamp(t0 + log.utc_offset_s, dt.timezone.utc)
    assert start.isoformat().startswith(date)
    # the magnetic model's date is the flight's, not today
    from insproc.estimation.align import log_date
    warnings = []
    assert log_date(log, warnings).isoformat().startswith(date[:10]) and not warnings


def test_log_without_utc_keeps_its_clock():
    log = read_log(DATA / "px4-ecl-iris-gps.csv")
    assert log.utc_offset_s is None


@pytest.mark.parametrize("flavor", ["ros2", "foxglove"])
def test_real_ulog_solve_plays_at_its_real_date(tmp_path, flavor):
    from click.testing import CliRunner

    from insproc.cli import cli

    out = tmp_path / "o"
    res = CliRunner().invoke(cli, ["solve", str(DATA / "vtol-cubeorange-short.ulg"), "-o",
                                   str(out), "--mcap-flavor", flavor, "-q"])
    assert res.exit_code == 0, res.output
    if flavor == "ros2":
        topics = _ros(out / "solution.mcap")
        stamps = [m.transforms[0].header.stamp.sec for m in topics["/tf"]]
        children = {tr.child_frame_id for m in topics["/tf"] for tr in m.transforms}
        # (this log's onboard estimator logged no position: no base_link_onboard)
        assert children == {"odom", "base_link", "base_link_forward"}
        assert len(topics["/gnss/fix"]) > 10
    else:
        msgs = _messages(out / "solution.mcap")
        for schema, _, message in msgs:
            if schema.name in VALIDATORS:
                VALIDATORS[schema.name].validate(json.loads(message.data))
        stamps = [json.loads(m.data)["timestamp"]["sec"] for _, c, m in msgs
                  if c.topic == "/gnss/fix"]
        assert len(stamps) > 10
    day = dt.datetime.fromtimestamp(min(stamps), dt.timezone.utc).date()
    assert day == dt.date(2021, 4, 21)
    assert pd.read_csv(out / "solution.csv")["utc"].str.startswith("2021-04-21T06:3").all()


def test_info_shows_the_clock_and_utc():
    from click.testing import CliRunner

    from insproc.cli import cli

    res = CliRunner().invoke(cli, ["info", str(DATA / "husky-ros2-imu-navsatfix.zstd.mcap")])
    assert res.exit_code == 0
    line = next(ln for ln in res.output.splitlines() if ln.startswith("clock: "))
    assert "Unix time" in line and "UTC start 2015-05-21T19:11" in line
    res = CliRunner().invoke(cli, ["info", str(DATA / "px4-ecl-iris-gps.csv")])
    assert "no UTC in this log" in res.output
