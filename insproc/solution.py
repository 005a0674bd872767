"""What the estimator produces: navigation solutions and the record of every measurement update.

These are the only objects writers and diagnostics read, so they carry no reference to file
formats or to the filter's internals. Frames and units as everywhere (see :mod:`insproc`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class NavSolution:
    """Navigation states and their 1-sigma uncertainty at output epochs.

    ``lla``: lat (rad), lon (rad), ellipsoidal height (m). ``euler``: roll, pitch, yaw (rad).
    ``pos_cov_ned``: (N, 3, 3) position covariance in NED, m^2 (for map displays).
    ``extra``: further estimated states by name (e.g. ``accel_scale``), each (N, k), with
    ``extra_sigma`` alongside.
    """

    label: str  #: "forward" or "smoothed"
    time_s: np.ndarray
    lla: np.ndarray
    vel_ned: np.ndarray
    euler: np.ndarray
    pos_sigma_ned: np.ndarray
    vel_sigma_ned: np.ndarray
    euler_sigma: np.ndarray
    accel_bias: np.ndarray
    gyro_bias: np.ndarray
    accel_bias_sigma: np.ndarray
    gyro_bias_sigma: np.ndarray
    pos_cov_ned: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    extra_sigma: dict[str, np.ndarray] = field(default_factory=dict)
    extra_units: dict[str, str] = field(default_factory=dict)  #: SI unit per extra, "" if none

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass
class InnovationRecord:
    """Every update attempted for one measurement type, accepted or gated out.

    ``innovation`` is measurement minus prediction, (M, d); ``innovation_cov`` its predicted
    covariance S, (M, d, d); ``nis`` the normalized innovation squared; ``accepted`` whether the
    update passed the chi-square gate and was applied.
    """

    name: str
    components: list[str]
    unit: str
    time_s: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray

    @property
    def dim(self) -> int:
        return self.innovation.shape[1]

    def __len__(self) -> int:
        return len(self.time_s)


@dataclass
class RunResult:
    """One ``solve`` run: forward and (optionally) smoothed solutions, innovations, statistics."""

    forward: NavSolution
    smoothed: NavSolution | None
    innovations: dict[str, InnovationRecord]
    stats: dict = field(default_factory=dict)
    alignment: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def best(self) -> NavSolution:
        return self.smoothed if self.smoothed is not None else self.forward
