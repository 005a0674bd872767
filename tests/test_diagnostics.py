"""Diagnostics on simulated runs with known faults."""

import json

import numpy as np
import pytest

from insproc.diagnostics import (
    FAIL,
    PASS,
    WARN,
    autocorrelation,
    diagnose,
    format_diagnosis,
    ljung_box,
    settle,
    whiten,
)
from insproc.nav.earth import lla_to_ned, ned_to_lla

from .synthetic import ORIGIN, make_reference, make_run


def verdicts(d, section=None):
    return {(c["section"], c["name"]): c["verdict"] for c in d["checks"]
            if section is None or c["section"] == section}


def test_correct_run_passes_every_check():
    result = make_run(seed=3, duration=300.0)
    d = diagnose(result, make_reference(result, offset_ned=(0.3, -0.2, 0.5)))
    json.dumps(d, allow_nan=False)  # JSON-ready
    bad = {k: v for k, v in verdicts(d).items() if v != PASS}
    assert bad == {}, bad
    assert d["verdict"] == PASS
    text = format_diagnosis(d)
    assert "overall: PASS" in text and "threshold:" in text


def test_wrong_gnss_sigma_fails_nis():
    # the filter's S is 4x too small (GNSS sigma set 2x too small)
    d = diagnose(make_run(seed=4, s_scale=0.25))
    v = verdicts(d, "gnss_pos")
    assert v[("gnss_pos", "NIS mean")] == FAIL
    assert v[("gnss_pos", "NIS 95% band")] == FAIL
    assert v[("gnss_pos", "NIS over time")] == FAIL
    assert d["consistency"]["gnss_pos"]["nis"]["ratio"] == pytest.approx(4.0, rel=0.15)
    # the other sensors are still fine
    assert set(verdicts(d, "gnss_vel").values()) == {PASS}
    # and S too large shows too
    d = diagnose(make_run(seed=4, s_scale=9.0))
    assert verdicts(d, "gnss_pos")[("gnss_pos", "NIS mean")] == FAIL


def test_correlated_innovations_fail_whiteness():
    d = diagnose(make_run(seed=5, ar_phi=0.8))
    v = verdicts(d, "gnss_pos")
    assert v[("gnss_pos", "whiteness")] == FAIL
    assert v[("gnss_pos", "NIS mean")] == PASS  # marginal variance is right
    assert v[("gnss_pos", "bias")] in (PASS, WARN)  # N_eff keeps the mean test honest
    w = d["consistency"]["gnss_pos"]["whiteness"]
    assert w["components"]["n"]["autocorrelation"][0] == pytest.approx(0.8, abs=0.1)


def test_biased_innovations_fail_bias():
    d = diagnose(make_run(seed=6, bias=[0.0, 1.0, 0.0]))
    assert verdicts(d, "gnss_pos")[("gnss_pos", "bias")] == FAIL
    b = d["consistency"]["gnss_pos"]["bias"]
    assert b["e"]["mean_sigma"] == pytest.approx(1.0, abs=0.15)
    assert b["e"]["mean"] == pytest.approx(1.5, abs=0.25)  # in metres: 1 sigma of 1.5 m
    assert abs(b["n"]["z"]) < 3.29


def test_outliers_listed_with_times():
    idx = np.array([7, 100, 333])
    result = make_run(seed=7, outliers=idx)
    d = diagnose(result)
    out = d["consistency"]["gnss_pos"]["outliers"]
    assert out["count"] == 3
    t = result.innovations["gnss_pos"].time_s[idx]
    assert [o["time_s"] for o in out["listed"]] == pytest.approx(t)
    assert all(o["nis"] > 100 for o in out["listed"])
    assert all(min(o["normalized"]) > 15 for o in out["listed"])
    # the outliers do not pollute the NIS statistics of the accepted updates
    assert verdicts(d, "gnss_pos")[("gnss_pos", "NIS mean")] == PASS
    text = format_diagnosis(d)
    assert f"t={t[1]:.1f} s" in text


