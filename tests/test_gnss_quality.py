"""GNSS quality screen and sigmas (insproc.estimation.gnss_quality): rules on synthetic fixes,
HDOP/VDOP read from the real logs, and the filter on a simulated drive whose fixes get noisy
over a stretch that the receiver flags with a high HDOP."""

import math

import numpy as np
import pytest

from insproc.config import Config, GnssConfig, load_config
from insproc.errors import InsprocError
from insproc.estimation.gnss_quality import assess, summary_note
from insproc.log import GnssData
from insproc.pipeline import gnss_measurements
from insproc.readers import read_log
from insproc.sim import _offset_lla

from .aiding_truth import config_for, drive, errors, run_filter, simulate

DATA = "tests/data/"
LLA = np.array([math.radians(47.4), math.radians(8.5), 500.0])


def fixes(n, **fields) -> GnssData:
    return GnssData(np.arange(n, dtype=float), np.tile(LLA, (n, 1)),
                    vel_ned=np.zeros((n, 3)), **fields)


# ------------------------------------------------------------------------------- the rules

def test_receiver_accuracy_wins_with_its_floor_and_dop_fills_the_gaps():
    pos = np.array([[0.8, 0.8, 1.2], [0.1, 0.1, 0.2], [np.nan, np.nan, 1.0]])
    vel = np.array([[0.2, 0.2, 0.3], [0.01, 0.01, 0.01], [np.nan] * 3])
    q = assess(fixes(3, pos_sigma_ned=pos, vel_sigma_ned=vel, hdop=np.full(3, 3.0)),
               GnssConfig())
    np.testing.assert_allclose(q.pos_sigma_ned[0], [0.8, 0.8, 1.2])
    np.testing.assert_allclose(q.pos_sigma_ned[1], [0.3, 0.3, 0.3])  # floored
    # row 2: no horizontal accuracy -> HDOP 3 x 1.5 m; the vertical one the receiver gave
    np.testing.assert_allclose(q.pos_sigma_ned[2], [4.5, 4.5, 1.0])
    np.testing.assert_allclose(q.vel_sigma_ned[1], [0.05] * 3)
    np.testing.assert_allclose(q.vel_sigma_ned[2], [0.45, 0.45, 0.75])
    src = q.report["position_sigma_source"]
    assert src["horizontal"] == {"receiver": 2, "dop": 1, "default": 0}
    assert src["vertical"] == {"receiver": 3, "dop": 0, "default": 0}


def test_hdop_scales_the_sigmas_and_good_geometry_is_clipped_at_hdop_1():
    cfg = GnssConfig()
    hdop = np.array([0.6, 1.0, 2.0, 4.0, 2.0, 2.0])
    vdop = np.array([np.nan, np.nan, np.nan, np.nan, 1.0, 5.0])
    q = assess(fixes(6, hdop=hdop, vdop=vdop), cfg)
    h = np.array([1.0, 1.0, 2.0, 4.0, 2.0, 2.0])
    np.testing.assert_allclose(q.pos_sigma_ned[:, 0], 1.5 * h)
    np.testing.assert_allclose(q.pos_sigma_ned[:, 1], 1.5 * h)
    # no VDOP: sqrt(2) x HDOP; VDOP 1 is clipped at the nominal sqrt(2); VDOP 5 used as it is
    r = math.sqrt(2)
    v = np.array([r, r, 2 * r, 4 * r, r, 5.0])
    np.testing.assert_allclose(q.pos_sigma_ned[:, 2], r * 1.5 * v)
    # HDOP 1 and no VDOP give exactly the configured defaults
    np.testing.assert_allclose(q.pos_sigma_ned[1], cfg.pos_sigma_m)
    np.testing.assert_allclose(q.vel_sigma_ned[1], cfg.vel_sigma_m_s)
    np.testing.assert_allclose(q.vel_sigma_ned[3], cfg.vel_sigma_m_s * 4.0)
    np.testing.assert_allclose(q.vel_sigma_ned[5], cfg.vel_sigma_m_s * [2, 2, 5 / r])
    assert q.report["position_sigma_source"]["horizontal"]["dop"] == 6
    assert q.report["hdop_used"] == {"min": 0.6, "median": 2.0, "max": 4.0}

    off = assess(fixes(6, hdop=hdop, vdop=vdop), GnssConfig(dop_scaling=False))
    np.testing.assert_allclose(off.pos_sigma_ned, np.tile(cfg.pos_sigma_m, (6, 1)))
    assert off.report["position_sigma_source"]["horizontal"]["default"] == 6


