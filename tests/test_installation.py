"""Lever arm and onboard GNSS delay from the autopilot's parameters."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from insproc.config import Config, load_config
from insproc.log import Log
from insproc.pipeline import lever_arm_from_log
from insproc.readers import read_log

from .dataflash_synth import build_log, message_format
from .test_reader_dataflash import GPS_I, IMU_I

PARM = message_format(12, "PARM", "QNf", "TimeUS,Name,Value")
DATA = Path(__file__).resolve().parent / "data"


def test_dataflash_parameters_give_the_antenna_lever_arm_and_delay(tmp_path):
    t = np.arange(1.0, 3.0, 0.0025)
    imu = {"TimeUS": t * 1e6, "I": 0, "AccZ": -9.81, "GH": 1, "AH": 1}
    tg = np.arange(1.0, 3.0, 0.2)
    gps = {"TimeUS": tg * 1e6, "I": 0, "Status": 3, "GMS": 1000 * tg + 5e8, "GWk": 2300,
           "NSats": 12, "HDop": 0.8, "Lat": 47.5, "Lng": 8.5, "Alt": 400.0}
    names = [b"GPS_POS1_X", b"GPS_POS1_Y", b"GPS_POS1_Z", b"INS_POS1_X", b"INS_POS1_Y",
             b"INS_POS1_Z", b"GPS_DELAY_MS"]
    values = [0.20, -0.05, -0.15, 0.05, 0.0, 0.0, 120.0]
    parm = {"TimeUS": np.full(len(names), 0.5e6), "Name": np.array(names, dtype="S16"),
            "Value": values}
    path = tmp_path / "with_params.bin"
    path.write_bytes(build_log([(PARM, parm, np.full(len(names), 0.5)), (IMU_I, imu, t),
                                (GPS_I, gps, tg)]))
    log = read_log(path)
    np.testing.assert_allclose(log.antenna_lever_arm_m, [0.15, -0.05, -0.15], atol=1e-6)
    assert log.metadata["onboard_gnss_delay_s"] == {"GPS_DELAY_MS": pytest.approx(0.12)}
    assert any("GPS_POS1_X/Y/Z minus INS_POS1_X/Y/Z" in a for a in log.assumptions)


def test_px4_parameters_are_read_from_the_ulog():
    log = read_log(DATA / "sitl-events.ulg")
    np.testing.assert_allclose(log.antenna_lever_arm_m, np.zeros(3))
    assert log.metadata["onboard_gnss_delay_s"] == {"EKF2_GPS_DELAY": pytest.approx(0.11)}


def test_solve_takes_the_logs_lever_arm_unless_the_user_gives_one(tmp_path):
    log = Log(source="x.bin", format="test", antenna_lever_arm_m=np.array([0.3, 0.0, -0.2]))
    warnings = []
    used = lever_arm_from_log(log, Config(), warnings)
    np.testing.assert_allclose(used.gnss.lever_arm_m, [0.3, 0.0, -0.2])
    assert len(warnings) == 1 and "--lever-arm" in warnings[0]
    # the user's own value wins, from the command line or the config file
    mine = Config()
    mine.gnss = dataclasses.replace(mine.gnss, lever_arm_m=np.zeros(3), lever_arm_from_log=False)
    assert not np.any(lever_arm_from_log(log, mine, []).gnss.lever_arm_m)
    toml = tmp_path / "c.toml"
    toml.write_text("[gnss]\nlever_arm_m = [0.1, 0.0, 0.0]\n")
    from_file = lever_arm_from_log(log, load_config(toml), [])
    np.testing.assert_allclose(from_file.gnss.lever_arm_m, [0.1, 0.0, 0.0])
    # a log whose parameters say zero changes nothing and says nothing
    zero = dataclasses.replace(log, antenna_lever_arm_m=np.zeros(3))
    quiet = []
    assert lever_arm_from_log(zero, Config(), quiet) is not None and not quiet


def test_solve_takes_the_onboard_gnss_delay_as_latency_unless_told_otherwise(tmp_path):
    from click.testing import CliRunner

    from insproc.cli import cli

    used = {}
    for label, extra in (("log", []), ("user", ["--gnss-latency", "0.05"])):
        out = tmp_path / label
        result = CliRunner().invoke(cli, ["solve", str(DATA / "sitl-events.ulg"), "-o", str(out),
                                          "--quiet", "--no-smooth", *extra])
        assert result.exit_code == 0, result.output
        summary = json.loads((out / "summary.json").read_text())
        used[label] = summary["stats"]["gnss_latency_s_used"]
        warned = any("EKF2_GPS_DELAY" in w for w in summary["warnings"])
        assert warned == (label == "log")
    assert used == {"log": pytest.approx(0.11), "user": pytest.approx(0.05)}
