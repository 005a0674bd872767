"""Outage drift report of `solve --gnss-outage`: windows, and errors against truth and against
the withheld fixes."""

import dataclasses

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.diagnostics import diagnose
from insproc.errors import InsprocError
from insproc.outage_drift import expand_outages, format_outage_drift
from insproc.pipeline import SolveOptions, solve


def test_expand_outages_repeats_until_the_end():
    assert expand_outages([(100, 60, 180)], 0, 500) == [(100, 60), (280, 60), (460, 60)]
    assert expand_outages([(50, 10), (20, 5)], 0, 100) == [(20, 5), (50, 10)]
    with pytest.raises(InsprocError):
        expand_outages([(10, 60, 30)], 0, 100)
    with pytest.raises(InsprocError):
        expand_outages([(10, 0)], 0, 100)


@pytest.fixture(scope="module")
def drive():
    return sim.simulate(sim.racetrack(200.0, wait_s=20.0), IMU_PRESETS["industrial"],
                        imu_rate_hz=100.0, gnss_rate_hz=5.0, seed=5,
                        gnss=sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0),
                                           vel_sigma_m_s=(0.05, 0.05, 0.1)))


def _run(log, outages):
    cfg = load_config(None, "industrial")
    return solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(2.0),
                                        gnss_outages=outages))


def test_drift_against_truth_and_against_the_withheld_fixes_agree(drive):
    result = _run(drive, [(60.0, 30.0, 80.0)])
    with_truth = result.stats["outage_drift"]
    (check,) = [c for c in diagnose(result)["checks"] if c["name"] == "simulated outage drift"]
    assert check["verdict"] == "pass" and 0 < check["value"] < 3
    assert [(r["start_s"], r["duration_s"]) for r in with_truth] == [(60, 30), (140, 30)]
    for r in with_truth:
        assert r["reference"] == "truth" and r["samples"] > 100
        fwd, smo = r["forward"], r["smoothed"]
        # dead reckoning drifts; the smoother closes the gap from both ends
        assert fwd["horizontal_max_m"] > 3 * smo["horizontal_max_m"]
        assert fwd["horizontal_end_m"] >= fwd["horizontal_start_m"]
        # the forward sigma at the end of the outage covers its error there
        assert fwd["horizontal_end_m"] < 3 * fwd["sigma_h_end_m"]
    no_truth = dataclasses.replace(drive, truth=None)
    vs_fixes = _run(no_truth, [(60.0, 30.0, 80.0)]).stats["outage_drift"]
    for a, b in zip(with_truth, vs_fixes):
        assert b["reference"] == "withheld GNSS fixes" and b["samples"] == 150
        # the same drift, up to the fixes' own noise (0.5 m per axis here)
        assert abs(a["forward"]["horizontal_max_m"] - b["forward"]["horizontal_max_m"]) < 2.5
    lines = format_outage_drift(vs_fixes)
    assert len(lines) == 2 and "withheld GNSS fixes" in lines[0]
