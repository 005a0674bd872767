"""Issue 12's speed changes give the numbers and the text of the code they replace, bit for
bit: compiled passes against the numpy / Python forms they stand in for, on random data with
the edge cases (NaN, infinities, signed zeros, odd block boundaries)."""

import numpy as np
import pytest

from insproc.estimation import stationary


def _numpy_moment_sums(rows, n, positions, ref):
    """The detector's former form: cumulative sums of the stacked deviations and squares."""
    def moments(a, b):
        d = rows(a, b) - ref
        return np.hstack([d, d * d])

    return stationary.cumulative_sums_at(moments, n, positions)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN and infinities in the data
@pytest.mark.parametrize("block", [1, 7, 64, 1 << 18])
def test_moment_sums_equal_the_cumulative_sums(monkeypatch, block):
    monkeypatch.setattr(stationary, "CUMSUM_BLOCK", block)
    rng = np.random.default_rng(block)
    n, k = 997, 6
    x = rng.normal(size=(n, k)) * rng.choice([1e-6, 1.0, 1e6], size=(n, k))
    x[rng.integers(0, n, 5), rng.integers(0, k, 5)] = np.nan
    x[3, 2], x[500, 4], x[501, 5] = np.inf, -np.inf, -0.0
    ref = np.median(x[::11], axis=0)
    rows = lambda a, b: x[a:b]  # noqa: E731
    positions = np.concatenate([rng.integers(0, n + 1, 200), [0, n, n, 5, 5]])
    want = _numpy_moment_sums(rows, n, positions, ref)
    got = stationary._moment_sums_at(rows, n, positions, ref)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    # the window statistics built on them, as the detector calls them
    med = np.median(x[::4], axis=0)
    mean, var = stationary.window_stats_rows(rows, n, 20, 5, med)
    assert mean.shape == (len(range(0, n - 20 + 1, 5)), k)
    starts = np.arange(0, n - 20 + 1, 5)
    c = _numpy_moment_sums(rows, n, np.concatenate([starts, starts + 20]), med)
    m = len(starts)
    np.testing.assert_array_equal(mean, (c[m:, :k] - c[:m, :k]) / 20)


def test_moment_sums_stop_at_the_last_position(monkeypatch):
    """Rows after the last position are not asked for, as cumulative_sums_at does not."""
    monkeypatch.setattr(stationary, "CUMSUM_BLOCK", 4)
    x = np.arange(30.0).reshape(10, 3)
    asked = []

    def rows(a, b):
        asked.append((a, b))
        return x[a:b]

    got = stationary._moment_sums_at(rows, 10, np.array([2, 6]), np.zeros(3))
    assert max(b for _, b in asked) == 6
    np.testing.assert_array_equal(got[1, :3], x[:6].sum(axis=0))
    np.testing.assert_array_equal(got[1, 3:], (x[:6] ** 2).sum(axis=0))
