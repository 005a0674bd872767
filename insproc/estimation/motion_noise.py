"""White noise of the IMU in operation: what the rest period cannot show.

Before arming, a multirotor's IMU sees no vibration; with the motors running it does (on the
sample ArduPilot copter the accelerometers' white noise in calm hover is 4-5x the figure before
arming, the gyros' 1.6-2x, and more in manoeuvres). The noise identification
(:mod:`insproc.estimation.tuning`) takes the rest period's figure as the floor of the white
noise; this module measures the noise in operation, which bounds it from above: a likelihood
that wants white noise far beyond what the sensors show in operation is absorbing something
else (GNSS errors correlated in time, a latency, a lever arm), and the white-noise parameters
must not take it.

The measure: in windows of ``window_s`` outside the rest period, the robust scatter (median
absolute deviation) of the second differences of the sampled rates, per axis; for white noise
of standard deviation s per sample the second differences have variance 6 s^2, while a smooth
motion's second differences are of order (rate change per sample)^2, small at rest and in
cruise. The windows' figures are combined by their upper quartile (:data:`QUANTILE`): the
operating noise of the busier half of the log (rest periods the detector did not flag, a parked
stretch, pull the median towards the rest figure) without its most violent seconds (a flip is
motion rather than noise). Densities are s sqrt(dt), in the units
of :func:`insproc.estimation.tuning.rest_noise_per_axis`.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import DEG, SQRT_HOUR
from ..sanity import GAP_FACTOR

#: length of one window, s
WINDOW_S = 2.0
#: fewest windows outside the rest period for a figure (else None: the log cannot show it)
MIN_WINDOWS = 5
#: the white noise identified stays below this factor on the operating figure: the upper
#: quartile of 2 s windows still leaves out the manoeuvres, and at a low IMU rate the
#: strapdown's own errors in them (coning, a filtered sensor's lag) are process noise too (on
#: the sample copter the likelihood takes the gyros to 1.2x and the accelerometers to 0.6x
#: their operating figures)
CEILING_FACTOR = 2.0
#: quantile of the windows' figures taken (see the module docstring)
QUANTILE = 0.75
#: windows measured at most (spread evenly over the stretch)
MAX_WINDOWS = 100
#: the MAD of a Gaussian sample is 0.6745 sigma
MAD_TO_SIGMA = 1.0 / 0.6744897501960817


def in_motion_noise_per_axis(imu, t0: float, t1: float, rest=None,
                             window_s: float = WINDOW_S) -> dict | None:
    """Per-axis white-noise densities of the gyros (deg/sqrt(h)) and accelerometers
    (m/s/sqrt(h)) between ``t0`` and ``t1`` (s), leaving out the windows that overlap the rest
    period ``rest`` (start_s, end_s); None with fewer than :data:`MIN_WINDOWS` windows."""
    i0 = int(np.searchsorted(imu.time_s, t0, "left"))
    i1 = int(np.searchsorted(imu.time_s, t1, "right"))
    if i1 - i0 < 10:
        return None
    t = imu.time_s[i0:i1]
    dt = float(np.median(np.diff(t)))
    n = int(round(window_s / dt)) if dt > 0 else 0
    if n < 8:
        return None
    w = (i1 - i0) // n
    if w < MIN_WINDOWS:
        return None
    starts, ends = t[0:w * n:n], t[n - 1:w * n:n]
    keep = np.ones(w, bool)
    if rest is not None:
        keep &= ~((starts <= rest[1]) & (ends >= rest[0]))
    # a window across a logging gap (as sanity.find_gaps counts one) holds a step, not noise
    gaps = np.diff(t[:w * n]) > GAP_FACTOR * dt
    keep &= ~np.add.reduceat(np.concatenate([gaps, [False]]), np.arange(0, w * n, n)).astype(bool)
    if keep.sum() < MIN_WINDOWS:
        return None
    # at most MAX_WINDOWS of them, spread evenly over the stretch (a 400 Hz log's 600 s would
    # cost 0.18 CPU-s whole; the quartile of 100 windows is as good)
    chosen = np.flatnonzero(keep)
    chosen = chosen[np.unique(np.linspace(0, len(chosen) - 1, min(len(chosen), MAX_WINDOWS))
                              .round().astype(int))]
    rates = [imu.rates(slice(i0 + k * n, i0 + (k + 1) * n)) for k in chosen]
    out = {"windows": int(len(chosen)), "window_s": window_s}
    for key, x, unit in (("gyro_arw_deg_sqrt_h", np.stack([r[0] for r in rates]),
                          SQRT_HOUR / DEG),
                         ("accel_vrw_m_s_sqrt_h", np.stack([r[1] for r in rates]), SQRT_HOUR)):
        d2 = np.diff(x, 2, axis=1)
        mad = np.median(np.abs(d2 - np.median(d2, axis=1, keepdims=True)), axis=1)
        per_window = MAD_TO_SIGMA * mad / math.sqrt(6.0) * math.sqrt(dt) * unit
        out[key] = [float(v) for v in np.quantile(per_window, QUANTILE, axis=0)]
    return out


def ceilings(in_motion: dict | None, params, unit_factor) -> dict:
    """Index -> ceiling (SI) of the white-noise parameters among ``params`` (objects with
    ``attr`` "gyro_arw" or "accel_vrw"; ``unit_factor(p)``: SI value times it is the value in
    the units of ``in_motion``): :data:`CEILING_FACTOR` times the operating figure."""
    if not in_motion:
        return {}
    keys = {"gyro_arw": "gyro_arw_deg_sqrt_h", "accel_vrw": "accel_vrw_m_s_sqrt_h"}
    return {i: CEILING_FACTOR * rms(in_motion[keys[p.attr]]) / unit_factor(p)
            for i, p in enumerate(params) if p.attr in keys}


def describe(in_motion: dict) -> str:
    """One line for the summary: the per-axis figures and what bounds the identified noise."""
    g = "/".join(f"{v:.3g}" for v in in_motion["gyro_arw_deg_sqrt_h"])
    a = "/".join(f"{v:.3g}" for v in in_motion["accel_vrw_m_s_sqrt_h"])
    return (f"gyro x/y/z {g} deg/sqrt(h), accel {a} m/s/sqrt(h) ({in_motion['windows']} "
            f"windows of {in_motion['window_s']:g} s outside the rest period); the identified "
            f"white noise stays below {CEILING_FACTOR:g}x their root mean square")


def rms(per_axis) -> float:
    """Root mean square over the axes (the scalar density of :class:`insproc.config.ImuModel`,
    whose axis factors have root mean square 1)."""
    return float(np.sqrt(np.mean(np.square(per_axis))))
