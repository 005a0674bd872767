"""The filter's heuristics, named and switchable.

The core loop (:func:`insproc.estimation.ekf.run_forward`) is a textbook error-state EKF plus
the heuristics that real logs need; each is a switch here, on by default, and a ``[filter]``
key of the configuration (same name):

* ``shrink_horizontal_force``: the horizontal specific force that the dynamics matrix sees is
  shrunk towards zero where it is at the level of its own noise
  (:data:`.error_model.HORIZONTAL_FORCE_NOISE_M_S2`), so that the filter does not learn its
  heading from an accelerometer bias or tilt at rest (:func:`.error_model.propagate`).
* ``force_impulse``: at rest (a ZUPT accepted within :data:`.ekf.REST_RECENT_S`) a velocity
  correction also moves the low-passed specific force (a velocity step is an impulse of
  acceleration), so that it stays that of the corrected trajectory, which the ZUPT pins to
  the truth: at rest the filter does not learn its heading from an uncorrected bias
  (tests/test_heading_at_rest.py). Not in motion: there the corrections carry the receiver's
  noise, and as impulses they were accelerations that did not happen, from which the filter
  learned a heading it did not have (a consumer IMU given its true model: yaw NEES 2.5 forward
  and 3.4 smoothed over 24 simulated drives, now 1.1 and 0.9, the smoothed yaw RMS 1.12 ->
  0.62 deg; tests/test_sigma_consistency.py).
* ``reacquire_widening``: a re-acquiring measurement (GNSS position, baro) rejected for longer
  than ``reacquire_after_s`` widens the position covariance to the residual and is tried
  again, instead of being rejected forever; ``vouching``: while GNSS velocity passes, GNSS
  position waits ``reacquire_vouched_after_s`` instead (a receiver jump, not INS drift).
* ``bias_decay`` (**off** by default): between updates the IMU bias corrections decay
  towards zero with their correlation times (``exp(-dt / tau)``, :func:`.ekf.decay_imu_bias`),
  as the error model's first-order Gauss-Markov biases do (``F = -1/tau``). On a simulated
  IMU, whose biases are such processes, it keeps the bias blocks consistent over outages long
  against tau (a consumer IMU through a 240 s outage: gyro-bias NEES 3.7 decayed, 5.1 held,
  99 % band 2.1-4.1; tests/test_bias_decay.py). A real IMU's bias is mostly a turn-on
  constant plus a slow part, which a zero-mean Gauss-Markov process at the preset's tau does
  not describe: decayed, the Husky rover's odometry and NHC NIS means and its ZUPT whiteness
  went from warn to fail (diagnose 15/16/16 -> 15/13/19). Held it stays until the bias
  model has a constant part of its own.
* ``reacquire_rerun`` (pipeline level, :func:`insproc.pipeline._filter_and_smooth`): after a
  re-acquisition that followed an outage, the forward pass is repeated with the process noise
  over the outage raised to the drift it showed (:func:`.ekf.reacquisition_boosts`).
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, fields

#: the switches the compiled kernels read
KernelPolicies = namedtuple("KernelPolicies", ["shrink_horizontal_force", "force_impulse",
                                               "reacquire_widening", "bias_decay"])


@dataclass(frozen=True)
class FilterPolicies:
    """Which heuristics a run uses (see the module docstring); all but ``bias_decay`` on by
    default."""

    shrink_horizontal_force: bool = True
    force_impulse: bool = True
    reacquire_widening: bool = True
    vouching: bool = True
    reacquire_rerun: bool = True
    bias_decay: bool = False

    @classmethod
    def from_config(cls, filter_config) -> FilterPolicies:
        """The policies of a :class:`insproc.config.FilterConfig` (its keys of the same
        names; a config without one keeps the default)."""
        return cls(**{f.name: bool(getattr(filter_config, f.name, f.default))
                      for f in fields(cls)})

    def kernel(self) -> KernelPolicies:
        return KernelPolicies(self.shrink_horizontal_force, self.force_impulse,
                              self.reacquire_widening, self.bias_decay)
