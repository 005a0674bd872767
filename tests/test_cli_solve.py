"""`insproc solve` end to end, as a user runs it: simulated and real logs, and bad input."""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from insproc.cli import cli
from insproc.nav.earth import lla_difference_ned

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sample_logs" / "sim-racetrack"
COPTER = ROOT / "sample_logs" / "copter-3.3-log171.bin"
NO_IMU = ROOT / "tests" / "data" / "plane-4.2-no-imu.bin"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def position_errors(solution: pd.DataFrame, truth: pd.DataFrame) -> np.ndarray:
    t = solution["time_s"]
    lla_t = np.column_stack([np.radians(np.interp(t, truth["time_s"], truth["lat_deg"])),
                             np.radians(np.interp(t, truth["time_s"], truth["lon_deg"])),
                             np.interp(t, truth["time_s"], truth["alt_m"])])
    lla = np.column_stack([np.radians(solution["lat_deg"]), np.radians(solution["lon_deg"]),
                           solution["alt_m"]])
    return lla_difference_ned(lla, lla_t)


def onboard_gnss_lag_s() -> float:
    """How far the copter log's GNSS velocities lag its onboard EKF1 velocity while flying
    (the shift that fits them best, 5 ms steps), s."""
    from insproc.readers import read_log

    log = read_log(COPTER)
    g, ref = log.gnss, log.reference
    ok = g.usable() & np.all(np.isfinite(g.vel_ned), axis=1) & (g.time_s > 50) & \
        (g.time_s < 235)
    t, v = g.time_s[ok], g.vel_ned[ok, :2]
    lags = np.arange(0.0, 0.6, 0.005)
    rms = [np.sqrt(np.mean((v - np.column_stack(
        [np.interp(t - lag, ref.time_s, ref.vel_ned[:, i]) for i in (0, 1)])) ** 2))
        for lag in lags]
    return float(lags[int(np.argmin(rms))])


def horizontal_velocity_rms(solution: pd.DataFrame, ref: pd.DataFrame) -> float:
    """RMS (m/s) of the horizontal velocity against the onboard EKF while flying."""
    s = solution[(solution["time_s"] > 50) & (solution["time_s"] < 235)]
    d = [s[c].to_numpy() - np.interp(s["time_s"], ref["time_s"], ref[c])
         for c in ("vn_m_s", "ve_m_s")]
    return float(np.sqrt(np.mean(np.square(d))))


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "out"
    result = run("solve", SIM, "-o", out)
    assert result.exit_code == 0, result.output
    return out, result.output


def test_solve_simulated_drive_matches_truth(sim_run):
    out, text = sim_run
    truth = pd.read_csv(SIM / "truth.csv")
    smoothed = pd.read_csv(out / "solution.csv")
    forward = pd.read_csv(out / "solution_forward.csv")
    assert list(smoothed.columns[:19]) == [
        "time_s", "lat_deg", "lon_deg", "alt_m", "vn_m_s", "ve_m_s", "vd_m_s", "roll_deg",
        "pitch_deg", "yaw_deg", "sigma_n_m", "sigma_e_m", "sigma_d_m", "sigma_vn_m_s",
        "sigma_ve_m_s", "sigma_vd_m_s", "sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg"]
    # 10 Hz output by default
    assert np.median(np.diff(smoothed["time_s"])) == pytest.approx(0.1, abs=0.006)
    e_s, e_f = position_errors(smoothed, truth), position_errors(forward, truth)
    rms_s, rms_f = np.sqrt((e_s**2).mean(0)), np.sqrt((e_f**2).mean(0))
    assert np.all(rms_s[:2] < 0.4) and rms_s[2] < 0.8, rms_s
    assert np.all(rms_s < rms_f)
    # the sigmas tell the truth about the position errors
    z = e_s / smoothed[["sigma_n_m", "sigma_e_m", "sigma_d_m"]].to_numpy()
    assert (np.abs(z) < 3).mean() > 0.97
    summary = json.loads((out / "summary.json").read_text())
    assert summary["updates"]["gnss_pos"]["used"] > 900
    assert "gnss_pos" in text and "wrote" in text


