"""What the forward filter does at rest beyond the ZUPT/ZARU updates themselves.

* **Re-acquiring rest.** A ZUPT is only scheduled where the stationary detector found the
  IMU quiet and GNSS (and the odometer) slower than ``zupt_max_speed_m_s``
  (:func:`.aiding.stationary_updates`): two independent sensors say the vehicle stands. When
  its updates are nevertheless rejected for ZUPT_REACQUIRE_S in a row, the INS is what is
  wrong: a velocity error built up in motion (a touchdown the IMU did not record, an outage on
  a too-optimistic preset) that the filter's covariance does not hold, or an accelerometer bias
  learned from that error. The velocity covariance is then widened to the residual and the
  accelerometer-bias covariance to the rate at which the residual grew over the rejected run
  (a wrong bias shows as a ramp; a velocity step does not), and the update is tried again.
  Without this the filter never settles at rest again (PX4 SITL events log: 23 ZUPTs
  rejected after the touchdown).
* **Process noise at rest.** An IMU noisier than its preset makes the velocity wander between
  two ZUPTs more than the process noise says. Put into the ZUPT's measurement noise (as the
  floor once did), that wander is carried from update to update and the innovations are
  correlated; it is process noise, added to the velocity covariance over the rest periods
  (``ZeroVelocity.rest_accel_psd``, identified from the rest periods by
  :func:`.gnss_error_model.identify_rest_noise`).

Frames and units: body FRD, NED, SI.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..nav.attitude import quat_to_dcm
from .state_index import ERR_BA, ERR_VEL, NAV_QUAT

#: ZUPTs of one rest rejected for this long in a row (s) re-acquire (see the module docstring)
ZUPT_REACQUIRE_S = 0.6
#: successive ZUPTs further apart than this (s) belong to different rests
ZUPT_RUN_GAP_S = 0.5


@njit(cache=True)
def rejected_run_start(r, source, t, ok):
    """First row of the run of rejected rows of ``source[r]``'s measurement that ends at row
    ``r`` (rows of one source are consecutive and in time order; a run stops at an accepted
    row or at a gap longer than ZUPT_RUN_GAP_S)."""
    q = r
    while (q > 0 and source[q - 1] == source[r] and not ok[q - 1]
           and t[q] - t[q - 1] <= ZUPT_RUN_GAP_S):
        q -= 1
    return q


@njit(cache=True)
def widen_for_rest(P, p_prior, z, z_first, elapsed, nav):
    """Widen ``P`` (and the epoch's prior ``p_prior``, which the smoother reads) for a ZUPT
    re-acquisition: the velocity variances by the residual ``z`` (NED m/s) squared, the
    accelerometer-bias variances (body) by the rate at which the residual grew since the run's
    first rejection (``z_first``, ``elapsed`` s before), turned into the body frame."""
    rate = np.zeros(3)
    if elapsed > 0.0:
        for a in range(3):
            rate[a] = (z[a] - z_first[a]) / elapsed
    rate_b = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4]).T @ rate
    for a in range(3):
        grow_v, grow_b = z[a] * z[a], rate_b[a] * rate_b[a]
        P[ERR_VEL + a, ERR_VEL + a] += grow_v
        P[ERR_BA + a, ERR_BA + a] += grow_b
        p_prior[ERR_VEL + a, ERR_VEL + a] += grow_v
        p_prior[ERR_BA + a, ERR_BA + a] += grow_b


@njit(cache=True)
def add_rest_noise(P, psd_b, interval, nav):
    """Add ``psd_b`` (body-axis velocity random-walk PSD, m^2/s^3) over ``interval`` s to the
    velocity block of ``P``, turned into NED."""
    c = quat_to_dcm(nav[NAV_QUAT:NAV_QUAT + 4])
    for j in range(3):
        for k in range(3):
            s = 0.0
            for m in range(3):
                s += c[j, m] * psd_b[m] * c[k, m]
            P[ERR_VEL + j, ERR_VEL + k] += s * interval


def rest_noise_schedule(measurements, epoch_time_s: np.ndarray) -> np.ndarray:
    """(n_epochs, 3) body-axis velocity PSD to add over the interval ending at each epoch:
    each ZUPT's ``rest_accel_psd`` over its rests (from one update interval before a rest's
    first ZUPT to its last); zero elsewhere and without one."""
    out = np.zeros((len(epoch_time_s), 3))
    for m in measurements:
        psd = getattr(m, "rest_accel_psd", None)
        if psd is None or len(m) < 2:
            continue
        t = np.asarray(m.time_s, float)
        gaps = np.diff(t)
        step = float(np.median(gaps))
        cuts = np.flatnonzero(gaps > ZUPT_RUN_GAP_S)
        for a, b in zip(np.concatenate([[0], cuts + 1]), np.concatenate([cuts, [len(t) - 1]])):
            inside = (epoch_time_s > t[a] - step) & (epoch_time_s <= t[b])
            out[inside] += np.asarray(psd, float)
    return out