def test_few_satellites_and_high_hdop_are_dropped_and_counted_once():
    fix = np.array([3, 3, 3, 3, 2, 0, 3, 3, 6])
    sats = np.array([4, 12, 3, 12, 12, 0, np.nan, 0, 5])
    hdop = np.array([1, 6, 99.99, 99.99, 1, 99.99, np.nan, 1, 4.9])
    q = assess(fixes(9, fix_type=fix, num_sats=sats, hdop=hdop), GnssConfig())
    assert q.usable.tolist() == [False, False, False, False, False, False, True, True, True]
    assert q.report["dropped"] == {"no_3d_fix": 2, "few_satellites": 2, "high_hdop": 2}
    assert q.report["used"] == 3 and q.dropped_for_quality == 4
    # unknown satellite counts (NaN, or 0 with a 3D fix) and unknown HDOP drop nothing
    assert q.report["satellites_used"] == {"min": 5.0, "median": 5.0, "max": 5.0}
    note = summary_note(q.report)
    assert "4 of 9 fixes not used" in note and "2 with fewer than 5 satellites" in note
    assert "2 with HDOP above 5" in note
    loose = assess(fixes(9, fix_type=fix, num_sats=sats, hdop=hdop),
                   GnssConfig(min_satellites=0, max_hdop=math.inf))
    assert loose.report["dropped"]["few_satellites"] == loose.report["dropped"]["high_hdop"] == 0
    assert summary_note(loose.report) is None
    assert loose.usable.sum() == 7  # the 2D and no-fix rows stay out whatever the limits


def test_without_any_quality_field_the_defaults_apply():
    q = assess(fixes(4), GnssConfig())
    assert q.usable.all()
    np.testing.assert_allclose(q.pos_sigma_ned, np.tile([1.5, 1.5, 3.0], (4, 1)))
    assert q.report["position_sigma_source"]["vertical"]["default"] == 4
    assert q.report["hdop_used"] is None and q.report["satellites_used"] is None


def test_toml_keys_and_measurements_follow_the_screen(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[gnss]\nmin_satellites = 7\nmax_hdop = 2.5\nuere_m = 2.0\n"
                    "vdop_per_hdop = 1.6\ndop_scaling = false\n")
    g = load_config(path).gnss
    assert (g.min_satellites, g.max_hdop, g.uere_m, g.vdop_per_hdop, g.dop_scaling) == \
        (7, 2.5, 2.0, 1.6, False)
    gnss = fixes(10, num_sats=np.r_[np.full(8, 9.0), 4.0, 4.0], hdop=np.r_[np.full(5, 1.0),
                                                                           np.full(5, 2.0)])
    pos, vel = gnss_measurements(gnss, Config(), [(2.0, 1.0)])
    assert len(pos.time_s) == 7 and len(vel.time_s) == 7  # 2 screened out, 1 in the outage
    np.testing.assert_allclose(pos.sigma[0], [1.5, 1.5, 3.0])  # HDOP 1
    np.testing.assert_allclose(pos.sigma[-1], [3.0, 3.0, 6.0])  # HDOP 2
    with pytest.raises(InsprocError, match="min_satellites / max_hdop"):
        gnss_measurements(fixes(3, num_sats=np.full(3, 4.0)), Config(), [])