def test_solve_refuses_to_overwrite_without_force(sim_run, tmp_path):
    out, _ = sim_run
    before = (out / "solution.csv").read_bytes()
    result = CliRunner().invoke(cli, ["solve", str(SIM), "-o", str(out)])
    assert result.exit_code == 2
    assert "--force" in result.output and "Traceback" not in result.output
    assert (out / "solution.csv").read_bytes() == before


def test_solve_real_copter_log_agrees_with_onboard_ekf(tmp_path):
    out = tmp_path / "copter"
    # today's preset model: with noise identification on, 93.5 % of the positions pass the
    # gate instead of the 97 % pinned below (see tests/test_tuning.py for the identification)
    result = run("solve", COPTER, "-o", out, "--gnss-latency", "auto", "--quiet", "--tune", "off")
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    # the GNSS latency against the onboard EKF1: its velocity follows the IMU, so the lag of
    # the GNSS velocities behind it is the receiver's (0.295 s; the log configures 0.2 s)
    latency = summary["stats"]["gnss_latency_s_used"]
    assert abs(latency - onboard_gnss_lag_s()) < 0.03, (latency, onboard_gnss_lag_s())
    # the IMU choice against the onboard EKF1: the IMU the gate ranks worst (imu0 here)
    # navigates worse than the chosen one (forward solutions both)
    ranking = summary["stats"]["imu_choice"]["rejected_fraction"]
    worst = max(ranking, key=ranking.get)
    assert summary["stats"]["imu_choice"]["chosen"] != worst
    worse = run("solve", COPTER, "-o", tmp_path / "worst", "--imu", worst.removeprefix("imu"),
                "--gnss-latency", latency, "--no-smooth", "--quiet", "--tune", "off")
    assert worse.exit_code == 0, worse.output
    ref = pd.read_csv(out / "reference.csv", comment="#")
    chosen_rms = horizontal_velocity_rms(pd.read_csv(out / "solution_forward.csv"), ref)
    worst_rms = horizontal_velocity_rms(pd.read_csv(tmp_path / "worst" / "solution.csv"), ref)
    assert chosen_rms < 0.5 * worst_rms, (chosen_rms, worst_rms)
    # the GNSS quality screen's report: no-fix rows counted, the UBX3 accuracies used
    quality = summary["stats"]["gnss_quality"]
    assert quality["dropped"] == {"no_3d_fix": 161, "few_satellites": 0, "high_hdop": 0}
    assert quality["position_sigma_source"]["horizontal"]["receiver"] == quality["used"]
    sol = pd.read_csv(out / "solution.csv")
    ref = pd.read_csv(out / "reference.csv", comment="#")
    flying = (sol["time_s"] > 50) & (sol["time_s"] < 235)  # before the vehicle flips over
    s = sol[flying]
    diffs = {}
    for col in ("roll_deg", "pitch_deg", "yaw_deg", "vn_m_s", "ve_m_s", "vd_m_s"):
        d = s[col].to_numpy() - np.interp(s["time_s"], ref["time_s"], ref[col])
        if col == "yaw_deg":
            d = (d + 180) % 360 - 180
        diffs[col] = np.sqrt(np.mean(d**2))
    # the onboard EKF1 is no truth (its heading leans on the magnetometer), so these bounds
    # are loose; a divergence or a broken smoother shows as tens of degrees and m/s
    assert diffs["roll_deg"] < 3 and diffs["pitch_deg"] < 3 and diffs["yaw_deg"] < 15, diffs
    assert max(diffs["vn_m_s"], diffs["ve_m_s"]) < 1.0 and diffs["vd_m_s"] < 0.5, diffs
    used = summary["updates"]["gnss_pos"]["used"] / summary["updates"]["gnss_pos"]["attempted"]
    assert used > 0.9
    # the flip at t=240 s is bridged by the forward re-run with raised process noise (before
    # it, 49 positions were gated out after the flip and the smoother could not join them)
    boosts = summary["stats"]["reacquisition_boosts"]
    assert any(b["start_s"] < 242.0 < b["end_s"] + 5.0 for b in boosts), boosts
    assert used > 0.97