def test_many_rejections_warn_or_fail():
    d = diagnose(make_run(seed=8, outliers=np.arange(0, 600, 10)))  # 10% gated
    assert verdicts(d, "gnss_pos")[("gnss_pos", "gated outliers")] == FAIL


def test_forward_smoothed_separation_flagged():
    result = make_run(seed=9)
    f, s = result.forward, result.smoothed
    sd = np.sqrt(f.pos_sigma_ned**2 - s.pos_sigma_ned**2)
    win = (s.time_s > 70) & (s.time_s < 75)
    ned = lla_to_ned(s.lla, ORIGIN)
    ned[win, 1] += 10 * sd[win, 1]  # smoothed east shifted by 10 sigma of the correction
    s.lla = ned_to_lla(ned, ORIGIN)
    d = diagnose(result)
    v = verdicts(d, "forward vs smoothed")
    assert v[("forward vs smoothed", "position")] == FAIL
    assert v[("forward vs smoothed", "velocity")] != FAIL
    spans = d["forward_vs_smoothed"]["position"]["large_separations"]
    assert len(spans) == 1
    assert spans[0]["start_s"] == pytest.approx(70.1, abs=0.15)
    assert spans[0]["end_s"] == pytest.approx(74.9, abs=0.15)
    assert spans[0]["max"] > 9


@pytest.mark.parametrize("growth_m_s, verdict", [(0.3, WARN), (0.5, FAIL)])
def test_gnss_outage_detected_with_length(growth_m_s, verdict):
    result = make_run(seed=10)
    for name in ("gnss_pos", "gnss_vel"):
        rec = result.innovations[name]
        keep = (rec.time_s < 60.0) | (rec.time_s > 75.0)
        for attr in ("time_s", "innovation", "innovation_cov", "nis", "accepted"):
            setattr(rec, attr, getattr(rec, attr)[keep])
    # the forward position sigma grows during the outage
    f = result.forward
    inside = (f.time_s > 59.9) & (f.time_s < 75.1)
    f.pos_sigma_ned[inside] += growth_m_s * (f.time_s[inside] - 59.9)[:, None]
    d = diagnose(result)
    go = d["gnss_outages"]
    assert go["count"] == 1
    o = go["outages"][0]
    assert o["start_s"] == pytest.approx(59.9, abs=1e-6)
    assert o["end_s"] == pytest.approx(75.1, abs=1e-6)
    assert o["length_s"] == pytest.approx(15.2, abs=1e-6)
    # start: the epoch of the last update (59.9 s); peak: the last epoch before the next (75.0 s)
    sh = np.hypot(f.pos_sigma_ned[:, 0], f.pos_sigma_ned[:, 1])
    i0, i1 = np.searchsorted(f.time_s, [59.9 - 1e-6, 75.0 - 1e-6])
    assert o["sigma_h_start_m"] == pytest.approx(sh[i0], abs=1e-3)
    assert o["sigma_h_growth_m"] == pytest.approx(sh[i1] - sh[i0], abs=1e-3)
    assert o["sigma_h_growth_m"] > 14 * growth_m_s
    # peak horizontal sigma ~8.3 m (warn) or ~13 m (fail, above 10 m)
    assert verdicts(d, "GNSS outages")[("GNSS outages", "outages")] == verdict


def test_reference_offsets_and_yaw_wrap():
    result = make_run(seed=11, duration=60.0)
    ref = make_reference(result, offset_ned=(4.0, -3.0, 2.0))
    ref.euler[:, 2] = np.angle(np.exp(1j * (ref.euler[:, 2] + np.radians(3.0))))
    d = diagnose(result, ref)
    r = d["reference"]
    # the synthetic smoothed solution has noise around a smooth path: compare the means
    assert r["position_m"]["north"]["mean"] == pytest.approx(-4.0, abs=0.3)
    assert r["position_m"]["east"]["mean"] == pytest.approx(3.0, abs=0.3)
    assert r["position_m"]["down"]["mean"] == pytest.approx(-2.0, abs=0.3)
    assert r["attitude_deg"]["yaw"]["mean"] == pytest.approx(-3.0, abs=0.01)
    assert r["attitude_deg"]["yaw"]["max_abs"] < 3.5  # wrapping at +-180 deg handled
    assert verdicts(d, "vs onboard EKF3")[("vs onboard EKF3", "horizontal position")] == WARN


