"""Every index of the filter's three vector spaces, and the layout of one run's error state.

1. The **navigation state** (nominal, :mod:`insproc.nav.strapdown`), length ``NAV_SIZE``::

       NAV_LAT NAV_LON NAV_H | NAV_VEL + 0..2 (N, E, D m/s) | NAV_QUAT + 0..3 (scalar first)

2. The **IMU corrections** (nominal estimates removed from the raw increments), length
   ``IMU_CORR_SIZE``: accelerometer bias ``CORR_BA`` (m/s^2), gyro bias ``CORR_BG`` (rad/s),
   accelerometer scale factor ``CORR_SA`` and gyro scale factor ``CORR_SG`` (dimensionless),
   three axes each. Corrected increment = (raw - b dt) / (1 + s).

3. The **error state** (estimate minus truth): position ``ERR_POS`` (NED m), velocity
   ``ERR_VEL`` (NED m/s), attitude ``ERR_ATT`` (psi, rad, nav frame), the bias errors
   ``ERR_BA``/``ERR_BG``, optionally the scale-factor errors ``ERR_SA``/``ERR_SG``, then the
   auxiliary states of the aiding sensors from :attr:`StateLayout.aux_offset` on. The IMU
   correction ``CORR_X + j`` has its error state at ``ERR_X + j``.

The **process-noise vector** (:func:`insproc.estimation.error_model.noise_vector`) is indexed by
``NOISE_*`` (names in :data:`NOISE_NAMES`), the aux states' pairs by :func:`noise_aux_inv_tau`
and :func:`noise_aux_psd`.

numba folds these module-level integers into the compiled kernels: they cost nothing.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field

from numba import njit

from ..nav.strapdown import NAV_H, NAV_LAT, NAV_LON, NAV_QUAT, NAV_SIZE, NAV_VEL  # noqa: F401

# --- IMU corrections -------------------------------------------------------------------------
CORR_BA, CORR_BG, CORR_SA, CORR_SG = 0, 3, 6, 9
IMU_CORR_SIZE = 12

# --- error state -----------------------------------------------------------------------------
ERR_POS, ERR_VEL, ERR_ATT, ERR_BA, ERR_BG, ERR_SA, ERR_SG = 0, 3, 6, 9, 12, 15, 18
#: position, velocity, attitude and the two biases: always estimated
N_CORE = 15
#: the scale-factor block (accelerometer and gyro, 3 each), when estimated
N_SCALE = 6
POS, VEL, ATT = slice(ERR_POS, ERR_POS + 3), slice(ERR_VEL, ERR_VEL + 3), slice(ERR_ATT, ERR_ATT + 3)
BA, BG = slice(ERR_BA, ERR_BA + 3), slice(ERR_BG, ERR_BG + 3)
SA, SG = slice(ERR_SA, ERR_SA + 3), slice(ERR_SG, ERR_SG + 3)

# --- the epoch's motion (what the filter loop hands the measurement kernels) ----------------
#: corrected body rate (rad/s, body FRD, 3) and NED acceleration (m/s^2, 3)
MOTION_RATE, MOTION_ACCEL, MOTION_SIZE = 0, 3, 6

# --- process-noise parameters ----------------------------------------------------------------
#: first of three entries, one per body axis (x, y, z): white-noise and bias driving densities
#: are per sensor axis (real IMUs on vibrating vehicles are not isotropic)
NOISE_VRW2, NOISE_ARW2, NOISE_BA_PSD, NOISE_BG_PSD = 0, 3, 6, 9
NOISE_BA_INV_TAU, NOISE_BG_INV_TAU = 12, 13
#: first of the aux states' (1/tau, psd) pairs
NOISE_AUX = 14
NOISE_NAMES = tuple(f"{what} {axis}" for what in (
    "accel_vrw^2 (m/s)^2/s", "gyro_arw^2 rad^2/s", "accel_bias_psd (m/s^2)^2/s",
    "gyro_bias_psd (rad/s)^2/s") for axis in "xyz") + ("1/accel_bias_tau 1/s",
                                                        "1/gyro_bias_tau 1/s")


@njit(cache=True)
def noise_aux_inv_tau(i):
    """Index in the noise vector of 1/tau of aux state ``i`` (0 = first aux state)."""
    return NOISE_AUX + 2 * i


@njit(cache=True)
def noise_aux_psd(i):
    """Index in the noise vector of the driving PSD of aux state ``i``."""
    return NOISE_AUX + 2 * i + 1


#: what the compiled kernels know of a layout: total size, first aux index, scale factors on
KernelLayout = namedtuple("KernelLayout", ["n_states", "aux_offset", "scale_factors"])


@dataclass
class AuxState:
    """One scalar auxiliary error state of an aiding sensor (e.g. a barometer bias)."""

    name: str
    sigma0: float  #: initial 1-sigma
    tau_s: float  #: correlation time; inf for a random walk
    psd: float  #: driving noise power spectral density, unit^2/s
    unit: str = ""  #: SI unit of the state ("" for dimensionless), for the output columns


@dataclass
class StateLayout:
    """Which error states a run estimates, and where they sit in the state vector."""

    scale_factors: bool = False
    aux: list[AuxState] = field(default_factory=list)

    @property
    def n_imu(self) -> int:
        """Number of INS and IMU-error states; the aux states start here."""
        return N_CORE + (N_SCALE if self.scale_factors else 0)

    @property
    def aux_offset(self) -> int:
        return self.n_imu

    @property
    def size(self) -> int:
        return self.n_imu + len(self.aux)

    def aux_index(self, name: str) -> int:
        """Error-state index of the aux state called ``name``."""
        for i, a in enumerate(self.aux):
            if a.name == name:
                return self.aux_offset + i
        raise KeyError(name)

    def blocks(self) -> dict[str, slice]:
        """The blocks present in this layout, by name, in state order."""
        out = {"position": POS, "velocity": VEL, "attitude": ATT, "accel_bias": BA,
               "gyro_bias": BG}
        if self.scale_factors:
            out.update(accel_scale=SA, gyro_scale=SG)
        for i, a in enumerate(self.aux):
            out[a.name] = slice(self.aux_offset + i, self.aux_offset + i + 1)
        return out

    def noise_names(self) -> list[str]:
        """Names of the entries of the process-noise vector of this layout."""
        names = list(NOISE_NAMES)
        for a in self.aux:
            names += [f"1/{a.name}_tau 1/s", f"{a.name}_psd"]
        return names

    def kernel(self) -> KernelLayout:
        """The layout as the compiled kernels take it."""
        return KernelLayout(self.size, self.aux_offset, self.scale_factors)
