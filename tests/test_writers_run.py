"""write_run / load_run: the solve output folder round-trips what diagnose needs."""

import hashlib
import json

import numpy as np
import pytest

from insproc.errors import InsprocError
from insproc.log import Log
from insproc.writers.run import load_reference, load_run, write_run

from .synthetic import make_reference, make_run


def test_write_run_files_summary_and_round_trip(tmp_path):
    result = make_run(duration=30.0, outliers=np.array([10, 20]))
    ref = make_reference(result)
    src = tmp_path / "flight.bin"
    src.write_bytes(b"not really a log")
    log = Log(source=str(src), format="dataflash", reference=ref, warnings=["clock jump"])
    out = tmp_path / "run"
    files = write_run(result, log, out, config_dict={"preset": "consumer"})
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in files)
    assert {p.name for p in files} == {"solution.csv", "solution_forward.csv", "innovations.npz",
                                       "reference.csv", "solution.mcap", "summary.json"}
    s = json.loads((out / "summary.json").read_text())
    assert s["input"]["sha256"] == hashlib.sha256(b"not really a log").hexdigest()
    assert s["configuration"] == {"preset": "consumer"}
    assert s["alignment"]["method"] == "static"
    assert s["updates"]["gnss_pos"] == {"attempted": 148, "used": 146, "rejected": 2, "dim": 3,
                                        "unit": "m", "components": ["n", "e", "d"]}
    assert s["stats"]["wall_time_s"] == 1.25
    assert s["log"]["warnings"] == ["clock jump"]
    np.testing.assert_allclose(s["final_sigmas"]["smoothed"]["position_ned_m"],
                               result.smoothed.pos_sigma_ned[-1])
    assert s["mcap"]["messages"]["/insproc/smoothed/fix"] == len(result.smoothed)

    back = load_run(out)
    assert back.smoothed is not None and back.smoothed.label == "smoothed"
    np.testing.assert_allclose(back.forward.lla[:, :2], result.forward.lla[:, :2], atol=1e-9)
    np.testing.assert_allclose(back.smoothed.pos_sigma_ned, result.smoothed.pos_sigma_ned,
                               rtol=1e-8)
    for name, rec in result.innovations.items():
        b = back.innovations[name]
        assert b.components == rec.components and b.unit == rec.unit
        np.testing.assert_array_equal(b.innovation_cov, rec.innovation_cov)
        np.testing.assert_array_equal(b.accepted, rec.accepted)
    assert back.alignment == result.alignment
    r = load_reference(out)
    assert r.name == "EKF3"
    np.testing.assert_allclose(r.lla[:, :2], ref.lla[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (r.euler[:, 2] - ref.euler[:, 2]))), 0,
                               atol=1e-9)
    assert load_reference(out, "truth") is None


def test_forward_only_run(tmp_path):
    result = make_run(duration=10.0)
    result.smoothed = None
    write_run(result, None, tmp_path / "run")
    assert not (tmp_path / "run" / "solution_forward.csv").exists()
    back = load_run(tmp_path / "run")
    assert back.smoothed is None and back.forward.label == "forward"


def test_load_run_errors(tmp_path):
    with pytest.raises(InsprocError, match="summary.json"):
        load_run(tmp_path)
    (tmp_path / "summary.json").write_text("{broken")
    with pytest.raises(InsprocError, match="not valid JSON"):
        load_run(tmp_path)
