"""Configuration: IMU-grade presets, measurement defaults, TOML loading.

Everything is a plain dataclass in SI units. A TOML file uses the user-facing units named in its
keys (degrees, deg/sqrt(h), mg, ...) and is converted here, so the rest of the code only sees SI:

    preset = "consumer"          # consumer | industrial | tactical | navigation

    [imu]
    gyro_arw_deg_sqrt_h = 0.6
    accel_vrw_m_s_sqrt_h = 0.06
    gyro_bias_sigma_deg_h = 200
    gyro_bias_tau_s = 300        # inf (or omit) for a random walk
    accel_bias_sigma_mg = 10
    accel_bias_tau_s = 600
    estimate_scale_factors = false

    [gnss]
    pos_sigma_m = [1.5, 1.5, 3.0]
    vel_sigma_m_s = [0.1, 0.1, 0.2]
    lever_arm_m = [0.0, 0.0, 0.0]
    latency_s = 0.0              # GNSS fixes describe the antenna at stamp - latency
    latency_state = false        # refine the latency as a filter state
    lever_arm_state = false      # estimate the lever arm as filter states
    min_satellites = 5           # fixes from fewer satellites are not used (0: no check)
    max_hdop = 5.0               # fixes with a larger HDOP are not used (inf: no check)
    uere_m = 1.5                 # without receiver accuracies: horizontal sigma = HDOP * uere_m

    [filter]
    gate_probability = 0.9999
    output_rate_hz = 10

    [aiding]
    vehicle = "car"              # generic | car | rover | multirotor | fixed-wing | pedestrian
    baro_sigma_m = 0.5
    nhc = true
    mount_yaw_deg = 0.0
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InsprocError
from .sanity import GAP_FACTOR

DEG = math.pi / 180.0
G0 = 9.80665
SQRT_HOUR = 60.0  # sqrt(3600 s)


@dataclass
class ImuModel:
    """Stochastic error model of an IMU, SI units.

    Biases are first-order Gauss-Markov processes with steady-state sigma ``*_bias_sigma`` and
    correlation time ``*_bias_tau_s``; an infinite time constant makes them random walks whose
    driving density is ``*_bias_rw`` instead. Scale factors (dimensionless) are random constants.
    """

    gyro_arw: float  #: angle random walk, rad/sqrt(s)
    accel_vrw: float  #: velocity random walk, m/s/sqrt(s)
    gyro_bias_sigma: float  #: initial (and steady-state) gyro bias sigma, rad/s
    accel_bias_sigma: float  #: initial (and steady-state) accelerometer bias sigma, m/s^2
    gyro_bias_tau_s: float = 300.0
    accel_bias_tau_s: float = 600.0
    gyro_bias_rw: float = 0.0  #: rad/s/sqrt(s), used when gyro_bias_tau_s is infinite
    accel_bias_rw: float = 0.0  #: m/s^2/sqrt(s), used when accel_bias_tau_s is infinite
    gyro_scale_sigma: float = 5e-3
    accel_scale_sigma: float = 5e-3
    estimate_scale_factors: bool = False
    #: white-noise density per body axis (x, y, z) as factors on ``gyro_arw`` / ``accel_vrw``,
    #: whose root mean square over the axes is 1 (so the scalars stay the axes' RMS density);
    #: a car's yaw gyro can be ten times quieter than its roll and pitch gyros. Measured on
    #: the rest period by noise identification (insproc.estimation.tuning), else isotropic
    gyro_arw_axis_factors: tuple = (1.0, 1.0, 1.0)
    accel_vrw_axis_factors: tuple = (1.0, 1.0, 1.0)
    #: bias sigma (or random-walk density) per body axis (x, y, z) as factors on
    #: ``*_bias_sigma`` / ``*_bias_rw`` (``[imu] gyro_bias_axis_factors`` in a TOML file), e.g.
    #: a z gyro of another make than x and y; isotropic unless given
    gyro_bias_axis_factors: tuple = (1.0, 1.0, 1.0)
    accel_bias_axis_factors: tuple = (1.0, 1.0, 1.0)

    def gyro_bias_driving_psd(self) -> np.ndarray:
        """Power spectral density of the white noise driving the gyro bias per body axis,
        (rad/s)^2/s."""
        return _bias_driving_psd(self.gyro_bias_sigma, self.gyro_bias_tau_s,
                                 self.gyro_bias_rw) * np.asarray(self.gyro_bias_axis_factors) ** 2

    def accel_bias_driving_psd(self) -> np.ndarray:
        """Power spectral density of the white noise driving the accel bias per body axis,
        (m/s^2)^2/s."""
        return (_bias_driving_psd(self.accel_bias_sigma, self.accel_bias_tau_s,
                                  self.accel_bias_rw)
                * np.asarray(self.accel_bias_axis_factors) ** 2)


def _bias_driving_psd(sigma: float, tau: float, rw: float) -> float:
    if math.isinf(tau):
        return rw * rw
    return 2.0 * sigma * sigma / tau


def _preset(arw_deg_sqrt_h, vrw_m_s_sqrt_h, gyro_bias_deg_h, accel_bias_mg, gtau, atau):
    return ImuModel(
        gyro_arw=arw_deg_sqrt_h * DEG / SQRT_HOUR,
        accel_vrw=vrw_m_s_sqrt_h / SQRT_HOUR,
        gyro_bias_sigma=gyro_bias_deg_h * DEG / 3600.0,
        accel_bias_sigma=accel_bias_mg * 1e-3 * G0,
        gyro_bias_tau_s=gtau,
        accel_bias_tau_s=atau,
    )


#: Named IMU grades. Consumer is a flight-controller MEMS IMU as mounted on a vibrating vehicle
#: (noise densities several times the datasheet's); the others follow typical datasheets.
IMU_PRESETS: dict[str, ImuModel] = {
    "consumer": _preset(0.6, 0.06, 360.0, 20.0, 300.0, 600.0),
    "industrial": _preset(0.15, 0.03, 10.0, 2.0, 600.0, 1200.0),
    "tactical": _preset(0.05, 0.02, 1.0, 0.3, 1800.0, 3600.0),
    "navigation": _preset(0.002, 0.003, 0.01, 0.025, 3600.0, 3600.0),
}


@dataclass
class GnssConfig:
    """GNSS measurement settings and the quality screen applied to each fix.

    Sigma of each fix and axis, first that applies: the receiver's accuracy field (floored at
    ``min_pos_sigma_m`` / ``min_vel_sigma_m_s``); with ``dop_scaling`` and a reported HDOP,
    ``uere_m`` times the dilution of precision (never below HDOP 1, see
    :mod:`insproc.estimation.gnss_quality`); otherwise ``pos_sigma_m`` / ``vel_sigma_m_s``.
    Fixes without a 3D fix, from fewer than ``min_satellites`` satellites or with an HDOP above
    ``max_hdop`` are not used (counted in ``summary.json`` under ``stats.gnss_quality``).
    """

    pos_sigma_m: np.ndarray = field(default_factory=lambda: np.array([1.5, 1.5, 3.0]))
    vel_sigma_m_s: np.ndarray = field(default_factory=lambda: np.array([0.15, 0.15, 0.25]))
    lever_arm_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: antenna in body FRD
    #: take the lever arm from the log's autopilot parameters when it has them (cleared when
    #: the user gives one: --lever-arm or [gnss] lever_arm_m)
    lever_arm_from_log: bool = True
    use_velocity: bool = True
    #: how late the GNSS time stamps are: a fix stamped t describes the antenna at t - latency, s
    latency_s: float = 0.0
    #: take the latency from the GNSS delay the log's onboard estimator was configured with
    #: when it has one (cleared when the user gives one: --gnss-latency or [gnss] latency_s)
    latency_from_log: bool = True
    #: estimate the latency from the log with a first forward pass (velocity changes against
    #: the accelerometers); with ``latency_state`` the filter then refines it
    estimate_latency: bool = False
    #: estimate a GNSS delay offset (on top of latency_s) as a filter state, random constant
    latency_state: bool = False
    latency_state_sigma_s: float = 0.05  #: its prior 1-sigma around latency_s, s
    #: estimate the antenna lever arm (offset from lever_arm_m) as three filter states
    lever_arm_state: bool = False
    lever_arm_state_sigma_m: float = 0.3  #: their prior 1-sigma per axis, m
    #: model the receiver's position error as white noise plus a slowly varying part (three
    #: first-order Gauss-Markov states): real GNSS errors (multipath, atmosphere, orbits) are
    #: correlated over minutes, and treating them as white makes the filter average them down
    #: as if independent, i.e. overconfident
    correlated_errors: bool = False
    correlated_fraction: float = 0.8  #: share of each fix's variance that is slowly varying
    correlation_time_s: float = 120.0  #: its correlation time, s
    #: identify the white and slowly varying shares of the receiver's position error and its
    #: correlation time from the log (insproc.estimation.gnss_error_model), and turn the
    #: correlated-error states on with them when the slow share is significant (unless
    #: correlated_errors, correlated_fraction or correlation_time_s are set in the file)
    identify_errors: bool = True
    #: the correlated-error states' 1-sigma per NED axis, m (None: correlated_fraction of the
    #: receiver's median sigma); set by the identification
    correlated_sigma_m: np.ndarray | None = None
    #: factor per NED axis on the receiver's sigmas that gives the white share of each fix
    #: (None: sqrt(1 - correlated_fraction)); set by the identification
    white_sigma_factor: np.ndarray | None = None
    #: floor under the sigmas a receiver reports (receivers are optimistic), m and m/s
    min_pos_sigma_m: float = 0.3
    min_vel_sigma_m_s: float = 0.05
    #: without receiver accuracies, scale the sigmas by the reported dilution of precision
    #: (see insproc.estimation.gnss_quality); off: the defaults above whatever the geometry
    dop_scaling: bool = True
    #: range error behind the DOP scaling, expressed as the 1-sigma of one horizontal axis at
    #: HDOP 1 (UERE / sqrt(2), since HDOP spreads the range error over north and east); 1.5 m
    #: makes HDOP 1 give the default pos_sigma_m
    uere_m: float = 1.5
    #: VDOP assumed per unit HDOP where the receiver gives no VDOP (satellites are all above
    #: the horizon, so vertical geometry is weaker: open-sky ratios are about 1.3-2); sqrt(2)
    #: makes HDOP 1 give the default vertical sigma (sqrt(2) * 1.5 m * sqrt(2) = 3 m)
    vdop_per_hdop: float = math.sqrt(2.0)
    #: fixes from fewer satellites are not used: 4 is the minimum for a 3D fix and leaves no
    #: redundancy, so one bad pseudorange goes straight into the position unnoticed; with 5 the
    #: receiver can detect a faulty satellite. 0 turns the check off
    min_satellites: int = 5
    #: fixes with a larger HDOP are not used (receivers send 99.99 for "no usable geometry");
    #: inf turns the check off
    max_hdop: float = 5.0
    #: factors on every fix's position and velocity sigma (whatever their source); noise
    #: identification (insproc.estimation.tuning) estimates them from the innovations
    pos_sigma_scale: float = 1.0
    vel_sigma_scale: float = 1.0


@dataclass
class FilterConfig:
    """Forward filter and output settings."""

    gate_probability: float = 0.9999  #: chi-square probability inside which innovations pass
    output_rate_hz: float = 10.0
    smooth: bool = True
    #: initial velocity 1-sigma when the alignment is in motion (at rest it is 0.05 m/s), m/s
    init_vel_sigma_m_s: float = 0.5
    #: an IMU interval longer than this many median ones is a gap: the covariance is widened
    #: across it (the same definition as the gaps `info` and the warnings report)
    gap_factor: float = GAP_FACTOR
    #: maximum interval over which the error covariance is propagated in one step, s
    max_propagation_step_s: float = 0.05
    #: after this long with every GNSS position update rejected, the filter widens its
    #: covariance and re-acquires GNSS instead of rejecting forever, s
    reacquire_after_s: float = 5.0
    #: ... but while GNSS velocity keeps passing the gate the INS is tracking, and a position
    #: disagreement is the receiver's (multipath): then wait this long, s
    reacquire_vouched_after_s: float = 30.0
    #: after a re-acquisition that followed an outage, run the forward filter again with the
    #: process noise over that outage raised to match the drift found, so that the smoother
    #: can bring the outage back to the fixes on both sides (one extra forward pass)
    reacquire_rerun: bool = True
    #: the filter's other heuristics, on by default (see insproc.estimation.policies):
    #: horizontal specific-force shrink in F, force impulse at velocity corrections,
    #: covariance widening at re-acquisition, and its longer wait while GNSS velocity vouches
    shrink_horizontal_force: bool = True
    force_impulse: bool = True
    reacquire_widening: bool = True
    vouching: bool = True
    #: the IMU bias corrections decay with their correlation times between updates, as the
    #: error model's Gauss-Markov biases do; off: a real IMU's turn-on bias does not decay
    #: (insproc.estimation.policies)
    bias_decay: bool = False
    #: motion assumed unknown inside an IMU gap: accelerations and rates of this 1-sigma
    gap_accel_sigma_m_s2: float = 2.0
    gap_rate_sigma_rad_s: float = 0.2


@dataclass
class AidingConfig:
    """Aiding sources beyond GNSS: switches, noise and rates, SI units.

    A vehicle profile (:data:`VEHICLE_PROFILES`) sets the defaults; a TOML ``[aiding]`` section
    overrides single keys. Sources whose data the log lacks are skipped whatever the switch.
    """

    vehicle: str = "generic"
    #: barometric altitude, with a bias state (first-order Gauss-Markov)
    baro: bool = True
    baro_sigma_m: float = 0.5
    baro_rate_hz: float = 5.0  #: baro samples are averaged to this rate
    baro_bias_init_sigma_m: float = 3.0  #: around the first GNSS height minus baro altitude
    baro_bias_sigma_m: float = 10.0  #: steady-state sigma of the bias process
    baro_bias_tau_s: float = 3600.0
    #: a scale-error state (random constant): baro_alt = h + b + s (h - h at the bias start)
    baro_scale: bool = False
    baro_scale_sigma: float = 0.05  #: initial 1-sigma of s, dimensionless
    #: zero-velocity and zero-angular-rate updates in detected stationary periods
    zupt: bool = True
    zaru: bool = True
    zupt_sigma_m_s: float = 0.02
    zaru_sigma_rad_s: float = 0.05 * DEG  #: vibration of the resting vehicle
    zupt_rate_hz: float = 5.0
    zupt_edge_s: float = 0.3  #: left out at both ends of a stationary period
    zupt_max_speed_m_s: float = 0.3  #: no ZUPT where GNSS or odometer speed exceeds this
    #: lower the ZUPT/ZARU sigmas to the noise the log's own rest periods show (floored; never
    #: raised), see insproc.estimation.gnss_error_model.identify_rest_noise
    identify_rest_noise: bool = True
    stationary_min_duration_s: float = 2.0
    #: non-holonomic constraints (no lateral, no vertical velocity in the vehicle frame)
    nhc: bool = False
    nhc_sigma_m_s: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1]))
    nhc_rate_hz: float = 5.0
    nhc_min_speed_m_s: float = 0.5
    #: IMU mounting in the vehicle frame (yaw, then pitch), rad; used by NHC and odometry
    mount_pitch: float = 0.0
    mount_yaw: float = 0.0
    #: IMU mounting on the vehicle when NHC or odometry is used (insproc.estimation.mounting):
    #: "auto" estimates it from a first pass without them, "off" leaves the IMU frame as the
    #: vehicle frame, or (roll, pitch, yaw) rad given; the IMU samples are turned by it
    mounting: object = "auto"
    #: the point where NHC holds and the odometer measures (rear axle centre of a car, centre
    #: of a skid-steer rover), from the IMU in body FRD, m
    nhc_lever_arm_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: odometer forward speed with a scale-factor state (random constant)
    odometry: bool = True
    odometry_sigma_m_s: float = 0.1
    odometry_rate_hz: float = 5.0
    odometry_scale_sigma: float = 0.05  #: initial 1-sigma of the scale error, dimensionless
    #: magnetometer heading updates (declination from the World Magnetic Model); on for
    #: vehicles that hover or stand, where GNSS cannot show the heading
    mag_heading: bool = False
    mag_heading_sigma_rad: float = 5.0 * DEG  #: local disturbances and residual calibration
    mag_rate_hz: float = 2.0
    #: samples whose field inclination (dip, against the accelerometer's down, where the
    #: vehicle does not accelerate much) is further than this from the model's are disturbed
    mag_inclination_tolerance_rad: float = 10.0 * DEG
    #: hard-iron (and soft-iron scale) fit of a magnetometer whose offsets the log does not
    #: say are applied (insproc.estimation.mag_calibration): "auto" or "off"
    mag_calibration: str = "auto"


@dataclass
class TuningConfig:
    """Noise identification (:mod:`insproc.estimation.tuning`): the IMU and GNSS noise model
    fitted to the log by the innovation likelihood of quick forward passes. Whether it runs is
    a per-run choice (``solve --tune on|off``, :class:`insproc.pipeline.SolveOptions`)."""

    #: the passes use at most this much of the log after the alignment epoch, s
    window_s: float = 600.0
    #: ... with the IMU increments summed down to at most this rate, Hz
    max_imu_rate_hz: float = 50.0
    #: ... and every n-th GNSS fix, for at most this rate, Hz
    max_gnss_rate_hz: float = 2.5
    #: ... and the covariance propagated in steps of at most this, s
    covariance_step_s: float = 0.4
    #: forward passes at most
    max_evaluations: int = 44
    #: 1-sigma of the log-normal prior around the starting values, as a factor
    prior_factor: float = 10.0
    #: share of the worst-fitting updates left out of the likelihood (see tuning)
    trim_fraction: float = 0.05
    #: held-out self-test (tuning.self_test): GNSS withheld in turn over windows this long
    #: across the whole log; the identified model is used only when it predicts the withheld
    #: fixes no worse than the preset (0: no self-test, the identified model is always used)
    self_test_window_s: float = 30.0
    #: try the IMU scale-factor states where the log's motion shows them, their sigmas by the
    #: likelihood, kept only through a likelihood-ratio test (insproc.estimation.scale_factor_id)
    scale_factors: bool = True


#: Defaults per vehicle type: NHC only where wheels keep the body from sliding sideways.
VEHICLE_PROFILES: dict[str, dict] = {
    "generic": {},
    "car": {"nhc": True, "nhc_sigma_m_s": np.array([0.1, 0.1])},
    # skid steering slips sideways in turns and its wheel speed is off while it does
    "rover": {"nhc": True, "nhc_sigma_m_s": np.array([0.2, 0.15]), "odometry_sigma_m_s": 0.2},
    "multirotor": {"nhc": False, "mag_heading": True},
    "fixed-wing": {"nhc": False, "zaru_sigma_rad_s": 0.1 * DEG},
    "pedestrian": {"nhc": False, "zupt_sigma_m_s": 0.05, "zaru_sigma_rad_s": 0.2 * DEG,
                   "odometry": False, "mag_heading": True},
}


def aiding_profile(vehicle: str) -> AidingConfig:
    """The aiding defaults of a vehicle profile, or a one-line error naming the choices."""
    if vehicle not in VEHICLE_PROFILES:
        raise InsprocError(f"unknown vehicle '{vehicle}'; choose one of "
                           f"{', '.join(VEHICLE_PROFILES)}")
    cfg = AidingConfig(vehicle=vehicle)
    for key, value in VEHICLE_PROFILES[vehicle].items():
        setattr(cfg, key, value.copy() if isinstance(value, np.ndarray) else value)
    return cfg


@dataclass
class Config:
    preset: str = "consumer"
    imu: ImuModel = field(default_factory=lambda: dataclasses.replace(IMU_PRESETS["consumer"]))
    gnss: GnssConfig = field(default_factory=GnssConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    aiding: AidingConfig = field(default_factory=AidingConfig)
    tuning: TuningConfig = field(default_factory=TuningConfig)
    #: noise parameters the user set in the TOML file ("imu.gyro_arw", "gnss.pos_sigma_scale",
    #: ...): noise identification keeps them fixed
    fixed_noise: list = field(default_factory=list)
    #: no vehicle profile was given (option or file): solve may take one the log shows
    #: (:mod:`insproc.log_hints`)
    vehicle_auto: bool = False

    def as_dict(self) -> dict:
        """Plain-JSON view (for summary.json)."""
        def conv(o):
            if isinstance(o, np.ndarray):
                return o.tolist()
            if isinstance(o, float) and math.isinf(o):
                return "inf"
            if isinstance(o, dict):
                return {k: conv(v) for k, v in o.items()}
            return o
        return conv(dataclasses.asdict(self))


def preset_imu(name: str) -> ImuModel:
    try:
        return dataclasses.replace(IMU_PRESETS[name])
    except KeyError:
        raise InsprocError(
            f"unknown IMU preset '{name}'; choose one of {', '.join(IMU_PRESETS)}") from None


# ---------------------------------------------------------------------------------------------
# the schema: type and range of every TOML key and numeric command-line option


@dataclass(frozen=True)
class Spec:
    """Type and range of one setting, in the units the user writes it in.

    ``kind`` is "float", "int", "bool" or "vector" (``size`` numbers). Numbers must be finite
    unless ``allow_inf`` (then only +inf, the "no limit" / "random walk" value). ``lo``/``hi``
    bound each number; ``open_lo``/``open_hi`` exclude the bound itself.
    """

    kind: str = "float"
    lo: float = -math.inf
    hi: float = math.inf
    open_lo: bool = False
    open_hi: bool = False
    size: int = 0
    allow_inf: bool = False

    def describe(self) -> str:
        """``"a number > 0 (or inf)"``: what the user has to give."""
        what = {"float": "a number", "int": "a whole number", "bool": "true or false",
                "vector": f"a list of {self.size} numbers"}[self.kind]
        bounds = []
        if self.lo > -math.inf:
            bounds.append(f"{'>' if self.open_lo else '>='} {self.lo:g}")
        if self.hi < math.inf:
            bounds.append(f"{'<' if self.open_hi else '<='} {self.hi:g}")
        text = what + (" " + " and ".join(bounds) if bounds else "")
        return text + (" (or inf)" if self.allow_inf else "")

    def _number(self, value, where: str, whole: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InsprocError(f"{where} = {value!r}: must be {self.describe()}")
        if whole and not isinstance(value, int):
            raise InsprocError(f"{where} = {value!r}: must be {self.describe()}")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not (self.allow_inf and x > 0)):
            raise InsprocError(f"{where} = {value!r}: must be {self.describe()}")
        if math.isinf(x):
            return x
        if (x < self.lo or x > self.hi or (self.open_lo and x == self.lo)
                or (self.open_hi and x == self.hi)):
            raise InsprocError(f"{where} = {value!r}: must be {self.describe()}")
        return x

    def check(self, value, where: str):
        """``value`` converted (float, int, bool or ndarray), or a one-line error naming
        ``where`` (the TOML key with its file and section, or the option)."""
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise InsprocError(f"{where} = {value!r}: must be true or false")
            return value
        if self.kind == "int":
            return int(self._number(value, where, whole=True))
        if self.kind == "vector":
            if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != self.size:
                raise InsprocError(f"{where} = {value!r}: must be {self.describe()}")
            return np.array([self._number(v, where) for v in value], dtype=float)
        return self._number(value, where)


POSITIVE = Spec(lo=0.0, open_lo=True)
NON_NEGATIVE = Spec(lo=0.0)
TIME_CONSTANT = Spec(lo=0.0, open_lo=True, allow_inf=True)  #: s; inf: a random walk
RATE_HZ = Spec(lo=0.0, hi=1000.0, open_lo=True)
SIGMA3 = Spec("vector", lo=0.0, open_lo=True, size=3)
ARM3 = Spec("vector", lo=-100.0, hi=100.0, size=3)  #: a lever arm on a vehicle, m
#: GNSS stamps are late, never early, by at most seconds (a clock in another time scale is a
#: different problem: leap seconds are handled by the readers)
LATENCY = Spec(lo=0.0, hi=5.0)
BOOL = Spec("bool")

# TOML key -> (dataclass attribute, factor from file units to SI, spec in file units)
_IMU_KEYS = {
    "gyro_arw_deg_sqrt_h": ("gyro_arw", DEG / SQRT_HOUR, POSITIVE),
    "accel_vrw_m_s_sqrt_h": ("accel_vrw", 1.0 / SQRT_HOUR, POSITIVE),
    "gyro_bias_sigma_deg_h": ("gyro_bias_sigma", DEG / 3600.0, POSITIVE),
    "accel_bias_sigma_mg": ("accel_bias_sigma", 1e-3 * G0, POSITIVE),
    "gyro_bias_tau_s": ("gyro_bias_tau_s", 1.0, TIME_CONSTANT),
    "accel_bias_tau_s": ("accel_bias_tau_s", 1.0, TIME_CONSTANT),
    "gyro_bias_rw_deg_h_sqrt_h": ("gyro_bias_rw", DEG / 3600.0 / SQRT_HOUR, NON_NEGATIVE),
    "accel_bias_rw_mg_sqrt_h": ("accel_bias_rw", 1e-3 * G0 / SQRT_HOUR, NON_NEGATIVE),
    "gyro_scale_sigma_ppm": ("gyro_scale_sigma", 1e-6, NON_NEGATIVE),
    "accel_scale_sigma_ppm": ("accel_scale_sigma", 1e-6, NON_NEGATIVE),
    "estimate_scale_factors": ("estimate_scale_factors", None, BOOL),
    # per-axis factors (x, y, z) on the densities and bias sigmas above
    "gyro_arw_axis_factors": ("gyro_arw_axis_factors", None, SIGMA3),
    "accel_vrw_axis_factors": ("accel_vrw_axis_factors", None, SIGMA3),
    "gyro_bias_axis_factors": ("gyro_bias_axis_factors", None, SIGMA3),
    "accel_bias_axis_factors": ("accel_bias_axis_factors", None, SIGMA3),
}
_GNSS_KEYS = {
    "pos_sigma_m": ("pos_sigma_m", 1.0, SIGMA3),
    "vel_sigma_m_s": ("vel_sigma_m_s", 1.0, SIGMA3),
    "lever_arm_m": ("lever_arm_m", 1.0, ARM3),
    "use_velocity": ("use_velocity", None, BOOL),
    "latency_s": ("latency_s", 1.0, LATENCY),
    "estimate_latency": ("estimate_latency", None, BOOL),
    "latency_state": ("latency_state", None, BOOL),
    "latency_state_sigma_s": ("latency_state_sigma_s", 1.0, Spec(lo=0.0, hi=5.0, open_lo=True)),
    "lever_arm_state": ("lever_arm_state", None, BOOL),
    "lever_arm_state_sigma_m": ("lever_arm_state_sigma_m", 1.0,
                                Spec(lo=0.0, hi=100.0, open_lo=True)),
    "correlated_errors": ("correlated_errors", None, BOOL),
    "correlated_fraction": ("correlated_fraction", None, Spec(lo=0.0, hi=1.0, open_hi=True)),
    "correlation_time_s": ("correlation_time_s", 1.0, POSITIVE),
    "identify_errors": ("identify_errors", None, BOOL),
    "min_pos_sigma_m": ("min_pos_sigma_m", 1.0, NON_NEGATIVE),
    "min_vel_sigma_m_s": ("min_vel_sigma_m_s", 1.0, NON_NEGATIVE),
    "dop_scaling": ("dop_scaling", None, BOOL),
    "uere_m": ("uere_m", 1.0, POSITIVE),
    "vdop_per_hdop": ("vdop_per_hdop", 1.0, POSITIVE),
    "min_satellites": ("min_satellites", None, Spec("int", lo=0, hi=200)),
    "max_hdop": ("max_hdop", 1.0, Spec(lo=0.0, open_lo=True, allow_inf=True)),
    "pos_sigma_scale": ("pos_sigma_scale", 1.0, POSITIVE),
    "vel_sigma_scale": ("vel_sigma_scale", 1.0, POSITIVE),
}
#: ranges of [filter] and [aiding] keys that are not simply a positive number or a switch
_RANGES = {
    "gate_probability": Spec(lo=0.0, hi=1.0, open_lo=True, open_hi=True),
    "output_rate_hz": RATE_HZ,
    "gap_factor": Spec(lo=1.0, open_lo=True),
    "baro_rate_hz": RATE_HZ, "zupt_rate_hz": RATE_HZ, "nhc_rate_hz": RATE_HZ,
    "odometry_rate_hz": RATE_HZ, "mag_rate_hz": RATE_HZ,
    "baro_bias_tau_s": TIME_CONSTANT,
    "zupt_edge_s": NON_NEGATIVE, "zupt_max_speed_m_s": NON_NEGATIVE,
    "nhc_min_speed_m_s": NON_NEGATIVE,
    "mount_pitch_deg": Spec(lo=-90.0, hi=90.0),
    "mount_yaw_deg": Spec(lo=-360.0, hi=360.0),
    "mag_inclination_tolerance_deg": Spec(lo=0.0, hi=180.0, open_lo=True),
    "nhc_sigma_m_s": Spec("vector", lo=0.0, open_lo=True, size=2),
    "nhc_lever_arm_m": ARM3,
    # [tuning]: 0 leaves the IMU / GNSS rate of the quick passes as it is
    "max_imu_rate_hz": NON_NEGATIVE, "max_gnss_rate_hz": NON_NEGATIVE,
    "trim_fraction": Spec(lo=0.0, hi=0.5, open_hi=True),
    "self_test_window_s": NON_NEGATIVE,
}


def _default_spec(key: str, default) -> Spec:
    """A key's spec: its entry in :data:`_RANGES`, else a switch for booleans, else a
    positive number (every other setting is a sigma, a rate, a time or a factor)."""
    if key in _RANGES:
        return _RANGES[key]
    if isinstance(default, bool):
        return BOOL
    if isinstance(default, int):
        return Spec("int", lo=0)
    return POSITIVE


def _keys_of(cls, skip=(), renamed=()) -> dict:
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out[f.name] = (f.name, None if isinstance(default, bool) else 1.0,
                       _default_spec(f.name, default))
    for key, attr, factor in renamed:
        out[key] = (attr, factor, _default_spec(key, 0.0))
    return out


_FILTER_KEYS = _keys_of(FilterConfig)
_TUNING_KEYS = _keys_of(TuningConfig)
# "mounting" and "mag_calibration" are words, checked where they are read (load_config)
_AIDING_KEYS = _keys_of(
    AidingConfig,
    skip=("vehicle", "zaru_sigma_rad_s", "mount_pitch", "mount_yaw", "mag_heading_sigma_rad",
          "mag_inclination_tolerance_rad", "mounting", "mag_calibration"),
    renamed=(("zaru_sigma_deg_s", "zaru_sigma_rad_s", DEG),
             ("mount_pitch_deg", "mount_pitch", DEG),
             ("mount_yaw_deg", "mount_yaw", DEG),
             ("mag_heading_sigma_deg", "mag_heading_sigma_rad", DEG),
             ("mag_inclination_tolerance_deg", "mag_inclination_tolerance_rad", DEG)))

#: command-line options checked with the same schema (values in the option's units)
OPTION_SPECS = {
    "--rate": RATE_HZ,
    "--gnss-latency": LATENCY,
    "--initial-yaw": Spec(lo=-360.0, hi=360.0),
    "--initial-yaw-sigma": Spec(lo=0.0, hi=180.0, open_lo=True),
    "--imu": Spec("int", lo=0, hi=63),
    "--duration": Spec(lo=0.0, hi=86400.0, open_lo=True),
    "--imu-rate": Spec(lo=0.0, hi=10000.0, open_lo=True),
    "--gnss-rate": Spec(lo=0.0, hi=100.0),
    "--truth-rate": Spec(lo=0.0, hi=10000.0, open_lo=True),
}


def check_option(option: str, value):
    """``value`` of a command-line option checked against :data:`OPTION_SPECS` (None passes)."""
    if value is None:
        return None
    return OPTION_SPECS[option].check(value, option)


def _apply(section, target, keys: dict, path: str, name: str) -> None:
    if not isinstance(section, dict):
        raise InsprocError(f"{path}: '{name}' must be a [{name}] section of keys, "
                           f"not {section!r}")
    for key, value in section.items():
        if key not in keys:
            raise InsprocError(
                f"{path}: unknown key '{key}' in [{name}]; known keys: {', '.join(keys)}")
        attr, factor, spec = keys[key]
        value = spec.check(value, f"{path}: [{name}] {key}")
        if factor is not None and spec.kind in ("float", "vector"):
            value = value * factor
        setattr(target, attr, value)


def parse_mounting(value, where: str = "--mounting"):
    """A mounting setting from the user: "auto", "off", or roll, pitch, yaw in degrees (a
    list, or text "R,P,Y"), returned as "auto", "off" or a tuple in radians."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("auto", "off"):
            return text
        value = text.split(",")
    try:
        rpy = tuple(float(x) * DEG for x in value)
        if len(rpy) != 3 or not all(math.isfinite(a) for a in rpy):
            raise ValueError
    except (TypeError, ValueError):
        raise InsprocError(f"{where} '{value}': give auto, off or roll,pitch,yaw in degrees, "
                           "e.g. 0,-6,8") from None
    return rpy


