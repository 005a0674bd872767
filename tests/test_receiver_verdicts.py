"""Issue 11, "on real logs say plainly when what remains is the receiver, not the tuning":
``diagnose`` gives one line per receiver source whose NIS or whiteness fails, and tells a
receiver's signature (errors correlated in time while the other GNSS source is consistent; a
reported sigma that overstates its fix-to-fix scatter) from the tuning's (the IMU model wrong:
GNSS position and velocity misfit the same way)."""

import math

import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.diagnostics import diagnose
from insproc.pipeline import SolveOptions, solve

CONSUMER = IMU_PRESETS["consumer"]


def _verdicts(gnss: sim.GnssModel, preset: str = "consumer", seed: int = 3):
    log = sim.simulate(sim.racetrack(300.0, wait_s=20.0), CONSUMER, imu_rate_hz=50.0,
                       gnss_rate_hz=5.0, gnss=gnss, seed=seed)
    cfg = load_config(None, preset)
    cfg.gnss.identify_errors = False  # the filter treats the receiver's errors as white
    result = solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=math.radians(2.0),
                                          tune=False))
    d = diagnose(result, truth=log.truth)
    return (d["what_remains"] or {}).get("sources", {}), d


def test_correlated_receiver_errors_with_the_right_imu_model_are_the_receivers():
    lines, d = _verdicts(sim.GnssModel(pos_sigma_m=(0.3, 0.3, 0.6), pos_gm_sigma_m=(1.5,) * 3,
                                       pos_gm_tau_s=60.0))
    pos = lines["gnss_pos"]
    assert pos["cause"] == "receiver", pos
    assert "correlated over ~" in pos["text"] and "not a tuning problem" in pos["text"]
    assert pos["correlation_time_s"] >= 3.0  # measured 5.2 s (the filter follows part of it)
    assert lines.get("gnss_vel", {}).get("cause") != "tuning"
    remains = [c for c in d["checks"] if c["section"] == "gnss_pos" and c["name"] == "what remains"]
    assert len(remains) == 1 and remains[0]["detail"] == pos["text"]


def test_a_wrong_imu_model_is_the_tuning():
    # white receiver errors, the filter given a navigation-grade model of a consumer IMU
    lines, _ = _verdicts(sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0)), preset="navigation")
    assert lines, "a navigation-grade model of a consumer IMU must misfit"
    causes = {k: v["cause"] for k, v in lines.items()}
    assert "tuning" in causes.values(), lines
    assert "receiver" not in causes.values(), lines
    tuning = next(v for v in lines.values() if v["cause"] == "tuning")
    assert "a tuning problem" in tuning["text"] and "not a tuning problem" not in tuning["text"]


def test_a_receiver_that_overstates_its_sigma_is_named():
    lines, _ = _verdicts(sim.GnssModel(pos_sigma_m=(0.3, 0.3, 0.6),
                                       reported_pos_sigma_m=(2.0, 2.0, 4.0)))
    pos = lines["gnss_pos"]
    assert pos["cause"] == "receiver" and "overstates its scatter" in pos["text"], pos
    assert pos["scatter_over_sigma"] == pytest.approx(0.3 / 2.0, rel=0.5)
