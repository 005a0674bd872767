"""The measurement registry: every measurement type, by its code, with its residual kernel.

A measurement type is one class (a :class:`Measurement` subclass that holds the samples and the
per-instance constants) and one compiled residual kernel, both in the same module
(:mod:`.measurements` for GNSS, :mod:`.aiding_residuals` for the aiding sensors), registered
together with :func:`register`. The filter looks a measurement's kernel up by the code
(:func:`insproc.estimation.measurements.residual_kernel`); a code that nobody registered is an
error (:func:`check_registered`), never a fall-through to some other residual.

Per instance, not per type: the constants (``params``: lever arm, mounting, declination...), the
error-state indices of the instance's own states (``states``), the gate probability
(``gate_probability``, None: the run's) and the name (two sources of one type, e.g. two GNSS
receivers, need two names), so two sources of one type can differ in all of them.

Every kernel has the signature ``(val, sig, dt_meas, params, states, nav, motion, corr, aux,
lay, earth_rate) -> (y, H, R)`` with ``y = predicted - measured``, ``H`` its Jacobian over the
error state (estimate minus truth) and ``R`` the noise covariance, so that ``y ≈ H dx - noise``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InsprocError
from ..nav.earth import OMEGA_IE
from .state_index import IMU_CORR_SIZE, MOTION_SIZE, N_CORE, N_SCALE, KernelLayout, StateLayout

#: length of a measurement's float constants (``params``) and of its error-state references
#: (``states``, integers, -1 where a state is not estimated)
N_PARAMS = 8
N_STATE_REFS = 4


@dataclass(frozen=True)
class MeasurementType:
    """One registered type: its code, class and compiled residual kernel."""

    code: int
    cls: type
    kernel: object


#: code -> MeasurementType, filled by :func:`register` as the type modules are imported
REGISTRY: dict[int, MeasurementType] = {}


def register(code: int, kernel):
    """Class decorator: register the class as measurement type ``code`` with ``kernel``."""
    def wrap(cls):
        if code in REGISTRY and REGISTRY[code].cls.__name__ != cls.__name__:
            raise ValueError(f"measurement code {code} registered twice: "
                             f"{REGISTRY[code].cls.__name__} and {cls.__name__}")
        cls.code = code
        cls.kernel = staticmethod(kernel)
        REGISTRY[code] = MeasurementType(code, cls, kernel)
        return cls
    return wrap


def check_registered(measurements) -> None:
    """Raise InsprocError for a measurement whose code no type registered, or for two
    measurements with one name (their innovations would be mixed up)."""
    names = set()
    for m in measurements:
        if m.code not in REGISTRY or not isinstance(m, REGISTRY[m.code].cls):
            raise InsprocError(f"measurement {m.name!r} has code {m.code}, which no registered "
                               f"measurement type ({sorted(REGISTRY)}) has")
        if m.name in names:
            raise InsprocError(f"two measurement sources are named {m.name!r}; give each "
                               "source of one type its own name")
        names.add(m.name)


def kernel_layout(n_states, aux) -> KernelLayout:
    """The kernels' layout from a :class:`StateLayout`, or from a state count and the aux
    values (scale factors are then present when the IMU block is 21 states long)."""
    if isinstance(n_states, StateLayout):
        return n_states.kernel()
    n_imu = int(n_states) - len(aux)
    return KernelLayout(int(n_states), n_imu, n_imu == N_CORE + N_SCALE)


class Measurement:
    """Base: samples at ``time_s`` with per-sample 1-sigma ``sigma`` (M, dim).

    ``code`` (set by :func:`register`) selects the compiled residual kernel; ``params`` are the
    instance's constants (up to :data:`N_PARAMS` numbers, e.g. a lever arm) and ``states`` the
    error-state indices of its estimated states (:data:`N_STATE_REFS` integers, -1: none).
    ``name`` and ``gate_probability`` may be given per instance.
    """

    name = "measurement"
    components: list[str] = []
    unit = ""
    code = -1
    #: re-acquire after a long run of rejections (see insproc.estimation.ekf); the
    #: measurement's components are positions along the position states from this index on
    #: (0: north, east, down; 2: down only), whose covariance (and their velocities') is widened
    reacquire = False
    reacquire_state = 0
    #: a ZUPT's re-acquisition wait, s (0: none; see :mod:`.rest_updates`)
    rest_reacquire_s = 0.0
    #: name of a measurement whose acceptance makes the re-acquisition wait longer
    vouched_by: str | None = None
    #: chi-square gate probability of this source; None: the run's
    gate_probability: float | None = None

    def __init__(self, time_s: np.ndarray, values: np.ndarray, sigma: np.ndarray):
        self.time_s = np.asarray(time_s, dtype=float)
        self.values = np.asarray(values, dtype=float)
        self.sigma = np.asarray(sigma, dtype=float)

    def configured(self, name: str | None = None, gate_probability: float | None = None):
        """This source with its own name and/or gate probability; returns ``self``."""
        if name is not None:
            self.name = name
        if gate_probability is not None:
            if not 0.0 < gate_probability < 1.0:
                raise InsprocError(f"gate probability of {self.name} must be in (0, 1), got "
                                   f"{gate_probability}")
            self.gate_probability = float(gate_probability)
        return self

    @property
    def dim(self) -> int:
        return self.values.shape[1]

    @property
    def params(self) -> np.ndarray:
        return np.zeros(N_PARAMS)

    @property
    def states(self) -> np.ndarray:
        return np.full(N_STATE_REFS, -1, np.int64)

    def __len__(self) -> int:
        return len(self.time_s)

    def residual(self, j: int, nav: np.ndarray, motion: np.ndarray, t_epoch: float,
                 n_states, corr: np.ndarray | None = None, aux: np.ndarray | None = None,
                 earth_rate: float = OMEGA_IE):
        """(y, H, R) for sample ``j`` given the nominal state at ``t_epoch``; ``motion`` is
        the corrected body rate (rad/s, body FRD) of the last IMU interval and, optionally, the
        NED acceleration (m/s^2) at the epoch (3 or 6 numbers), ``corr`` the IMU corrections
        and ``aux`` the auxiliary state values (zeros when not given); ``earth_rate`` the
        Earth's rotation rate of the run (rad/s). ``n_states``: the run's StateLayout, or its
        size (see :func:`kernel_layout`). Calls this type's own kernel."""
        m6 = np.zeros(MOTION_SIZE)
        m6[:len(motion)] = motion
        val = np.zeros(3)
        sig = np.ones(3)
        val[:self.values.shape[1]] = self.values[j]
        sig[:self.dim] = self.sigma[j]
        corr = np.zeros(IMU_CORR_SIZE) if corr is None else np.asarray(corr, dtype=float)
        aux = np.zeros(0) if aux is None else np.asarray(aux, dtype=float)
        if self.code not in REGISTRY:
            raise InsprocError(f"measurement {self.name!r}: code {self.code} is not registered")
        return REGISTRY[self.code].kernel(val, sig, self.time_s[j] - t_epoch, self.params,
                                          self.states, nav, m6, corr, aux,
                                          kernel_layout(n_states, aux), float(earth_rate))