def load_config(path: str | Path | None = None, preset: str | None = None,
                vehicle: str | None = None) -> Config:
    """Defaults, then the preset named in the file (or ``preset``) and the vehicle profile
    (``vehicle``, else the file's ``[aiding] vehicle``), then the file's overrides."""
    data: dict = {}
    if path is not None:
        from .readers.files import require_regular_file

        require_regular_file(path, "config file")
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise InsprocError(f"{path}: config file not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InsprocError(f"{path}: not valid TOML ({reason}); fix the syntax") from None
        except OSError as exc:
            raise InsprocError(f"{path}: cannot read the config file ({exc.strerror})") from None
    name = preset or data.get("preset", "consumer")
    if not isinstance(name, str) or (preset is None and name not in IMU_PRESETS):
        raise InsprocError(f"{path}: preset = {name!r}: must be one of {', '.join(IMU_PRESETS)}")
    cfg = Config(preset=name, imu=preset_imu(name))
    unknown = set(data) - {"preset", "imu", "gnss", "filter", "aiding", "tuning"}
    if unknown:
        raise InsprocError(
            f"{path}: unknown section(s) {sorted(unknown)}; use imu, gnss, filter, aiding, "
            "tuning")
    for section in ("imu", "gnss", "filter", "aiding", "tuning"):
        if not isinstance(data.get(section, {}), dict):
            raise InsprocError(f"{path}: '{section}' must be a [{section}] section of keys, "
                               f"not {data[section]!r}")
    aiding = dict(data.get("aiding", {}))
    profile = vehicle or aiding.pop("vehicle", "generic")
    if not isinstance(profile, str):
        raise InsprocError(f"{path}: [aiding] vehicle = {profile!r}: must be one of "
                           f"{', '.join(VEHICLE_PROFILES)}")
    cfg.aiding = aiding_profile(profile)
    cfg.vehicle_auto = vehicle is None and "aiding" not in data
    aiding.pop("vehicle", None)
    if "mounting" in aiding:
        cfg.aiding.mounting = parse_mounting(aiding.pop("mounting"), f"{path}: [aiding] mounting")
    if "mag_calibration" in aiding:
        cfg.aiding.mag_calibration = aiding.pop("mag_calibration")
        if cfg.aiding.mag_calibration not in ("auto", "off"):
            raise InsprocError(f"{path}: [aiding] mag_calibration = "
                               f"{cfg.aiding.mag_calibration!r}: must be \"auto\" or \"off\"")
    _apply(aiding, cfg.aiding, _AIDING_KEYS, str(path), "aiding")
    _apply(data.get("imu", {}), cfg.imu, _IMU_KEYS, str(path), "imu")
    _apply(data.get("gnss", {}), cfg.gnss, _GNSS_KEYS, str(path), "gnss")
    if "lever_arm_m" in data.get("gnss", {}):
        cfg.gnss.lever_arm_from_log = False
    if "latency_s" in data.get("gnss", {}):
        cfg.gnss.latency_from_log = False
    _apply(data.get("filter", {}), cfg.filter, _FILTER_KEYS, str(path), "filter")
    _apply(data.get("tuning", {}), cfg.tuning, _TUNING_KEYS, str(path), "tuning")
    cfg.fixed_noise = [f"imu.{_IMU_KEYS[k][0]}" for k in data.get("imu", {})] + [
        f"gnss.{_GNSS_KEYS[k][0]}" for k in data.get("gnss", {})] + [
        f"aiding.{_AIDING_KEYS[k][0]}" for k in data.get("aiding", {}) if k in _AIDING_KEYS]
    return cfg
