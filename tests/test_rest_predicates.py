"""The forward filter's two "at rest" tests, named apart (review leftover of session 6): a ZUPT
accepted at this epoch (``zupt_accepted_now``: the horizontal specific force zeroed) and a
ZUPT accepted within ``REST_RECENT_S`` (``_zupt_accepted_recently``: the force impulse's
condition, policies.py). The second, checked here at its edges."""

from collections import namedtuple

import numpy as np

from insproc.estimation import ekf
from insproc.estimation.aiding_residuals import BARO, ZUPT

Codes = namedtuple("Codes", ["code"])  # the field of ekf.Sources the test reads


def test_zupt_accepted_recently_is_within_rest_recent_s_of_a_zupt_only():
    src = Codes(code=np.array([BARO, ZUPT], np.int64))
    last_ok = np.array([10.0, 10.0])
    recent = ekf.REST_RECENT_S
    assert ekf._zupt_accepted_recently(10.0 + 0.5 * recent, src, last_ok)
    assert ekf._zupt_accepted_recently(10.0 + recent, src, last_ok)
    assert not ekf._zupt_accepted_recently(10.0 + 1.01 * recent, src, last_ok)
    # another source's recent update says nothing about rest
    last_ok = np.array([10.0, 5.0])
    assert not ekf._zupt_accepted_recently(10.5, src, last_ok)