def test_a_solve_assesses_its_fixes_once_and_every_pass_shares_it(monkeypatch):
    """The latency pre-pass, the outage and the final pass all use the one assessment."""
    import dataclasses

    from insproc import pipeline, sim

    cfg = load_config(None, "industrial")
    cfg = dataclasses.replace(cfg, aiding=dataclasses.replace(cfg.aiding, nhc=False),
                              gnss=dataclasses.replace(cfg.gnss, estimate_latency=True))
    log = sim.simulate(sim.racetrack(80.0, wait_s=20.0), cfg.imu, imu_rate_hz=100.0,
                       gnss_rate_hz=5.0, seed=4)
    calls = []
    real = pipeline.assess_gnss_quality
    monkeypatch.setattr(pipeline, "assess_gnss_quality",
                        lambda gnss, config: calls.append(len(gnss)) or real(gnss, config))
    result = pipeline.solve(log, cfg, pipeline.SolveOptions(gnss_outages=[(50.0, 10.0)]))
    assert calls == [len(log.gnss)]
    assert result.stats["gnss_quality"] == assess(log.gnss, cfg.gnss).report


def test_an_assessment_is_only_taken_for_the_fixes_and_screen_it_was_made_for():
    gnss = fixes(5, hdop=np.full(5, 2.0))
    q = assess(gnss, GnssConfig())
    # the latency and the sigma scales are not part of the screen: a solve varies them
    pos, _ = gnss_measurements(gnss, Config(gnss=GnssConfig(latency_s=0.2, pos_sigma_scale=2.0)),
                               [], quality=q)
    np.testing.assert_allclose(pos.sigma[0], [6.0, 6.0, 12.0])  # HDOP 2 x 1.5 m x 2
    with pytest.raises(ValueError, match="other"):
        gnss_measurements(gnss, Config(gnss=GnssConfig(uere_m=3.0)), [], quality=q)
    with pytest.raises(ValueError, match="other"):
        gnss_measurements(fixes(4), Config(), [], quality=q)


# ----------------------------------------------------------------------------- real logs

def _three_d(path):
    g = read_log(DATA + path).gnss
    return g, g.usable()


def test_dataflash_hdop_old_and_new_layouts():
    g, ok = _three_d("copter-3.3-log171.bin")  # old TimeMS layout: GPS.HDop, no GPA
    assert g.vdop is None
    assert 1.4 <= np.min(g.hdop[ok]) and np.max(g.hdop[ok]) <= 1.6
    assert np.nanmax(g.hdop[~ok]) == pytest.approx(99.99)  # before the first fix
    g, ok = _three_d("plane-4.2-no-imu.bin")  # TimeUS layout with GPA.VDop
    assert ok.all() and np.median(g.hdop) == pytest.approx(2.85, abs=0.02)
    assert np.median(g.vdop) == pytest.approx(3.3, abs=0.02)
    assert np.all(g.num_sats == 6)


def test_info_shows_hdop_and_satellites_of_the_3d_fixes():
    from insproc.inspect import format_summary, summarize

    summary = summarize(read_log(DATA + "copter-3.3-log171.bin"))
    fix = summary["gnss_fix"]
    assert fix["hdop_3d_fixes"] == {"min": 1.45, "median": 1.45, "max": 1.59}
    assert fix["satellites_3d_fixes"] == {"min": 9.0, "median": 10.0, "max": 10.0}
    assert fix["vdop_3d_fixes"] is None
    assert fix["quality_screen"]["few_satellites"] == fix["quality_screen"]["high_hdop"] == 0
    text = format_summary(summary)
    assert "HDOP (3D fixes): 1.45-1.59, median 1.45" in text
    assert "satellites (3D fixes): 9-10, median 10" in text and "VDOP" not in text


