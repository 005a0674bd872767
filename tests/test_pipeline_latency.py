"""GNSS latency estimated from the log (`--gnss-latency auto`) on simulated truth."""

import numpy as np
import pytest

from insproc import sim
from insproc.config import IMU_PRESETS, load_config
from insproc.pipeline import SolveOptions, solve


@pytest.mark.parametrize("latency", [0.0, 0.2])
def test_latency_estimate_recovers_the_simulated_delay(latency):
    log = sim.simulate(sim.racetrack(150.0, wait_s=15.0), IMU_PRESETS["industrial"],
                       imu_rate_hz=100.0, gnss_rate_hz=10.0, seed=7,
                       gnss=sim.GnssModel(pos_sigma_m=(0.5, 0.5, 1.0),
                                          vel_sigma_m_s=(0.05, 0.05, 0.1)))
    log.gnss.time_s = log.gnss.time_s + latency  # the receiver stamps its fixes late
    cfg = load_config(None, "industrial")
    cfg.gnss.estimate_latency = True
    cfg.filter.smooth = False
    result = solve(log, cfg, SolveOptions(initial_yaw=0.0, initial_yaw_sigma=np.radians(2.0)))
    est = result.stats["gnss_latency"]
    assert est["observable"]
    assert abs(est["latency_s"] - latency) < max(3 * est["sigma_s"], 0.01)
    assert result.stats["gnss_latency_s_used"] == pytest.approx(latency, abs=0.03)
    # with the latency taken out, the velocity updates pass the gate again
    u = result.stats["updates"]["gnss_vel"]
    assert u["rejected"] <= 0.01 * (u["used"] + u["rejected"])
