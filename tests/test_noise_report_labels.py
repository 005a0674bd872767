"""The noise-model report says the truth about each parameter: its sigma when identified, kept
at the start when the log does not pin it down, and moved (by the likelihood-ratio test) when
it does not pin it down but its value is not the start (the copter's gyro bias sigma, 720 from
360, was printed as "not identified by this log")."""

from __future__ import annotations

from insproc import diagnostics
from insproc.estimation import tuning


def _report():
    entry = {"bounds": [0.0, 1e9], "at_bound": False, "source_of_start": "preset consumer"}
    return {
        "evaluations": 13, "wall_s": 0.9, "loglik_start": -1791.4, "loglik_final": -1520.3,
        "loglik_gain": 271.1, "updates": 1038, "failed_evaluations": 0, "fixed": {},
        "parameters": {
            "gnss_pos_sigma_scale": {**entry, "value": 0.5, "start": 1.0, "sigma_factor": 1.31,
                                     "identified": True},
            "gnss_vel_sigma_scale": {**entry, "value": 1.0000000000000002, "start": 1.0,
                                     "sigma_factor": None, "identified": False},
            "gyro_bias_sigma_deg_h": {**entry, "value": 720.0, "start": 360.0,
                                      "sigma_factor": None, "identified": False},
        },
    }


def test_summary_lines_name_identified_kept_and_moved_parameters():
    lines = {line.split(":")[0].strip(): line for line in tuning.format_report(_report())[1:]}
    assert "0.5 x/ 1.31" in lines["gnss_pos_sigma_scale"]
    assert "1 (not identified by this log: kept at the start)" in lines["gnss_vel_sigma_scale"]
    moved = lines["gyro_bias_sigma_deg_h"]
    assert "720 (not pinned down by this log: moved by the likelihood-ratio test" in moved
    assert "not identified" not in moved and "(start 360," in moved


def test_diagnose_check_uses_the_same_labels():
    out = diagnostics.noise_model({"noise_model": _report()}, {})
    detail = next(c["detail"] for c in out["checks"] if c["name"] == "identification")
    assert "gnss_pos_sigma_scale 0.5 x/ 1.31" in detail
    assert "gnss_vel_sigma_scale 1 (not identified by this log: kept at the start)" in detail
    assert "gyro_bias_sigma_deg_h 720 (not pinned down by this log: moved" in detail
