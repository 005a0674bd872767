"""The held-out self-test of noise identification (tuning.checked): the identified model
replaces the preset only when it predicts GNSS withheld over windows across the log better,
window by window; on the real copter, whose flip outage the identified model had made worse,
the default run must not drift further than the --tune off run."""

import types
from pathlib import Path

import numpy as np
import pytest

from insproc.config import load_config
from insproc.estimation import tuning
from insproc.pipeline import SolveOptions, solve
from insproc.readers import read_log

COPTER = Path(__file__).resolve().parents[1] / "sample_logs" / "copter-3.3-log171.bin"


def _scores(drift, nll):
    return {"windows": len(drift), "drift_m": float(np.mean(drift)),
            "window_drift_m": list(drift), "nll": float(np.mean(nll)), "window_nll": list(nll)}


def test_windows_cover_the_log_once_and_skip_the_users_outages():
    passes = tuning.self_test_windows(0.0, 400.0, 30.0)
    assert len(passes) == tuning.SELF_TEST_PHASES
    wins = sorted(w for p in passes for w in p)
    # back to back from one window after the start: every stretch is withheld exactly once
    assert wins[0] == (30.0, 30.0)
    assert all(b[0] == pytest.approx(a[0] + 30.0) for a, b in zip(wins, wins[1:]))
    assert wins[-1][0] + 30.0 <= 400.0
    busy = tuning.self_test_windows(0.0, 400.0, 30.0, busy=[(100.0, 30.0)])
    assert all(not (s < 130.0 and 100.0 < s + d) for p in busy for s, d in p)
    assert sum(map(len, busy)) < sum(map(len, passes))
    # a short log gets shorter windows, and none below the minimum
    short = tuning.self_test_windows(0.0, 70.0, 30.0)
    assert short and short[0][0][1] == pytest.approx(10.0)
    assert tuning.self_test_windows(0.0, 30.0, 30.0) == []


def test_verdict_takes_only_a_gain_that_holds_window_by_window():
    preset = _scores([17.0, 18.0, 20.0, 16.0, 19.0], [8.0, 8.2, 8.1, 8.3, 8.0])
    better = _scores([6.0, 7.0, 8.0, 5.0, 7.0], [4.0, 4.5, 4.2, 4.1, 4.4])
    ok, why = tuning.self_test_verdict({"preset": preset, "identified": better})
    assert ok, why
    # the copter's pattern: a little better on average, the ratio changing sign per window
    p = _scores([109.0, 475.0, 106.0, 186.0], [12.0, 104.0, 12.4, 29.4])
    t = _scores([249.0, 178.0, 128.0, 266.0], [30.1, 16.5, 11.4, 25.0])
    ok, why = tuning.self_test_verdict({"preset": p, "identified": t})
    assert not ok and "window by window" in why
    # smaller drift bought with overconfident sigmas (the Husky outage test's pattern)
    t = _scores([5.0, 6.0, 6.5], [13.0, 14.0, 15.0])
    ok, why = tuning.self_test_verdict({"preset": _scores([7.0, 8.0, 8.1], [8.0, 8.5, 9.0]),
                                        "identified": t})
    assert not ok and "error/sigma" in why
    # the same model twice is no evidence
    assert not tuning.self_test_verdict({"preset": preset, "identified": preset})[0]
    ok, why = tuning.self_test_verdict({"preset": _scores([1.0], [1.0]),
                                        "identified": _scores([0.5], [0.5])})
    assert not ok and "too short" in why


def test_checked_scores_both_runs_over_the_same_windows():
    seen = []

    def withheld(run, windows):
        seen.append((run[0], tuple(windows)))
        drift = 2.0 if run[0] == "identified" else 10.0
        return [{"samples": 5, "forward": {"horizontal_max_m": drift + 0.1 * i,
                                           "horizontal_end_m": drift,
                                           "sigma_h_end_m": drift}}
                for i, _ in enumerate(windows)]

    start = types.SimpleNamespace(time_s=0.0)
    report = tuning.checked(withheld, ("preset", None, start), ("identified", None, start),
                            400.0, 30.0)
    assert report["accepted"], report["verdict"]
    assert report["passes"] == tuning.SELF_TEST_PHASES and report["window_s"] == 30.0
    by_run = {name: [w for n, w in seen if n == name] for name in ("preset", "identified")}
    assert by_run["preset"] == by_run["identified"]
    assert report["scores"]["identified"]["drift_m"] < report["scores"]["preset"]["drift_m"]


def test_default_run_on_the_copter_is_no_worse_than_tune_off():
    # the outage over the end of the flight (30 s from 150 s after the first fix, as in
    # benchmarks/aiding_real_logs.py --start 105 --duration 30 --every 120): tuned without the
    # self-test it drifted 142 m forward against 121 m with the preset
    log = read_log(COPTER)
    t0 = float(log.gnss.time_s[log.gnss.usable()][0])
    outages = [(t0 + 105.0, 30.0, 120.0)]
    res = {tune: solve(log, load_config(preset="consumer", vehicle="multirotor"),
                       SolveOptions(gnss_outages=outages, tune=tune)) for tune in (False, True)}
    rows = {k: [r for r in v.stats["outage_drift"] if r.get("samples")] for k, v in res.items()}
    for label in ("forward", "smoothed"):
        off = np.mean([r[label]["horizontal_max_m"] for r in rows[False]])
        on = np.mean([r[label]["horizontal_max_m"] for r in rows[True]])
        assert on <= 1.02 * off, (label, on, off)
    st = res[True].stats["noise_model"]["self_test"]
    assert st["scores"] and st["verdict"]