def test_unobservable_heading_and_bias_warn():
    result = make_run(seed=12)
    f = result.forward
    f.euler_sigma[:, 2] = np.radians(30.0)  # heading never converges (no motion)
    f.accel_bias_sigma[:, 0] = 0.3
    d = diagnose(result)
    v = verdicts(d, "observability")
    assert v[("observability", "heading")] == WARN
    assert v[("observability", "accel bias")] == WARN
    assert v[("observability", "gyro bias")] == PASS
    assert d["convergence"]["groups"]["heading"]["settle_s"] is None
    assert "not observable" in d["convergence"]["groups"]["heading"]["observability"]


def test_building_blocks():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(4000)
    r = autocorrelation(x, 10)
    assert np.all(np.abs(r) < 4 / np.sqrt(4000))
    _, p = ljung_box(r, 4000)
    assert p > 0.001
    y = np.convolve(x, np.ones(5) / 5, mode="same")  # MA(4): r1 = 0.8
    assert autocorrelation(y, 3)[0] == pytest.approx(0.8, abs=0.05)
    assert ljung_box(autocorrelation(y, 10), 4000)[1] < 1e-10
    s = settle(np.arange(100.0), 10 * np.exp(-np.arange(100.0) / 5) + 1)
    assert s["settle_s"] == pytest.approx(5 * np.log(10), abs=1.0)
    assert settle(np.arange(10.0), np.ones(10))["settle_s"] is None


def test_whiten_uses_full_covariance():
    from insproc.solution import InnovationRecord
    S = np.array([[4.0, 3.0], [3.0, 4.0]])
    rng = np.random.default_rng(1)
    nu = rng.multivariate_normal([0, 0], S, size=5000)
    rec = InnovationRecord("x", ["a", "b"], "m", np.arange(5000.0), nu,
                           np.broadcast_to(S, (5000, 2, 2)).copy(),
                           np.einsum("ni,ij,nj->n", nu, np.linalg.inv(S), nu),
                           np.ones(5000, bool))
    e = whiten(rec)
    np.testing.assert_allclose(np.cov(e.T), np.eye(2), atol=0.06)


def test_sigma_already_steady_passes_growing_sigma_warns():
    result = make_run(seed=13)
    f = result.forward
    f.vel_sigma_ned[:] = 0.1  # aligned well: velocity sigma starts at its steady level
    f.pos_sigma_ned[:] = np.linspace(1.0, 30.0, len(f))[:, None]  # dead reckoning, no fixes
    d = diagnose(result)
    v = verdicts(d, "convergence")
    assert v[("convergence", "velocity")] == PASS
    assert v[("convergence", "position")] == WARN


def test_truth_without_altitude_and_velocity():
    """A simulator truth with lat/lon but no altitude (like ArduPilot SIMSTATE): horizontal
    errors are still computed, the missing parts are left out without warnings."""
    import warnings

    result = make_run(seed=14, duration=60.0)
    truth = make_reference(result, offset_ned=(0.0, 0.0, 0.0))
    truth.lla[:, 2] = np.nan
    truth.vel_ned = None
    truth.name = "SIMSTATE"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = diagnose(result, truth=truth)
    t = d["truth"]
    assert t["position_m"]["down"]["rms"] is None
    assert t["position_m"]["north"]["rms"] < 5.0
    assert "velocity_m_s" not in t
    names = {c["name"] for c in t["checks"]}
    assert names == {"position error vs sigma", "attitude error vs sigma"}
    json.dumps(d, allow_nan=False)
