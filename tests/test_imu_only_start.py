"""IMU data before the first GNSS fix (issue 10): navigated backwards, IMU only, for at most
``backward.MAX_IMU_ONLY_S`` with a sigma that grows back in time from the fix; anything earlier
is reported as not navigated, with the reason. A simulated drive moving from its first sample
whose receiver gets its first fix some seconds after the IMU starts."""

from functools import lru_cache

import numpy as np
import pytest

from insproc import sim
from insproc.estimation import backward
from insproc.pipeline import SolveOptions, solve

from . import backward_scenario as sc


@lru_cache(maxsize=None)
def late_fix_run(first_fix_s: float):
    b = sim.CourseBuilder(course0=np.radians(30.0))
    b.accelerate(10.0, 5.0)
    for _ in range(2):
        b.straight(8.0).turn(np.pi / 2, 0.25, 2.0)
    log = sim.simulate(b.build(name="late-fix"), sc.IMU, imu_rate_hz=100.0, gnss_rate_hz=5.0,
                       seed=5, gnss=sim.GnssModel(pos_sigma_m=(1.0, 1.0, 2.0),
                                                  vel_sigma_m_s=(0.1, 0.1, 0.1),
                                                  outages=[(0.0, first_fix_s)]))
    t_fix = float(log.gnss.time_s[log.gnss.usable()][0])
    # started from the true state at the first fix: what is tested is the IMU-only part
    result = solve(log, sc.config(), SolveOptions(alignment=sc.true_alignment(log, t_fix)))
    return log, t_fix, result


def test_imu_before_the_first_fix_is_navigated_with_honest_growing_sigma():
    log, t_fix, res = late_fix_run(6.0)
    cov = res.stats["coverage"]
    imu_only = cov["imu_only"]
    t0 = float(log.imu.time_s[0])
    assert imu_only["span_s"] == pytest.approx([t0, t_fix], abs=0.02)
    assert imu_only["navigated_s"][0] < t0 + 0.1 and "not_navigated_s" not in imu_only
    assert cov["backward"]["span_s"][0] < t0 + 0.1
    sol = res.smoothed
    assert sol.time_s[0] < t0 + 0.1
    before = sol.time_s < t_fix
    e_pos, e_vel, _ = sc.errors(log, sol, before)
    sig_pos = sol.pos_sigma_ned[before]
    # the error stays inside its (growing) sigma: honest, not just large
    assert np.mean(np.abs(e_pos) <= 2.0 * sig_pos) > 0.85
    assert np.all(np.abs(e_pos) <= 4.0 * sig_pos)
    assert np.mean(np.abs(e_vel) <= 2.0 * sol.vel_sigma_ned[before]) > 0.85
    # sigma grows back in time from the fix
    horiz = np.hypot(sig_pos[:, 0], sig_pos[:, 1])
    at_fix = np.hypot(*sol.pos_sigma_ned[np.searchsorted(sol.time_s, t_fix), :2])
    assert horiz[0] > 1.5 * at_fix
    assert np.all(np.diff(horiz[::10]) <= 1e-3)  # non-increasing towards the fix
    # the GNSS span itself is as covered as ever
    assert cov["fraction_covered"] > 0.99
    assert not any(w.startswith("not navigated") for w in res.warnings)


def test_imu_long_before_the_first_fix_is_reported_as_not_navigated():
    log, t_fix, res = late_fix_run(16.0)
    imu_only = res.stats["coverage"]["imu_only"]
    t0 = float(log.imu.time_s[0])
    start = t_fix - backward.MAX_IMU_ONLY_S
    assert imu_only["navigated_s"] == pytest.approx([start, t_fix], abs=0.05)
    assert imu_only["not_navigated_s"] == pytest.approx([t0, start], abs=0.05)
    assert "before the first GNSS fix" in imu_only["reason"]
    assert res.smoothed.time_s[0] == pytest.approx(start, abs=0.05)
    (w,) = [w for w in res.warnings if w.startswith("not navigated")]
    assert f"{t0:.1f}-{start:.1f} s" in w
    lines = backward.format_coverage(res.stats["coverage"])
    assert any("not navigated" in x for x in lines) and any("IMU only" in x for x in lines)
