"""insproc.chisquare gives scipy.stats.chi2's ppf and sf to the bit (it exists so that a solve
does not import scipy.stats), and a solve no longer imports scipy.stats through the modules
that used it for chi2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2 as scipy_chi2

from insproc.chisquare import chi2

DFS = [1, 2, 3, 4, 5, 6, 9, 15, 40, 180, 999, 0.5, 2.5, 0, -1, np.nan, np.inf]
QS = [0.0, 1e-12, 1e-4, 0.025, 0.05, 0.1, 0.5, 0.9, 0.95, 0.975, 0.99, 0.9999, 1 - 1e-12, 1.0,
      -0.1, 1.1, np.nan]
XS = [-np.inf, -1.0, 0.0, 1e-9, 0.1, 1.0, 3.84, 7.81, 11.34, 50.0, 400.0, 1e4, np.inf, np.nan]


@pytest.mark.parametrize("df", DFS)
def test_ppf_and_sf_equal_scipy_stats(df):
    with np.errstate(all="ignore"):
        for q in QS:  # scalars, as the gates call it
            got, want = chi2.ppf(q, df), scipy_chi2.ppf(q, df)
            assert type(got) is type(want) and np.array_equal(got, want, equal_nan=True), (q, df)
        np.testing.assert_array_equal(chi2.ppf(QS, df), scipy_chi2.ppf(QS, df))
        for x in XS:
            got, want = chi2.sf(x, df), scipy_chi2.sf(x, df)
            assert type(got) is type(want) and np.array_equal(got, want, equal_nan=True), (x, df)
        np.testing.assert_array_equal(chi2.sf(XS, df), scipy_chi2.sf(XS, df))


def test_broadcasting_equals_scipy_stats():
    q = np.array([[0.025], [0.975]])
    df = np.array([1, 3, 6, 60])
    np.testing.assert_array_equal(chi2.ppf(q, df), scipy_chi2.ppf(q, df))
    np.testing.assert_array_equal(chi2.ppf([0.025, 0.975], 30 * 3) / 30,
                                  scipy_chi2.ppf([0.025, 0.975], 30 * 3) / 30)
    np.testing.assert_array_equal(chi2.sf(np.arange(12.0).reshape(3, 4), [[1], [2], [3]]),
                                  scipy_chi2.sf(np.arange(12.0).reshape(3, 4), [[1], [2], [3]]))


def test_filter_and_writers_import_without_scipy_stats():
    code = ("import sys; import insproc.pipeline, insproc.writers.run, insproc.diagnostics, "
            "insproc.writers.report; print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr
