"""The time of each stage of a run in summary.json and the text summary (issue 11's speed
budget is reported per stage), and the compiled Kalman steps against their textbook forms."""

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from insproc.cli import cli
from insproc.estimation import kalman

SIM = Path(__file__).resolve().parents[1] / "sample_logs" / "sim-racetrack"


def test_stage_times_in_summary_json_and_text(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["solve", str(SIM), "-o", str(out), "--tune", "on"],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    stats = json.loads((out / "summary.json").read_text())["stats"]
    stages = stats["stage_wall_s"]
    for name in ("read", "alignment", "backward", "tuning", "forward", "smoother", "output",
                 "write", "other"):
        assert name in stages, stages
    assert list(stages)[0] == "read"
    assert all(v >= 0.0 for k, v in stages.items() if k != "other"), stages
    # the stages of the pipeline (all but reading and writing) add up to its wall time
    inner = sum(v for k, v in stages.items() if k not in ("read", "write"))
    assert inner == pytest.approx(stats["wall_s"], rel=1e-9)
    assert stats["noise_model"]["wall_s"] <= stages["tuning"]
    # the CPU time of the same stages (the figure to compare on a loaded machine)
    cpu = stats["stage_cpu_s"]
    assert list(cpu) == list(stages), (cpu, stages)
    assert all(v >= 0.0 for k, v in cpu.items() if k != "other"), cpu
    line = next(ln for ln in result.output.splitlines() if ln.startswith("time per stage: "))
    assert "read " in line and "tuning " in line and "forward " in line and "write " in line


def _random_case(rng, n=15, d=3):
    a = rng.normal(size=(n, n))
    P = a @ a.T + n * np.eye(n)
    H = rng.normal(size=(d, n)) * (rng.random((d, n)) < 0.3)
    H[:, :d] += np.eye(d)
    b = rng.normal(size=(d, d))
    R = b @ b.T + np.eye(d)
    return P, H, R


@pytest.mark.parametrize("d", [1, 2, 3])
def test_update_is_the_joseph_form(d):
    rng = np.random.default_rng(d)
    P, H, R = _random_case(rng, d=d)
    dx = rng.normal(size=15) * 0.1
    y = rng.normal(size=d)
    z = y - H @ dx
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    ikh = np.eye(15) - K @ H
    P_ref = ikh @ P @ ikh.T + K @ R @ K.T
    dx_ref = dx + K @ z
    nis_ref = z @ np.linalg.solve(S, z)
    P1, dx1 = P.copy(), dx.copy()
    nis, ok, z1, S1 = kalman.update(P1, dx1, y, H, R, 1e12)
    assert ok and nis == pytest.approx(nis_ref, rel=1e-12)
    np.testing.assert_allclose(z1, z, rtol=0, atol=1e-14)
    np.testing.assert_allclose(S1, S, rtol=1e-13)
    np.testing.assert_allclose(dx1, dx_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(P1, P_ref, rtol=0, atol=1e-11 * np.abs(P_ref).max())
    assert np.array_equal(P1, P1.T)
    # gated out: nothing changes
    P2, dx2 = P.copy(), dx.copy()
    nis2, ok2, _, _ = kalman.update(P2, dx2, y, H, R, 0.5 * nis_ref)
    assert not ok2 and nis2 == pytest.approx(nis_ref, rel=1e-12)
    assert np.array_equal(P2, P) and np.array_equal(dx2, dx)


def test_discretise_predict_matches_discretise_then_predict():
    rng = np.random.default_rng(7)
    P, _, _ = _random_case(rng)
    F = rng.normal(size=(15, 15)) * (rng.random((15, 15)) < 0.3)
    q = rng.random(15)
    eye = np.eye(15)
    phi_ref, qd = kalman.discretise(F, q, 0.05, eye)
    P_ref = P.copy()
    kalman.predict(P_ref, phi_ref, qd)
    P1 = P.copy()
    phi = kalman.discretise_predict(P1, F, q, 0.05, eye)
    np.testing.assert_array_equal(phi, phi_ref)
    np.testing.assert_allclose(P1, P_ref, rtol=0, atol=1e-12 * np.abs(P_ref).max())
