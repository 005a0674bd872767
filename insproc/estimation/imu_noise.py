"""IMU noise figures from data at rest: overlapping Allan deviation, its white-noise and
bias-instability fit, and the comparison with the configured noise model.

Units: rates in rad/s or m/s^2, densities in unit*sqrt(s), times in seconds.
"""

from __future__ import annotations

import math

import numpy as np

#: a window at least this long gets an Allan deviation fit, s
ALLAN_MIN_WINDOW_S = 60.0
#: measured noise that differs from the configured model by more than this factor is reported
PRESET_MISMATCH_FACTOR = 3.0


def allan_deviation(rate: np.ndarray, dt: float, points_per_decade: int = 10):
    """Overlapping Allan deviation of a rate signal sampled every ``dt`` seconds.

    ``rate``: (N,) or (N, k). Returns (tau (s), adev (len(tau),) or (len(tau), k)), with cluster
    times from one sample to a third of the record, log-spaced.
    """
    rate = np.asarray(rate, dtype=float)
    squeeze = rate.ndim == 1
    if squeeze:
        rate = rate[:, None]
    n = len(rate)
    theta = np.concatenate([np.zeros((1, rate.shape[1])), np.cumsum(rate - rate.mean(0), 0) * dt])
    m_max = max(1, n // 3)
    ms = np.unique(np.logspace(0, math.log10(m_max), int(points_per_decade * math.log10(m_max)) + 1)
                   .astype(int))
    adev = np.empty((len(ms), rate.shape[1]))
    for i, m in enumerate(ms):
        d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
        adev[i] = np.sqrt(np.mean(d * d, axis=0) / (2.0 * (m * dt) ** 2))
    tau = ms * dt
    return tau, (adev[:, 0] if squeeze else adev)


def fit_allan(tau: np.ndarray, adev: np.ndarray) -> tuple[float, float | None]:
    """White-noise density N (unit*sqrt(s)) and bias instability B (unit) from one Allan curve.

    N: median of adev*sqrt(tau) where the log-log slope is near -1/2 (white noise), else at the
    shortest tau. B: the curve's minimum divided by 0.664 (flicker floor); None when the curve
    is still falling at its longest tau (the record is too short to show it).
    """
    la, lt = np.log(adev), np.log(tau)
    slope = np.gradient(la, lt) if len(tau) > 2 else np.full(len(tau), -0.5)
    white = (slope > -0.75) & (slope < -0.3)
    white[len(tau) // 2:] = False  # the long-tau end is too noisy to fit
    vals = adev * np.sqrt(tau)
    n_white = float(np.median(vals[white])) if white.any() else float(vals[0])
    i_min = int(np.argmin(adev))
    b = float(adev[i_min] / 0.664) if i_min < len(tau) - 2 else None
    return n_white, b


def noise_figures(rate: np.ndarray, dt: float, duration: float):
    """White-noise density (unit*sqrt(s)) and bias instability (unit or None) of a stationary
    (N, 3) signal: Allan fit on long windows, sample std * sqrt(dt) otherwise."""
    density = float(np.sqrt(np.mean(rate.var(axis=0))) * math.sqrt(dt))
    if duration < ALLAN_MIN_WINDOW_S or len(rate) < 100:
        return density, None
    tau, adev = allan_deviation(rate, dt)
    fits = [fit_allan(tau, adev[:, k]) for k in range(rate.shape[1])]
    dens = float(np.sqrt(np.mean([f[0] ** 2 for f in fits])))
    bis = [f[1] for f in fits if f[1] is not None]
    return dens, (float(np.sqrt(np.mean(np.square(bis)))) if len(bis) == len(fits) else None)


def is_noise_comparison(text: str) -> bool:
    """Whether a warning is one of :func:`compare_noise`'s (for the gyro ARW or accel VRW)."""
    return text.startswith(("measured gyro ARW", "measured accel VRW", "no measurable gyro ARW",
                            "no measurable accel VRW"))


def compare_noise(name, measured, configured, unit_factor, unit, warnings):
    if measured is None or configured <= 0:
        return
    if measured < 1e-3 * configured:
        warnings.append(f"no measurable {name} at rest (noise-free simulation or coarse "
                        "quantization): the configured noise is kept")
        return
    ratio = measured / configured
    if ratio > PRESET_MISMATCH_FACTOR:
        warnings.append(f"measured {name} {measured * unit_factor:.3g} {unit} is {ratio:.1f}x the "
                        f"configured {configured * unit_factor:.3g} {unit}: the IMU preset looks "
                        "optimistic; choose a noisier --preset or set it in --config")
    elif ratio < 1.0 / PRESET_MISMATCH_FACTOR:
        warnings.append(f"measured {name} at rest {measured * unit_factor:.3g} {unit} is "
                        f"{1 / ratio:.1f}x below the configured {configured * unit_factor:.3g} "
                        f"{unit}: the preset may be pessimistic (vibration in motion can justify "
                        "it); consider a better --preset or --config")
