"""The installation observability report (mounting, GNSS lever arm, GNSS latency): what it
says for each kind of source, and the motion excitation it quotes."""

from types import SimpleNamespace

import numpy as np
import pytest

from insproc.diagnostics import mounting_checks
from insproc.estimation.observability import (
    format_installation,
    installation_report,
    motion_excitation,
    state_report,
)

DEG = np.pi / 180.0


def _turning(rate_deg_s=10.0, speed=5.0, duration=72.0):
    t = np.arange(0.0, duration, 0.1)
    yaw = np.radians(rate_deg_s) * t
    vel = np.column_stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros_like(t)])
    return SimpleNamespace(time_s=t, euler=np.column_stack([np.zeros_like(t),
                                                             np.zeros_like(t), yaw]),
                           vel_ned=vel)


def test_motion_excitation_of_a_steady_turn():
    ex = motion_excitation(_turning())
    assert ex["rate_rms_deg_s"] == pytest.approx([0.0, 0.0, 10.0], abs=1e-6)
    # centripetal acceleration v w
    assert ex["accel_rms_horizontal_m_s2"] == pytest.approx(5.0 * 10.0 * DEG, rel=1e-3)
    assert ex["heading_span_deg"] == 360.0 and ex["moving_share"] == 1.0
    still = motion_excitation(_turning(rate_deg_s=0.0, speed=0.0))
    assert still["heading_span_deg"] == 10.0 and still["moving_share"] == 0.0


def test_report_rows_for_estimated_given_and_fixed_values():
    mounting = {"source": "auto", "duration_s": 120.0, "averaged_s": 0.0,
                "applied_deg": [0.0, -6.0, 8.0],
                "axes": {"roll": {"value_deg": 0.4, "sigma_deg": 1.1, "blocks": 20,
                                  "verdict": "weakly observable", "applied": False},
                         "pitch": {"value_deg": -6.0, "sigma_deg": 0.2, "blocks": 20,
                                   "verdict": "observable"},
                         "yaw": {"value_deg": 8.0, "sigma_deg": 6.0, "blocks": 20,
                                 "verdict": "not observable"}}}
    states = {"lever_arm": [state_report(f"lever arm {a}", "m", v, 0.3, s)
                            for a, v, s in (("x", 0.2, 0.02), ("y", 0.0, 0.2), ("z", 0.1, 0.29))]}
    pre = {"latency_s": 0.12, "sigma_s": 0.004, "observable": True,
           "note": "+0.120 +/- 0.004 s from 900 GNSS velocities"}
    rep = installation_report(mounting, states, pre, np.zeros(3), "default", 0.12,
                              "default", motion_excitation(_turning()))
    rows = {r["name"]: r for r in rep["rows"]}
    assert [r["name"] for r in rep["rows"]] == [
        "mounting roll", "mounting pitch", "mounting yaw", "lever arm x", "lever arm y",
        "lever arm z", "GNSS latency"]
    assert not rows["mounting roll"]["applied"] and rows["mounting pitch"]["applied"]
    assert rows["mounting yaw"]["verdict"] == "not observable"
    assert [rows[f"lever arm {a}"]["verdict"] for a in "xyz"] == [
        "observable", "weakly observable", "not observable"]
    assert rows["lever arm x"]["sigma_ratio"] == pytest.approx(0.02 / 0.3)
    assert "deg/s" in rows["lever arm x"]["evidence"]
    # the pre-pass measured the latency: observable, applied, no state
    lat = rows["GNSS latency"]
    assert lat["verdict"] == "observable" and lat["applied"] and lat["sigma"] == 0.004
    lines = format_installation(rep)
    assert any("mounting yaw: +8.00 +/- 6.00 deg: not observable; applied" in x for x in lines)
    assert "lever arm z" in lines[-1] and "mounting yaw" in lines[-1]  # the hint names them
    # diagnose: the weakly observable roll passes, the unobservable yaw warns
    checks = {c["name"]: c["verdict"] for c in mounting_checks({"installation": rep})}
    assert checks == {"mounting roll": "pass", "mounting pitch": "pass", "mounting yaw": "warn"}

    # nothing estimated: the given / log / default values, applied as they are
    fixed = installation_report({"source": "given", "applied_deg": [0.0, 1.0, 2.0]}, {}, None,
                                np.array([0.1, 0.0, -0.2]), "log parameters", 0.2, "given", {})
    rows = {r["name"]: r for r in fixed["rows"]}
    assert rows["mounting yaw"]["verdict"] == "given" and rows["mounting yaw"]["value"] == 2.0
    assert rows["lever arm z"]["verdict"] == "not estimated"
    assert rows["lever arm z"]["source"] == "log parameters" and rows["lever arm z"]["value"] \
        == -0.2
    assert rows["GNSS latency"]["source"] == "given" and rows["GNSS latency"]["applied"]
    assert not mounting_checks({"installation": fixed})
    # a pre-pass that could not see the latency: kept, not applied
    blind = installation_report(None, {}, {"observable": False, "note": "too few GNSS "
                                           "velocities"}, np.zeros(3), "default", 0.0,
                                "default", {})
    lat = blind["rows"][-1]
    assert lat["verdict"] == "not observable" and not lat["applied"]
    assert not any(r["name"].startswith("mounting") for r in blind["rows"])


def test_a_walkers_mounting_is_applied_only_where_it_stands_out_of_its_noise():
    from insproc.estimation.mounting import applicable_mounting

    axes = {"roll": {"value_deg": 0.5, "sigma_deg": 1.0, "verdict": "weakly observable",
                     "applied": False},
            "pitch": {"value_deg": -6.0, "sigma_deg": 0.4, "verdict": "observable"},
            "yaw": {"value_deg": 1.5, "sigma_deg": 1.3, "verdict": "weakly observable"}}
    car = np.degrees(applicable_mounting({"axes": axes}))
    assert car == pytest.approx([0.0, -6.0, 1.5])  # a constraint needs every degree
    walker = np.degrees(applicable_mounting({"axes": axes}, constraints=False))
    assert walker == pytest.approx([0.0, -6.0, 0.0])  # ZUPT does not: only what stands out
    axes["yaw"]["verdict"] = "not observable"
    assert applicable_mounting({"axes": axes}) is None