def test_tlog_and_ulog_dops():
    g, ok = _three_d("sitl-stationary.tlog")  # eph/epv are DOP x 100
    assert np.all(g.hdop[ok] == pytest.approx(1.21)) and np.all(g.vdop[ok] == pytest.approx(2.0))
    assert np.all(g.num_sats[ok] == 10)
    g, ok = _three_d("vtol-cubeorange-short.ulg")
    assert np.all((g.hdop >= 0.69) & (g.hdop <= 0.76)) and np.median(g.vdop) == \
        pytest.approx(1.51, abs=0.01)
    g, ok = _three_d("sitl-events.ulg")  # PX4's simulated receiver sends DOP 0: not given
    assert g.hdop is not None and np.isnan(g.hdop).all()


def test_csv_round_trip_keeps_hdop(tmp_path):
    from insproc.writers.csv_log import write_csv_log

    from .info_synthetic import gnss_rows, memory_gnss, memory_log

    rows = gnss_rows(duration_s=4.0)
    gnss = memory_gnss(rows)
    gnss.hdop = np.linspace(0.8, 3.0, len(gnss))
    gnss.hdop[3] = np.nan
    t = np.arange(0, 4.0, 0.01)
    log = memory_log(t, np.zeros((len(t), 3)), np.tile([0, 0, -9.8], (len(t), 1)), gnss=gnss)
    write_csv_log(log, tmp_path / "csv")
    back = read_log(tmp_path / "csv").gnss
    assert back.vdop is None
    np.testing.assert_allclose(back.hdop, np.round(gnss.hdop, 2), equal_nan=True)


# ------------------------------------------------------------------------- in the filter

STRETCH = (60.0, 110.0)  #: s: position noise 6 m (12 m down), velocity 0.4 m/s; HDOP 4


def _noisy_stretch_log(seed):
    rng = np.random.default_rng(seed)
    sim = simulate(drive(150.0), rng, gnss_sigma=(1.0, 1.0, 2.0))
    g = sim.log.gnss
    bad = (g.time_s >= STRETCH[0]) & (g.time_s < STRETCH[1])
    noise = np.random.default_rng(seed + 1)
    g.lla[bad] = _offset_lla(g.lla[bad], noise.normal(0, 1, (bad.sum(), 3)) * [6.0, 6.0, 12.0])
    g.vel_ned[bad] += noise.normal(0, 0.4, (bad.sum(), 3))
    g.pos_sigma_ned = g.vel_sigma_ned = None  # a receiver that reports only HDOP
    g.hdop = np.where(bad, 4.0, 1.0)
    return sim


def test_hdop_scaling_keeps_the_filter_consistent_through_a_noisy_stretch():
    err = {True: [], False: []}
    for seed in range(4):
        sim = _noisy_stretch_log(seed)
        for scaling in (True, False):
            cfg = config_for("industrial")
            cfg.gnss.dop_scaling = scaling
            run, sel, rows, _ = run_filter(sim, cfg)
            pos_err = errors(sim, run, sel, rows)[0]
            t = run.epoch_time_s[sel]
            inside = (t >= STRETCH[0]) & (t < STRETCH[1])
            err[scaling].append(np.sqrt(np.mean(np.sum(pos_err[inside, :2] ** 2, axis=1))))
            inn = run.innovations["gnss_pos"]
            m = (inn.time_s >= STRETCH[0]) & (inn.time_s < STRETCH[1])
            nis, rejected = float(np.mean(inn.nis[m])), int((~inn.accepted[m]).sum())
            if scaling:
                # the stretch's innovations are as large as the filter expects (3 dof)
                assert 2.4 < nis < 3.8 and rejected <= 2, (seed, nis, rejected)
            else:
                # fixed sigmas: far too confident; the gate throws most of the stretch away
                assert nis > 20 and rejected > m.sum() / 2, (seed, nis, rejected)
    # and the position over the stretch is better on average (the gate alone does not make up
    # for it: some fixes with 6 m errors still pass it when the sigma says 1.5 m)
    assert np.mean(err[True]) < 0.7 * np.mean(err[False]), err
