"""The Python API, the track exports read back with the standard parsers, `diagnose --strict`,
the report's units and headline, one IMU choice for align and solve, and a cheap start-up."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import insproc
from insproc.cli import cli
from insproc.log import Log

from .synthetic import make_reference, make_run

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sample_logs" / "sim-racetrack"
KML = "{http://www.opengis.net/kml/2.2}"
GPX = "{http://www.topografix.com/GPX/1/1}"


def run_cli(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_import_and_help_do_not_load_the_numerical_stack():
    code = ("import sys, insproc; from insproc.cli import cli\n"
            "try:\n    cli(['--help'], prog_name='insproc')\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'scipy', 'numba', 'pandas', 'insproc.api')"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
    assert set(insproc.__all__) >= {"read_log", "align", "solve", "diagnose"}
    assert all(callable(getattr(insproc, n)) for n in ("read_log", "align", "solve", "diagnose"))
    with pytest.raises(AttributeError):
        insproc.no_such_thing  # noqa: B018


@pytest.fixture(scope="module")
def api_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "run"
    log = insproc.read_log(SIM)
    sol = insproc.solve(log, output_dir=out, rate_hz=2.0, export="kml,gpx,geojson,parquet")
    return sol, out


def test_solve_returns_dataframes_and_the_summary(api_run):
    sol, out = api_run
    csv = pd.read_csv(out / "solution.csv")
    assert isinstance(sol.smoothed, pd.DataFrame) and list(sol.smoothed.columns) == list(csv.columns)
    np.testing.assert_allclose(sol.smoothed["lat_deg"], csv["lat_deg"], atol=1e-9)
    np.testing.assert_allclose(sol.forward["yaw_deg"],
                               pd.read_csv(out / "solution_forward.csv")["yaw_deg"], atol=1e-6)
    assert sol.summary == json.loads((out / "summary.json").read_text())
    assert sol.best is sol.smoothed
    # the API's default is the CLI's: the noise model is identified and self-tested
    assert "self_test" in sol.result.stats["noise_model"]
    gp = sol.innovations["gnss_pos"]
    assert {"time_s", "nis", "accepted"} <= set(gp.columns) and len(gp) > 100
    for name in ("track.kml", "track.gpx", "track.geojson", "solution.parquet",
                 "solution_forward.parquet"):
        assert name in sol.summary["files"] and (out / name).is_file()


def test_diagnose_from_the_api_matches_the_folder_and_leads_with_accuracy(api_run):
    sol, out = api_run
    d_mem, d_dir = insproc.diagnose(sol), insproc.diagnose(out)
    assert d_mem["verdict"] == d_dir["verdict"]
    assert d_dir["log"] == "sim-racetrack"
    h = d_dir["headline"]
    assert h["against"] == "truth" and 0 < h["horizontal_rms_m"] < 5
    ranks = [{"fail": 2, "warn": 1, "pass": 0}[c["verdict"]] for c in d_dir["checks"]]
    assert ranks == sorted(ranks, reverse=True), "failures first"
    assert all(c["unit"] for c in d_dir["checks"]), [c["name"] for c in d_dir["checks"]
                                                      if not c["unit"]]
    text = run_cli("diagnose", out).output
    first = text.splitlines()
    assert first[0].startswith("insproc diagnose: sim-racetrack")
    assert first[1].startswith("accuracy vs truth") and " m" in first[1]


def test_exports_parse_with_standard_readers(api_run):
    sol, out = api_run
    best = sol.smoothed
    root = ET.parse(out / "track.kml").getroot()
    marks = root.findall(f".//{KML}Placemark")
    assert len(marks) == 2
    coords = np.array([[float(v) for v in line.split(",")] for line in
                       marks[0].find(f".//{KML}coordinates").text.split()])
    np.testing.assert_allclose(coords[:, 0], best["lon_deg"], atol=1e-9)
    np.testing.assert_allclose(coords[:, 2], best["alt_m"], atol=1e-3)
    gpx = ET.parse(out / "track.gpx").getroot()
    pts = gpx.findall(f".//{GPX}trkpt")
    assert len(pts) == len(best)
    np.testing.assert_allclose([float(p.get("lat")) for p in pts], best["lat_deg"], atol=1e-9)
    np.testing.assert_allclose([float(p.find(f"{GPX}ele").text) for p in pts], best["alt_m"],
                               atol=1e-3)
    assert pts[0].find(f"{GPX}time") is None  # a simulated log has no UTC
    gj = json.loads((out / "track.geojson").read_text())
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == 2
    line = np.array(gj["features"][0]["geometry"]["coordinates"])
    assert gj["features"][0]["geometry"]["type"] == "LineString"
    np.testing.assert_allclose(line[:, 1], best["lat_deg"], atol=1e-9)
    pq = pd.read_parquet(out / "solution.parquet")
    pd.testing.assert_frame_equal(pq, pd.read_csv(out / "solution.csv"), check_exact=False,
                                  rtol=1e-8)


def test_exports_carry_utc_when_the_log_knows_it(tmp_path):
    result = make_run(duration=10.0)
    log = Log(source="flight.bin", format="test", utc_offset_s=1_500_000_000.0,
              utc_offset_source="test")
    from insproc.writers.run import write_run

    write_run(result, log, tmp_path / "r", export=["gpx", "kml", "parquet"])
    pts = ET.parse(tmp_path / "r" / "track.gpx").getroot().findall(f".//{GPX}trkpt")
    times = pd.to_datetime([p.find(f"{GPX}time").text for p in pts], utc=True)
    want = pd.to_datetime((result.smoothed.time_s + 1.5e9) * 1e9, utc=True)
    assert np.all(np.abs((times - want).total_seconds()) < 1e-3)
    span = ET.parse(tmp_path / "r" / "track.kml").getroot().find(f".//{KML}TimeSpan")
    assert span.find(f"{KML}begin").text.startswith("2017-07-14T02:40:00")
    pq = pd.read_parquet(tmp_path / "r" / "solution.parquet")
    assert str(pq["utc"].dt.tz) == "UTC"
    # `insproc export` on the folder writes the same track (from the CSV: last digit may differ)
    res = run_cli("export", tmp_path / "r", "--format", "gpx,geojson")
    assert res.exit_code == 0 and "track.geojson" in res.output
    again = ET.parse(tmp_path / "r" / "track.gpx").getroot().findall(f".//{GPX}trkpt")
    assert [p.find(f"{GPX}time").text for p in again] == [p.find(f"{GPX}time").text for p in pts]
    np.testing.assert_allclose([float(p.get("lon")) for p in again],
                               [float(p.get("lon")) for p in pts], atol=2e-9)
    bad = CliRunner().invoke(cli, ["export", str(tmp_path / "r"), "--format", "shp"])
    assert bad.exit_code == 2 and "shp" in bad.output and "kml" in bad.output


def test_diagnose_strict_exit_status(tmp_path):
    from insproc.writers.run import write_run

    bad = make_run(duration=60.0, s_scale=0.1)  # the filter claims 10x too small a sigma
    write_run(bad, Log(source="x", format="test"), tmp_path / "bad")
    good = make_run(duration=60.0)
    write_run(good, Log(source="x", format="test", reference=make_reference(good)),
              tmp_path / "good")
    d_bad, d_good = insproc.diagnose(tmp_path / "bad"), insproc.diagnose(tmp_path / "good")
    assert d_bad["verdict"] == "fail" and d_good["verdict"] != "fail"
    assert run_cli("diagnose", tmp_path / "bad").exit_code == 0
    strict = CliRunner().invoke(cli, ["diagnose", str(tmp_path / "bad"), "--strict"])
    assert strict.exit_code == 1 and "failed" in strict.output
    assert CliRunner().invoke(cli, ["diagnose", str(tmp_path / "good"), "--strict"]).exit_code == 0
    h = d_good["headline"]
    assert h["against"] == "reference"
    assert h["horizontal_rms_m"] == d_good["reference"]["horizontal_m"]["rms"] > 0
    assert f"horizontal RMS {h['horizontal_rms_m']} m" in h["text"]
    # with a truth too, the headline is against the truth
    truth = make_reference(good, offset_ned=(0.0, 0.0, 0.0))
    write_run(good, Log(source="x", format="test", reference=make_reference(good), truth=truth),
              tmp_path / "both")
    d_both = insproc.diagnose(tmp_path / "both")
    assert d_both["headline"]["against"] == "truth"
    assert d_both["headline"]["horizontal_rms_m"] == d_both["truth"]["horizontal_m"]["rms"]


def test_align_and_solve_share_the_imu_choice(tmp_path):
    from insproc import sim
    from insproc.api import alignment_json, imu_named
    from insproc.config import preset_imu
    from insproc.errors import InsprocError

    log = sim.simulate(sim.racetrack(90.0), preset_imu("consumer"), imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=3)
    good = dataclasses.replace(log.imu, name="imu1")
    # imu0 vibrates: specific-force noise far above the preset's, so GNSS updates get gated
    rng = np.random.default_rng(0)
    dt = log.imu.sample_intervals()[:, None]
    bad = dataclasses.replace(log.imu, name="imu0",
                              accel=log.imu.accel + 3.0 * dt * rng.standard_normal((len(dt), 3)))
    log = dataclasses.replace(log, imu=bad, other_imus=[good])
    al = insproc.align(log)
    d = alignment_json(al)
    assert d["imu"] == "imu1" and d["imu_choice"]["chosen"] == "imu1", d.get("imu_choice")
    # solve with that alignment uses the IMU it names, not the log's primary one
    sol = insproc.solve(log, alignment=d, rate_hz=1.0, smooth=False)
    assert sol.log.imu.name == "imu1"
    with pytest.raises(InsprocError, match="no IMU named 'imu7'"):
        imu_named(log, "imu7")


def test_solve_align_file_naming_a_missing_imu_is_one_line(tmp_path):
    al_path = tmp_path / "al.json"
    res = run_cli("align", SIM, "-o", al_path)
    assert res.exit_code == 0
    d = json.loads(al_path.read_text())
    assert d["imu"] == "imu"
    d["imu"] = "IMU3"
    al_path.write_text(json.dumps(d))
    res = CliRunner().invoke(cli, ["solve", str(SIM), "-o", str(tmp_path / "o"), "--align",
                                   str(al_path), "-q"])
    assert res.exit_code == 2 and "no IMU named 'IMU3'" in res.output
    assert "Traceback" not in res.output


def test_solve_says_what_it_does_and_uses_the_aligned_imu(tmp_path):
    al_path = tmp_path / "al.json"
    assert run_cli("align", SIM, "-o", al_path).exit_code == 0
    res = run_cli("solve", SIM, "-o", tmp_path / "o", "--align", al_path, "--no-smooth",
                  "--rate", 1)
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert f"using IMU imu, the one {al_path} was aligned on" in lines
    assert any(line.startswith("read ") and "IMU samples at 200 Hz" in line for line in lines)
    assert "forward filter (the smoother follows)" in lines


def test_first_run_message_only_on_a_cold_cache(tmp_path):
    from insproc.startup import COLD_COMPILE_ESTIMATE, announce_compilation, stamp_path

    said = []
    assert announce_compilation(said.append, tmp_path)
    assert COLD_COMPILE_ESTIMATE in said[0] and str(tmp_path) in said[0]
    # a kernel or two compiled (the reader's) is not a warm cache: the warm-up's stamp is
    (tmp_path / "nav_x").mkdir()
    (tmp_path / "nav_x" / "strapdown.f-1.py311.nbi").write_bytes(b"")
    said.clear()
    assert announce_compilation(said.append, tmp_path) and said
    stamp_path(tmp_path).write_text("60.0\n")
    said.clear()
    assert not announce_compilation(said.append, tmp_path) and not said