@pytest.mark.parametrize("case", ["no-imu", "empty", "not-a-log", "missing"])
def test_bad_input_gives_one_line_error_and_no_output(tmp_path, case):
    if case == "no-imu":
        log = NO_IMU
    elif case == "empty":
        log = tmp_path / "empty.bin"
        log.write_bytes(b"")
    elif case == "not-a-log":
        log = tmp_path / "notes.bin"
        log.write_bytes(bytes(range(256)) * 40)
    else:
        log = tmp_path / "nothing-here.bin"
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["solve", str(log), "-o", str(out)])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("insproc: error: ")
    assert str(log.name) in lines[0]
    assert not out.exists() or not any(out.iterdir())
    if case == "no-imu":
        assert "IMU" in lines[0]


def test_nhc_lever_arm_option_needs_three_numbers(tmp_path):
    result = CliRunner().invoke(cli, ["solve", str(SIM), "-o", str(tmp_path / "o"),
                                      "--nhc-lever-arm", "1.5,0"])
    assert result.exit_code == 2
    assert "--nhc-lever-arm '1.5,0': give three comma-separated numbers" in result.output


def test_solve_cli_with_outage_and_no_smooth(tmp_path):
    out = tmp_path / "o"
    shutil.copytree(SIM, tmp_path / "log")
    result = run("solve", tmp_path / "log", "-o", out, "--no-smooth", "--rate", 2,
                 "--gnss-outage", "100,20", "--quiet", "--nhc-lever-arm", "-1.2,0,0.3")
    assert result.exit_code == 0, result.output
    assert not (out / "solution_forward.csv").exists()
    config = json.loads((out / "summary.json").read_text())["configuration"]
    assert config["aiding"]["nhc_lever_arm_m"] == [-1.2, 0.0, 0.3]
    sol = pd.read_csv(out / "solution.csv")
    assert np.median(np.diff(sol["time_s"])) == pytest.approx(0.5, abs=0.01)
    inside = (sol["time_s"] > 100) & (sol["time_s"] < 120)
    # the horizontal sigma grows across the outage and shrinks after it
    sig = sol["sigma_n_m"]
    assert sig[inside].max() > 2 * sig[(sol["time_s"] > 80) & (sol["time_s"] < 100)].max()
    assert sig[sol["time_s"] > 140].max() < sig[inside].max()
    summary = json.loads((out / "summary.json").read_text())
    (drift,) = summary["stats"]["outage_drift"]
    assert drift["reference"] == "truth" and "smoothed" not in drift
    assert drift["forward"]["horizontal_max_m"] > 1.0


def test_solve_cli_refuses_a_malformed_outage(tmp_path):
    result = CliRunner().invoke(cli, ["solve", str(SIM), "-o", str(tmp_path / "o"),
                                      "--gnss-outage", "100"])
    assert result.exit_code == 2
    assert "START,DURATION" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "o").exists()


def test_estimated_states_get_named_columns_with_units(tmp_path):
    out = tmp_path / "o"
    result = run("solve", SIM, "-o", out, "--no-smooth", "--rate", 1, "--lever-arm", "auto",
                 "--gnss-latency", "auto", "--quiet")
    assert result.exit_code == 0, result.output
    cols = list(pd.read_csv(out / "solution.csv", nrows=1).columns)
    for name in ("gnss_lever_x_m", "gnss_lever_z_m", "gnss_delay_s"):
        assert name in cols and f"sigma_{name}" in cols, cols
    assert not any(c.endswith("_0") for c in cols), cols
    states = json.loads((out / "summary.json").read_text())["stats"]["gnss_states"]
    assert {r["name"] for r in states["lever_arm"]} == {"lever arm x", "lever arm y", "lever arm z"}


def test_solve_aligns_on_the_window_given(tmp_path):
    out = tmp_path / "o"
    result = run("solve", SIM, "-o", out, "--no-smooth", "--rate", 1, "--window", "2,25",
                 "--quiet")
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["alignment"]["window_s"] == [2.0, 25.0]
    bad = CliRunner().invoke(cli, ["solve", str(SIM), "-o", str(tmp_path / "b"), "--window", "2"])
    assert bad.exit_code == 2 and "START,END" in bad.output and not (tmp_path / "b").exists()
