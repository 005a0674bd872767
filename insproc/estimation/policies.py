"""The filter's heuristics, named and switchable.

The core loop (:func:`insproc.estimation.ekf.run_forward`) is a textbook error-state EKF plus
four heuristics that real logs need; each is a switch here, on by default, and a ``[filter]``
key of the configuration (same name):

* ``shrink_horizontal_force``: the horizontal specific force that the dynamics matrix sees is
  shrunk towards zero where it is at the level of its own noise
  (:data:`.error_model.HORIZONTAL_FORCE_NOISE_M_S2`), so that the filter does not learn its
  heading from an accelerometer bias or tilt at rest (:func:`.error_model.propagate`).
* ``force_impulse``: a velocity correction also moves the low-passed specific force (a
  velocity step is an impulse of acceleration), so that it stays that of the corrected
  trajectory (:func:`.ekf._forward_epochs`).
* ``reacquire_widening``: a re-acquiring measurement (GNSS position, baro) rejected for longer
  than ``reacquire_after_s`` widens the position covariance to the residual and is tried
  again, instead of being rejected forever; ``vouching``: while GNSS velocity passes, GNSS
  position waits ``reacquire_vouched_after_s`` instead (a receiver jump, not INS drift).
* ``reacquire_rerun`` (pipeline level, :func:`insproc.pipeline._filter_and_smooth`): after a
  re-acquisition that followed an outage, the forward pass is repeated with the process noise
  over the outage raised to the drift it showed (:func:`.ekf.reacquisition_boosts`).
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, fields

#: the switches the compiled kernels read
KernelPolicies = namedtuple("KernelPolicies", ["shrink_horizontal_force", "force_impulse",
                                               "reacquire_widening"])


@dataclass(frozen=True)
class FilterPolicies:
    """Which heuristics a run uses (see the module docstring); all on by default."""

    shrink_horizontal_force: bool = True
    force_impulse: bool = True
    reacquire_widening: bool = True
    vouching: bool = True
    reacquire_rerun: bool = True

    @classmethod
    def from_config(cls, filter_config) -> FilterPolicies:
        """The policies of a :class:`insproc.config.FilterConfig` (its keys of the same
        names; a config without one keeps the default)."""
        return cls(**{f.name: bool(getattr(filter_config, f.name, f.default))
                      for f in fields(cls)})

    def kernel(self) -> KernelPolicies:
        return KernelPolicies(self.shrink_horizontal_force, self.force_impulse,
                              self.reacquire_widening)
