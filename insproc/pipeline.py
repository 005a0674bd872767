"""The one place that wires a run together: log -> alignment -> forward filter -> smoother.

Nothing here knows about file formats (the CLI reads the log and writes the outputs), and nothing
here does navigation mathematics (that lives in :mod:`insproc.nav` and :mod:`insproc.estimation`).
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .config import Config
from .errors import InsprocError, LogFormatError
from .estimation import constraint_check, error_model, gnss_error_model
from .estimation.ekf import MAX_NOISE_BOOST, EpochRows, InitialState, reacquisition_boosts, run_forward
from .estimation.gnss_quality import assess as assess_gnss_quality
from .estimation.gnss_quality import assessed
from .estimation.latency import estimate_gnss_latency
from .estimation.measurements import GnssPosition, GnssVelocity, Measurement
from .estimation.output import solution_from_states
from .estimation.policies import FilterPolicies
from .estimation.rest_prior import correlate_rest_alignment
from .estimation.smoother import smooth
from .estimation.spill import imu_increments_for_filter
from .estimation.yaw_observability import yaw_report
from .log import GnssData, ImuData, Log
from .nav.attitude import quat_from_euler
from .nav.earth import OMEGA_IE
from .outage_drift import expand_outages, outage_drift
from .overlap import beside
from .sanity import gap_threshold_s
from .solution import RunResult

if TYPE_CHECKING:  # imported where used, to keep `import insproc.pipeline` light
    from .estimation import backward


@dataclass
class SolveOptions:
    """Per-run choices that are not part of the sensor configuration."""

    heading_source: str = "auto"
    initial_yaw: float | None = None  #: rad
    initial_yaw_sigma: float | None = None  #: rad
    alignment: object | None = None  #: a precomputed insproc.estimation.align.Alignment
    align_window: tuple[float, float] | None = None  #: (start_s, end_s) at rest to align on
    #: GNSS withheld over (start_s, duration_s) windows, or (start_s, duration_s, every_s)
    #: repeating to the end of the log
    gnss_outages: list[tuple] = field(default_factory=list)
    #: when the alignment epoch is late in the log, navigate backwards from it to the start
    #: of the IMU+GNSS span and run the filter over the whole log (insproc.estimation.backward)
    whole_log: bool = True
    #: with several IMUs of the same rate, try each (forward only) and keep the one whose GNSS
    #: updates the gate rejects least; off when the user named the IMU
    choose_imu: bool = True
    #: identify the IMU and GNSS noise model from the log before the final run
    #: (:mod:`insproc.estimation.tuning`); the CLI's default (``solve --tune on``)
    tune: bool = False
    progress: object | None = None  #: callable(stage: str, fraction: float)


class StageClock(dict):
    """Wall time of each stage of a run, s (``stats["stage_wall_s"]``): ``with clock("x"):``
    adds the block's time to stage ``x``; :meth:`add` adds a time measured elsewhere.
    :attr:`cpu` holds the process's CPU time (user + sys, all threads) of the same stages
    (``stats["stage_cpu_s"]``): on a loaded machine it is the figure that compares."""

    def __init__(self):
        super().__init__()
        self.cpu: dict[str, float] = {}

    def add(self, stage: str, seconds: float, cpu_seconds: float = 0.0) -> None:
        self[stage] = self.get(stage, 0.0) + float(seconds)
        self.cpu[stage] = self.cpu.get(stage, 0.0) + float(cpu_seconds)

    @contextmanager
    def __call__(self, stage: str):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.add(stage, time.perf_counter() - t0, time.process_time() - c0)


#: shortest stretch with both IMU and GNSS that solve navigates, s (alignment alone needs more)
MIN_NAVIGABLE_S = 5.0


def require_streams(log: Log) -> tuple[ImuData, GnssData]:
    """The IMU and GNSS streams that ``solve`` needs, or a one-line error naming what is missing."""
    if log.imu is None or len(log.imu) < 10:
        hint = next((w for w in log.warnings if "IMU" in w), "")
        raise LogFormatError(
            f"{log.source}: no IMU samples in this {log.format} log; solve needs an IMU stream"
            + (f" ({hint})" if hint else ""))
    if log.gnss is None or not log.gnss.usable().any():
        raise LogFormatError(
            f"{log.source}: no usable GNSS fixes in this log; solve needs GNSS positions "
            "(a 3D fix) to bound the inertial drift")
    t_fix = log.gnss.time_s[log.gnss.usable()]
    t0, t1 = max(log.imu.time_s[0], t_fix[0]), min(log.imu.time_s[-1], t_fix[-1])
    if t1 - t0 < MIN_NAVIGABLE_S:
        raise LogFormatError(
            f"{log.source}: IMU ({log.imu.time_s[0]:.2f}-{log.imu.time_s[-1]:.2f} s) and GNSS "
            f"fixes ({t_fix[0]:.2f}-{t_fix[-1]:.2f} s) overlap for only {max(t1 - t0, 0.0):.1f} "
            f"s; solve needs at least {MIN_NAVIGABLE_S:g} s of both (is the file truncated?)")
    return log.imu, log.gnss


def gnss_measurements(gnss: GnssData, config: Config, outages: list[tuple[float, float]],
                      lever_index: int = -1, delay_index: int = -1,
                      error_index: int = -1, quality=None) -> list[Measurement]:
    """GNSS position (and velocity) measurement models from the fixes that pass the quality
    screen (:func:`insproc.estimation.gnss_quality.assess`), outside the outage windows; the
    indices are those of the estimated lever-arm, delay and correlated position error states
    (-1: not estimated). With the correlated error states, the position measurement noise is
    the white share of each fix's variance. ``quality``: the solve's assessment (None: here)."""
    g = config.gnss
    quality = assessed(gnss, g, quality)
    ok = quality.usable.copy()
    if not ok.any() and gnss.usable().any():
        raise InsprocError(
            f"{gnss.name}: all {int(gnss.usable().sum())} 3D fixes fail the GNSS quality screen "
            f"(fewer than {g.min_satellites} satellites or HDOP above {g.max_hdop:g}); relax "
            "[gnss] min_satellites / max_hdop in a --config file")
    for start, duration in outages:
        ok &= ~((gnss.time_s >= start) & (gnss.time_s < start + duration))
    t_fix = gnss.time_s - g.latency_s
    pos_sigma = quality.pos_sigma_ned[ok] * g.pos_sigma_scale
    if error_index >= 0:
        pos_sigma = pos_sigma * (np.sqrt(1.0 - g.correlated_fraction)
                                 if g.white_sigma_factor is None else g.white_sigma_factor)
    out: list[Measurement] = [GnssPosition(t_fix[ok], gnss.lla[ok], pos_sigma, g.lever_arm_m,
                                           lever_index, delay_index, error_index)]
    if g.use_velocity and gnss.vel_ned is not None:
        vel_ok = ok & np.all(np.isfinite(gnss.vel_ned), axis=1)
        out.append(GnssVelocity(t_fix[vel_ok], gnss.vel_ned[vel_ok],
                                quality.vel_sigma_ned[vel_ok] * g.vel_sigma_scale, g.lever_arm_m,
                                lever_index,
                                delay_index))
    return out


#: extra forward passes at most for outages that end in a re-acquisition (see
#: _filter_and_smooth)
REACQUIRE_RERUNS = 3
#: vehicle profiles whose nose points along their track (course-over-ground heading)
WHEELED_VEHICLES = ("car", "rover")
#: after the coarse latency pre-pass, the delay state's prior sigma is this many times the
#: pre-pass sigma (which ignores correlated GNSS errors), and at least the minimum, s
LATENCY_STATE_SIGMA_FACTOR = 3.0
LATENCY_STATE_MIN_SIGMA_S = 0.02
#: names of the GNSS aux states (lever-arm offsets in body FRD, extra delay)
LEVER_STATES = ("gnss_lever_x", "gnss_lever_y", "gnss_lever_z")
DELAY_STATE = "gnss_delay"
ERROR_STATES = ("gnss_err_n", "gnss_err_e", "gnss_err_d")


def gnss_states(config: Config, layout: error_model.StateLayout, gnss: GnssData,
                quality=None):
    """The layout with the optional GNSS states appended, and their indices (-1 when off):
    lever-arm (3) and delay (1) offsets from the configured values, random constants starting
    at zero; the receiver's correlated position error (3, NED m, first-order Gauss-Markov with
    the correlated share of the median fix variance)."""
    g = config.gnss
    aux = list(layout.aux)
    lever_on, delay_on, error_on = g.lever_arm_state, g.latency_state, g.correlated_errors
    if lever_on:
        aux += [error_model.AuxState(n, g.lever_arm_state_sigma_m, np.inf, 0.0, "m")
                for n in LEVER_STATES]
    if delay_on:
        aux.append(error_model.AuxState(DELAY_STATE, g.latency_state_sigma_s, np.inf, 0.0, "s"))
    if error_on:
        if not (0.0 < g.correlated_fraction < 1.0 and g.correlation_time_s > 0):
            raise InsprocError("[gnss] correlated_fraction must be between 0 and 1 and "
                               "correlation_time_s positive")
        quality = assessed(gnss, g, quality)
        typical = np.nanmedian(quality.pos_sigma_ned[quality.usable], axis=0) * g.pos_sigma_scale
        sigmas = (typical * np.sqrt(g.correlated_fraction) if g.correlated_sigma_m is None
                  else np.asarray(g.correlated_sigma_m, float))
        for name, sigma in zip(ERROR_STATES, sigmas):
            aux.append(error_model.AuxState(name, float(sigma), g.correlation_time_s,
                                            2.0 * float(sigma) ** 2 / g.correlation_time_s, "m"))
    new = error_model.StateLayout(scale_factors=layout.scale_factors, aux=aux)
    lever_index = new.aux_index(LEVER_STATES[0]) if lever_on else -1
    delay_index = new.aux_index(DELAY_STATE) if delay_on else -1
    error_index = new.aux_index(ERROR_STATES[0]) if error_on else -1
    return new, lever_index, delay_index, error_index


def gnss_state_report(solution, layout, init, config: Config, latency_s: float) -> dict:
    """Estimated lever arm and GNSS delay at the end of ``solution`` with their observability
    (posterior against prior sigma, see :mod:`insproc.estimation.observability`)."""
    from .estimation.observability import state_report

    out = {}
    prior = np.sqrt(np.diagonal(init.P0))
    names = [a.name for a in layout.aux]
    if LEVER_STATES[0] in names:
        rows = []
        for axis, name in enumerate(LEVER_STATES):
            i = layout.aux_index(name)
            offset = float(solution.extra[name][-1, 0])
            rows.append(state_report(f"lever arm {'xyz'[axis]}", "m",
                                     config.gnss.lever_arm_m[axis] + offset,
                                     prior[i], float(solution.extra_sigma[name][-1, 0])))
        out["lever_arm"] = rows
    if DELAY_STATE in names:
        i = layout.aux_index(DELAY_STATE)
        out["latency"] = state_report("GNSS latency", "s",
                                      latency_s + float(solution.extra[DELAY_STATE][-1, 0]),
                                      prior[i], float(solution.extra_sigma[DELAY_STATE][-1, 0]))
    return out


def lever_arm_from_log(log: Log, config: Config, warnings: list[str]) -> Config:
    """The configuration with the GNSS lever arm the log's autopilot parameters give, unless
    the user gave one; a non-zero one is said in the warnings, so nobody is surprised."""
    arm = log.antenna_lever_arm_m
    if not config.gnss.lever_arm_from_log or arm is None or not np.any(arm):
        return config
    warnings.append(f"GNSS lever arm ({arm[0]:.3f}, {arm[1]:.3f}, {arm[2]:.3f}) m (body FRD) "
                    "taken from the log's autopilot parameters; --lever-arm X,Y,Z overrides it")
    return dataclasses.replace(config, gnss=dataclasses.replace(
        config.gnss, lever_arm_m=np.asarray(arm, float).copy(), lever_arm_from_log=False))


def latency_from_log(log: Log, config: Config, warnings: list[str]) -> Config:
    """The configuration with the GNSS delay the log's onboard estimator assumes (ArduPilot
    ``GPS_DELAY_MS`` / ``EK*_GPS_DELAY`` / ``EKF_POS_DELAY``, PX4 ``EKF2_GPS_DELAY``) as the
    latency, unless the user gave one; said in the warnings. With ``--gnss-latency auto`` it is
    the value kept when the log cannot show the latency."""
    delays = log.metadata.get("onboard_gnss_delay_s") or {}
    if not config.gnss.latency_from_log or not delays:
        return config
    name, value = next(iter(delays.items()))
    if not config.gnss.estimate_latency:
        warnings.append(f"GNSS latency {value:.3f} s taken from the log's onboard estimator "
                        f"parameter {name}; --gnss-latency S overrides it, --gnss-latency auto "
                        "estimates it from the log")
    return dataclasses.replace(config, gnss=dataclasses.replace(
        config.gnss, latency_s=float(value), latency_from_log=False))


def aiding_setup(log: Log, config: Config, layout: error_model.StateLayout,
                 outages: list[tuple[float, float]]):
    """Baro, ZUPT/ZARU, NHC and odometry measurements with their aux states (see
    :func:`insproc.estimation.aiding.aiding_measurements`); the stationary periods come from
    the alignment module's IMU (and GNSS speed) detector."""
    from .estimation.aiding import aiding_measurements
    from .estimation.stationary import detect_stationary

    a = config.aiding
    periods = []
    if a.zupt or a.zaru or a.nhc:
        periods = detect_stationary(log.imu, log.gnss, min_duration_s=a.stationary_min_duration_s)
    setup = aiding_measurements(log, config, layout, periods, outages)
    # no rest re-acquisition in the passes before the final run's (see rest_noise)
    _rest_reacquisition(setup.measurements, False)
    return setup


def _rest_reacquisition(measurements, on: bool) -> None:
    """Switch the ZUPTs' rest re-acquisition (:mod:`.estimation.rest_updates`) on or off.
    Off in the noise identification's and the self-test's passes, which keep the configured
    ZUPT behaviour as they keep its noise: on the copter, re-acquiring in them made the
    self-test take an identified model whose outage drift was 205 m against the preset's
    122 m (tests/test_tuning_selftest.py)."""
    from .estimation.aiding_residuals import ZeroVelocity
    from .estimation.rest_updates import ZUPT_REACQUIRE_S

    for m in measurements:
        if isinstance(m, ZeroVelocity):
            m.rest_reacquire_s = ZUPT_REACQUIRE_S if on else 0.0


def rest_noise(aiding, imu, config: Config):
    """The aiding setup with the ZUPT/ZARU sigmas identified from the rest periods
    (:func:`insproc.estimation.gnss_error_model.identify_rest_noise`, report in its summary)."""
    a = config.aiding
    _rest_reacquisition(aiding.measurements, True)
    if not a.identify_rest_noise or imu is None:
        return aiding
    meas, rest = gnss_error_model.identify_rest_noise(aiding.measurements, imu,
                                                      1.0 / a.zupt_rate_hz, config.fixed_noise,
                                                      config.imu)
    if rest:
        aiding.summary["rest_noise"] = rest
    return dataclasses.replace(aiding, measurements=meas)


def initial_state(alignment, gnss: GnssData, config: Config,
                  layout: error_model.StateLayout, quality=None) -> InitialState:
    """Filter start from an alignment result and the GNSS fix at (or next to) its epoch
    (among the fixes that pass the quality screen, when any do)."""
    ok = assessed(gnss, config.gnss, quality).usable
    if not ok.any():
        ok = gnss.usable()
    t, lla = gnss.time_s[ok], gnss.lla[ok]
    t0 = float(alignment.time_s)
    if alignment.stationary and alignment.window is not None:
        # at rest the attitude holds over the whole window: start at its beginning, so that
        # no data between the window's start and the alignment epoch is thrown away
        t0 = float(alignment.window[0])
    if alignment.stationary:
        # at rest, any fix of the rest period is where we are: take the nearest one
        j = int(np.argmin(np.abs(t - t0)))
        pos = lla[j]
    else:
        if t0 < t[0] - 1.0 or t0 > t[-1] + 1.0:
            raise InsprocError(f"alignment epoch t={t0:.2f} s is outside the GNSS data")
        pos = np.array([np.interp(t0, t, lla[:, i]) for i in range(3)])
    f = config.filter
    g_sig = np.nanmedian(gnss.pos_sigma_ned[ok], axis=0) if gnss.pos_sigma_ned is not None \
        else config.gnss.pos_sigma_m
    pos_sigma = np.maximum(np.asarray(g_sig, float), 0.5) * 1.5
    vel_sigma = 0.05 if alignment.stationary else f.init_vel_sigma_m_s
    roll_s, pitch_s, yaw_s = np.asarray(alignment.euler_sigma, float)
    level = max(roll_s, pitch_s)
    att_sigma = np.array([level, level, yaw_s])
    P0 = error_model.initial_covariance(
        layout, pos_sigma, vel_sigma, att_sigma, config.imu,
        accel_bias_sigma=getattr(alignment, "accel_bias_sigma", None),
        gyro_bias_sigma=getattr(alignment, "gyro_bias_sigma", None))
    if alignment.stationary and alignment.window is not None:
        # levelled and bias-estimated at rest: tilt, biases and heading are correlated
        P0 = correlate_rest_alignment(P0, alignment.euler, float(pos[0]), float(pos[2]),
                                      config.imu, float(alignment.window[1] - t0))
    corr = np.zeros(error_model.IMU_CORR_SIZE)
    corr[0:3] = alignment.accel_bias
    corr[3:6] = alignment.gyro_bias
    return InitialState(time_s=t0, lla=np.asarray(pos, float),
                        vel_ned=np.asarray(alignment.vel_ned, float),
                        quat=quat_from_euler(np.asarray(alignment.euler, float)), P0=P0,
                        imu_corr=corr, aux=np.zeros(len(layout.aux)),
                        at_rest=bool(alignment.stationary))


def whole_log_start(t_imu, dt, dtheta, dvel, aligned: InitialState, alignment, gnss: GnssData,
                    config: Config, options: SolveOptions, layout, measurements,
                    quality=None) -> backward.WholeLogStart:
    """Where the filter starts so that the solution covers the IMU+GNSS span: the alignment
    state ``aligned``, or, when its epoch is later than the span's start, the state a backward
    pass from it reaches there (:func:`insproc.estimation.backward.whole_log_start`, run on
    ``measurements``). What it leaves out is in the report, said by :func:`coverage_warnings`."""
    from .estimation import backward

    span = backward.imu_gnss_span(
        t_imu, gnss.time_s[assessed(gnss, config.gnss, quality).usable])
    start_s = backward.navigation_start(t_imu, span)
    if not options.whole_log:
        return backward.WholeLogStart(aligned, [], backward.forward_only_report(aligned.time_s),
                                      span=span)

    def run_reversed(t, d, dth, dv, start, meas, out_t, earth_rate):
        progress = None
        if options.progress is not None:
            progress = lambda frac: options.progress("backward", frac)  # noqa: E731
        return _filter_and_smooth(t, d, dth, dv, start, meas, layout, config, out_t, False,
                                  progress, earth_rate=earth_rate)[0]

    joined = backward.whole_log_start(t_imu, dt, dtheta, dvel, aligned,
                                      float(alignment.euler_sigma[2]), measurements, layout,
                                      span, run_reversed, start_s=start_s)
    imu_only = backward.imu_only_report(float(t_imu[0]), span, float(joined.start.time_s))
    if imu_only:
        joined.report["imu_only"] = imu_only
    return joined


def coverage_warnings(report: dict) -> list[str]:
    """The warnings of a whole-log start's ``report`` (:func:`whole_log_start`): the IMU data
    not navigated before the first fix, or the span with no solution. Said once, from the final
    run's start: the realignment after noise identification moves the start, and each start's
    own warning would leave the first run's interval beside the final one."""
    if "not_covered" in report:
        return [f"no solution over {report['not_covered']}"]
    imu_only = report.get("imu_only") or {}
    if imu_only.get("not_navigated_s"):
        return ["not navigated: {:.1f}-{:.1f} s ({})".format(*imu_only["not_navigated_s"],
                                                             imu_only["reason"])]
    return []


def solve(log: Log, config: Config, options: SolveOptions | None = None) -> RunResult:
    """Align, run the forward filter and (unless configured off) the smoother on ``log``."""
    from .estimation import backward
    from .estimation.align import align
    from .log_hints import take_log_hints

    options = options or SolveOptions()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    clock = StageClock()
    imu, gnss = require_streams(log)
    # a rotated mounting and the vehicle profile the log shows (when strong and not given)
    log, config, log_hints = take_log_hints(log, config)
    imu = log.imu
    options = dataclasses.replace(options, gnss_outages=expand_outages(
        options.gnss_outages, float(imu.time_s[0]), float(imu.time_s[-1])))
    imu_choice = None
    if options.choose_imu and options.alignment is None:
        with clock("imu_choice"):
            log, imu_choice = choose_imu(log, config, options)
        imu = log.imu
    warnings = list(log.warnings)
    given_gnss = config.gnss
    config = latency_from_log(log, lever_arm_from_log(log, config, warnings), warnings)
    with clock("mounting"):
        log, config, mounting_report = vehicle_mounting(log, config, options, warnings)
    if (options.alignment is not None and mounting_report
            and mounting_report.get("applied_deg") is not None):
        from .estimation.mounting import turn_alignment

        options = dataclasses.replace(options, alignment=turn_alignment(
            options.alignment, np.radians(mounting_report["applied_deg"])))
    with clock("mag_calibration"):
        log, mag_report = magnetometer_calibration(log, config, warnings, options)
    imu = log.imu
    with clock("imu_increments"):
        t_imu, dt, dtheta, dvel = imu_increments_for_filter(imu)  # a long log's on disk

    # the GNSS error model depends on the fixes and the configuration alone: identified on a
    # second thread while the alignment and the aiding set-up run (see insproc.overlap)
    gnss_model = beside(gnss_error_model.configure, gnss, config, options.gnss_outages)
    alignment = options.alignment
    if alignment is None:
        with clock("alignment"):
            alignment = align(log, config.imu, heading_source=options.heading_source,
                              initial_yaw=options.initial_yaw,
                              initial_yaw_sigma=options.initial_yaw_sigma,
                              window=options.align_window,
                              ground_vehicle=config.aiding.nhc
                              or config.aiding.vehicle in WHEELED_VEHICLES)
    warnings += list(getattr(alignment, "warnings", []))
    layout = error_model.StateLayout(scale_factors=config.imu.estimate_scale_factors)
    with clock("aiding_setup"):
        aiding = aiding_setup(log, config, layout, options.gnss_outages)
    warnings += aiding.warnings
    config, gnss_error_report = gnss_model.result()
    quality = assess_gnss_quality(gnss, config.gnss)  # once: every pass below shares it
    layout, lever_index, delay_index, error_index = gnss_states(config, aiding.layout, gnss,
                                                                quality)
    init = initial_state(alignment, gnss, config, layout, quality)
    init.aux = np.concatenate([aiding.aux_initial,
                               np.zeros(layout.size - aiding.layout.size)])
    rate = config.filter.output_rate_hz
    if not rate > 0:
        raise InsprocError(f"output rate must be positive, got {rate}")
    span = float(t_imu[-1] - t_imu[0])
    if rate > imu.rate_hz and span * imu.rate_hz <= 2 * len(t_imu) + 10:
        # a slow IMU (telemetry logs carry it at a few Hz): no output epochs between its samples
        warnings.append(f"output rate lowered from {rate:g} Hz to the IMU's {imu.rate_hz:.3g} Hz")
        rate = float(imu.rate_hz)
    if span * rate > 2 * len(t_imu) + 10:
        # a clock that jumps far ahead (a damaged time stamp run) would ask for more output
        # epochs than there are IMU samples: refuse before allocating them
        raise InsprocError(
            f"{log.source}: the IMU clock spans {span:.4g} s but holds only {len(t_imu)} "
            f"samples ({imu.rate_hz:.4g} Hz): its time stamps jump (damaged records) or the "
            "output rate exceeds the IMU rate; check 'insproc info' and lower --rate or cut "
            "the log")
    # whole-log coverage: the filter starts at the start of the IMU+GNSS span, from a backward
    # pass when the alignment epoch is later; ``aligned`` keeps the alignment's state
    aligned = init

    def carried_to_log_start(start, at_alignment):
        # with the config and layout in force when called (the tuned ones after tuning)
        return whole_log_start(t_imu, dt, dtheta, dvel, start, at_alignment, gnss, config,
                               options, layout, gnss_measurements(
                                   gnss, config, options.gnss_outages, lever_index,
                                   delay_index, error_index, quality) + aiding.measurements,
                               quality)

    with clock("backward"):
        joined = carried_to_log_start(aligned, alignment)
    init = joined.start

    def output_grid(start):
        # a start before the first IMU increment (a rest period from the first raw sample,
        # whose increment comes with the next one) has no output epoch before that increment:
        # the grid starts there, not a fraction of an interval after it (VTOL: 0.04 s of 6.2 s)
        return np.arange(max(float(start.time_s), float(t_imu[0])), t_imu[-1] + 1e-9, 1.0 / rate)

    output_times = output_grid(init)

    def run_filter(latency_s: float, smooth_too: bool, stage_name: str, start=init):
        g = dataclasses.replace(config.gnss, latency_s=latency_s)
        measurements = (gnss_measurements(gnss, dataclasses.replace(config, gnss=g),
                                          options.gnss_outages, lever_index, delay_index,
                                          error_index, quality)
                        + aiding.measurements + joined.extra_measurements)
        progress = None
        if options.progress is not None:
            progress = lambda frac: options.progress(stage_name, frac)  # noqa: E731
        if stage_name == "forward":  # the final run: its passes timed one by one
            return _filter_and_smooth(t_imu, dt, dtheta, dvel, start, measurements, layout,
                                      config, output_times, smooth_too, progress, clock=clock)
        with clock(stage_name):
            return _filter_and_smooth(t_imu, dt, dtheta, dvel, start, measurements, layout,
                                      config, output_times, smooth_too, progress)

    latency = config.gnss.latency_s
    latency_report = None
    if config.gnss.estimate_latency:
        # a first forward pass gives the attitude to rotate the accelerometers with
        first = run_filter(latency, False, "latency")
        latency_report = estimate_gnss_latency(t_imu, dvel, gnss, first[0])
        if latency_report["observable"]:
            latency = latency_report["latency_s"]
            if delay_index >= 0:
                # the delay state refines the coarse value, starting from its uncertainty
                init = dataclasses.replace(init, P0=init.P0.copy())
                init.P0[delay_index, delay_index] = max(
                    LATENCY_STATE_SIGMA_FACTOR * latency_report["sigma_s"],
                    LATENCY_STATE_MIN_SIGMA_S) ** 2
                init.aux = init.aux.copy()
                init.aux[delay_index - layout.n_imu] = 0.0  # an offset from the new latency
        else:
            warnings.append(f"GNSS latency not observable in this log "
                            f"({latency_report['note']}); kept {latency:.3f} s")
    noise_report = None
    if options.tune:
        from .estimation import tuning

        # the --tune off run's state, restored when the self-test keeps the preset
        untuned = (config, layout, init, alignment, aligned, joined, output_times)
        untuned_aiding = (aiding, (lever_index, delay_index, error_index))
        warnings_untuned = len(warnings)
        with clock("tuning"):
            config, layout, init, noise_report, withheld = identify_noise_model(
                t_imu, dt, dtheta, dvel, init, layout, aiding, gnss, config, options, latency,
                (lever_index, delay_index, error_index), alignment, imu, quality)
            if layout.scale_factors and not untuned[1].scale_factors:
                # the identified model estimates the IMU scale factors: the aux states move
                aiding, (lever_index, delay_index, error_index) = scale_factor_aiding(
                    log, config, options, gnss, quality)
        if options.alignment is None:
            # the alignment ran with the preset: redo it, and the start, with the identified
            # model (see :func:`realigned`)
            with clock("realignment"):
                alignment, aligned, joined = realigned(
                    log, config, options, init, aligned, gnss, layout, quality, warnings,
                    carried_to_log_start, delay_index, first=alignment)
            init = joined.start
            output_times = output_grid(init)
        if config.tuning.self_test_window_s > 0:
            # the identified model replaces the preset only if it predicts withheld GNSS no
            # worse (see tuning.checked); else the run is the --tune off one
            with clock("self_test"):
                noise_report["self_test"] = tuning.checked(
                    withheld, untuned[:3] + (untuned_aiding[0].measurements, untuned_aiding[1]),
                    (config, layout, init, aiding.measurements,
                     (lever_index, delay_index, error_index)), float(t_imu[-1]),
                    config.tuning.self_test_window_s, options.gnss_outages)
            if not noise_report["self_test"]["accepted"]:
                config, layout, init, alignment, aligned, joined, output_times = untuned
                aiding, (lever_index, delay_index, error_index) = untuned_aiding
                del warnings[warnings_untuned:]
        del withheld  # and with it the self-test's decimated log, before the final run
    # after the noise identification, whose passes keep the configured ZUPT/ZARU noise (its IMU
    # figures would otherwise be fitted to the lowered one)
    aiding = rest_noise(aiding, log.imu, config)
    forward, smoothed, innovations, stats = run_filter(latency, config.filter.smooth, "forward",
                                                       init)
    backoff = []
    baseline = (mounting_report or {}).get("first_pass_gnss_rejected")
    for step in ("inflate", "off"):
        # a vehicle constraint that GNSS contradicts must not pull the solution off
        if baseline is None and constraint_check.gnss_suspect(innovations):
            # GNSS often rejected: is it the constraints? a forward pass without them says
            with_them = aiding
            aiding = dataclasses.replace(
                aiding, measurements=constraint_check.backed_off(aiding.measurements, "off"))
            baseline = constraint_check.gnss_rejected_share(
                run_filter(latency, False, "constraint_check", init)[2])
            aiding = with_them
        reason = constraint_check.contradiction(innovations, baseline)
        if reason is None:
            break
        aiding = dataclasses.replace(
            aiding, measurements=constraint_check.backed_off(aiding.measurements, step))
        what = (f"their noise inflated {constraint_check.INFLATION:g}x" if step == "inflate"
                else "switched off for this run")
        warnings.append(f"vehicle constraints (NHC/odometry) disagree with GNSS ({reason}); "
                        f"{what} (check --vehicle, --mounting and --nhc-lever-arm)")
        backoff.append({"step": step, "reason": reason})
        forward, smoothed, innovations, stats = run_filter(latency, config.filter.smooth,
                                                           "forward", init)
    if backoff:
        stats["constraint_backoff"] = backoff
    if log_hints:
        stats["log_hints"] = log_hints
    if mounting_report is not None:
        stats["mounting"] = mounting_report
    if mag_report is not None:
        stats["mag_calibration"] = mag_report
    if noise_report is not None:
        stats["noise_model"] = noise_report
    if gnss_error_report is not None:
        gnss_error_report["receiver_episodes"] = gnss_error_model.receiver_episodes(
            innovations.get("gnss_pos"), gnss)
        stats["gnss_error_model"] = gnss_error_report
    gnss_report = gnss_state_report(forward, layout, init, config, latency)
    if gnss_report:
        stats["gnss_states"] = gnss_report
    stats["installation"] = installation(mounting_report, gnss_report, latency_report, config,
                                         given_gnss, latency, smoothed or forward)
    if options.gnss_outages:
        lever = np.array([r["value"] for r in gnss_report["lever_arm"]]) \
            if "lever_arm" in gnss_report else config.gnss.lever_arm_m
        stats["outage_drift"] = outage_drift(options.gnss_outages, [forward, smoothed], gnss,
                                             lever, log.truth, latency)
    if latency_report is not None:
        stats["gnss_latency"] = latency_report
    stats["gnss_latency_s_used"] = latency
    stats["gnss_lever_arm_m_used"] = [float(x) for x in config.gnss.lever_arm_m]
    stats["gnss_quality"] = quality.report
    if imu_choice is not None:
        stats["imu_choice"] = imu_choice
    # the final run's (after every re-run): coverage, and the check at the alignment epoch
    if joined.backward is not None:
        backward.alignment_check(joined.report, alignment.euler, alignment.euler_sigma,
                                 forward, innovations, stats["updates"], warnings)
    stats["coverage"] = backward.coverage_report(joined.span, forward.time_s, joined.report)
    warnings += coverage_warnings(joined.report)
    stats["yaw_observability"] = yaw_report(  # of the solution the summary's sigmas are of
        forward if smoothed is None else smoothed, innovations,
        log.mag is not None and len(log.mag) > 0, config.aiding.mag_heading,
        stats.get("reacquisition_boosts"))
    stats["aiding"] = aiding.summary
    stats["imu_rate_hz"] = imu.rate_hz
    stats["duration_s"] = float(t_imu[-1] - init.time_s)
    align_dict = alignment.to_json_dict() if hasattr(alignment, "to_json_dict") else {}
    result = RunResult(forward=forward, smoothed=smoothed, innovations=innovations,
                       stats=stats, alignment=align_dict, warnings=warnings)
    from .plausibility import check_solution

    with clock("plausibility"):
        check_solution(result, gnss)  # a physically impossible solution is never a success
    stats["wall_s"] = time.perf_counter() - wall0
    # what is not in a stage above: setting up, GNSS screening, reports
    clock.add("other", stats["wall_s"] - sum(clock.values()),
              time.process_time() - cpu0 - sum(clock.cpu.values()))
    stats["stage_wall_s"] = dict(clock)
    stats["stage_cpu_s"] = dict(clock.cpu)
    return result


def installation(mounting_report, gnss_report, latency_report, config: Config, given_gnss,
                 latency_s: float, solution) -> dict:
    """The run's installation report (:func:`insproc.estimation.observability.
    installation_report`); ``given_gnss``: the GNSS settings before the log's parameters were
    taken, to say where the lever arm and latency came from."""
    from .estimation import observability

    def source(given_flag: bool, flag_now: bool) -> str:
        return "given" if not given_flag else ("log parameters" if not flag_now else "default")
    g = config.gnss
    return observability.installation_report(
        mounting_report, gnss_report, latency_report, g.lever_arm_m,
        source(given_gnss.lever_arm_from_log, g.lever_arm_from_log), latency_s,
        source(given_gnss.latency_from_log, g.latency_from_log),
        observability.motion_excitation(solution))


def vehicle_mounting(log: Log, config: Config, options: SolveOptions, warnings: list[str]):
    """The log and configuration with the IMU turned into the vehicle frame when a vehicle
    constraint (NHC, odometry, ZUPT on a walker) is used, and the mounting report (None when
    not used).

    ``[aiding] mounting`` "auto" runs the log once without the constraints (forward and
    smoother) and takes the mounting from it (:mod:`insproc.estimation.mounting`); a given
    (roll, pitch, yaw) is applied as it is; "off", or ``mount_pitch``/``mount_yaw`` set, leave
    the samples alone."""
    from .estimation import mounting

    a = config.aiding
    uses_odometry = a.odometry and log.odometry is not None and len(log.odometry) > 0
    walker = a.zupt and a.vehicle == "pedestrian"
    if not (a.nhc or uses_odometry or walker) or a.mounting == "off" or a.mount_pitch \
            or a.mount_yaw:
        return log, config, None
    if a.mounting != "auto":
        rpy = np.asarray(a.mounting, float)
        report = {"source": "given", "applied_deg": np.degrees(rpy).tolist()}
    else:
        off = dataclasses.replace(a, nhc=False, odometry=False, mounting="off")
        flt = dataclasses.replace(config.filter, smooth=True, reacquire_rerun=False)
        gnss = dataclasses.replace(config.gnss, estimate_latency=False)
        first = solve(log, dataclasses.replace(config, aiding=off, filter=flt, gnss=gnss),
                      dataclasses.replace(options, choose_imu=False, progress=None))
        report = mounting.estimate_mounting(
            first.best, a.nhc_lever_arm_m, max(mounting.MIN_SPEED_M_S, a.nhc_min_speed_m_s),
            average_s=mounting.WALKER_AVERAGE_S if walker and not a.nhc else 0.0)
        report["source"] = "auto"
        report["first_pass_gnss_rejected"] = constraint_check.gnss_rejected_share(
            first.innovations)
        rpy = mounting.applicable_mounting(report, constraints=a.nhc or uses_odometry)
        if rpy is None:
            reason = report.get("note") or ", ".join(
                f"{n} {r['value_deg']:+.1f} +/- {r['sigma_deg']:.1f} deg" for n, r in
                report["axes"].items() if n != "roll") + ": too uncertain to apply"
            acts = ("NHC/odometry act on the IMU axes" if a.nhc or uses_odometry
                    else "the solution's attitude is the IMU's")
            warnings.append(f"IMU mounting on the vehicle not estimated ({reason}); {acts}: "
                            "give --mounting R,P,Y if the IMU is not aligned with the vehicle")
            report["applied_deg"] = None
            return log, config, report
        report["applied_deg"] = np.degrees(rpy).tolist()
        if not np.any(rpy):
            return log, config, report  # a walker whose angles are all within their noise
        if np.max(np.abs(rpy)) > mounting.LARGE_ANGLE:
            angles = " and ".join(
                f"{report['axes'][n]['value_deg']:+.1f} +/- {report['axes'][n]['sigma_deg']:.1f} "
                f"deg in {n}" for i, n in ((2, "yaw"), (1, "pitch"), (0, "roll")) if rpy[i])
            warnings.append(
                f"the IMU is mounted {angles} off the vehicle's axes (from a first pass without "
                "NHC/odometry); applied, so the solution's attitude is the vehicle's "
                "(--mounting R,P,Y or off overrides)")
    log, config = mounting.apply_mounting(log, config, rpy)
    return log, config, report


def magnetometer_calibration(log: Log, config: Config, warnings: list[str],
                             options: SolveOptions):
    """The log with its magnetometer calibrated (hard iron, soft-iron scale where the motion
    shows it) when magnetic heading aiding is on and the log does not say the offsets are
    applied, and the calibration report (None when nothing was tried); see
    :mod:`insproc.estimation.mag_calibration`. When the fits to the samples alone are refused,
    a first pass without the magnetometer (forward and smoother, the same GNSS) gives the
    attitude for the attitude-referenced fit, and a second with its calibration refines it."""
    from .estimation import mag_calibration

    a = config.aiding
    mag = log.mag
    if (not a.mag_heading or a.mag_calibration == "off" or mag is None or mag.calibrated
            or len(mag) < 10):
        return log, None
    report, calibrated = mag_calibration.calibrate_log(
        log, warnings, ground_vehicle=a.nhc or a.vehicle in WHEELED_VEHICLES + ("pedestrian",),
        attitude_fit_follows=True)
    if calibrated is None and mag_calibration.needs_attitude_fit(report):
        def attitude_pass(with_mag):  # forward and smoother, ``with_mag`` aiding (or none)
            return solve(dataclasses.replace(log, mag=with_mag or log.mag), dataclasses.replace(
                config, aiding=dataclasses.replace(a, mag_heading=with_mag is not None,
                                                   mounting="off"),
                filter=dataclasses.replace(config.filter, smooth=True, reacquire_rerun=False)),
                dataclasses.replace(options, choose_imu=False, progress=None, tune=False)).best
        report, calibrated = mag_calibration.calibrate_log_from_attitude(
            log, attitude_pass, warnings, report)
    elif calibrated is None:
        warnings.append(f"magnetometer calibration from the log refused: {report['note']}")
    if calibrated is not None:
        log = dataclasses.replace(log, mag=calibrated)
    return log, report


def _with_error_states(config: Config, layout, init, aiding, gnss, quality=None):
    """Layout and start with the correlated GNSS error states sized for ``config``'s position
    sigma scale (unchanged when those states are off)."""
    if not config.gnss.correlated_errors:
        return layout, init
    new, *_ = gnss_states(config, aiding.layout, gnss, quality)
    P0 = init.P0.copy()
    for name in ERROR_STATES:
        i = new.aux_index(name)
        P0[i, :] = P0[:, i] = 0.0
        P0[i, i] = new.aux[i - new.n_imu].sigma0 ** 2
    return new, dataclasses.replace(init, P0=P0)


def realigned(log, config, options, init, aligned, gnss, layout, quality, warnings,
              start_from, delay_index=-1, first=None):
    """The alignment redone with the identified IMU model ``config.imu``, its filter state
    (auxiliary states as in ``aligned``; a GNSS delay state keeps the start ``init`` gave it)
    and the whole-log start from it (``start_from(state, alignment)``, see
    :func:`whole_log_start`). The first alignment ran with the preset, whose sigmas decide how
    it levels, whether it gyrocompasses and which gyro bias it takes: with the consumer preset
    on a navigation-grade IMU it aligned in motion, took the horizontal Earth rate (10 deg/h)
    as gyro bias and levelled to 0.18 deg at a 1.5 deg sigma; the filter, given the identified
    small process noise, never recovered from that start (smoothed roll and pitch 9 arcsec off
    at a 2 arcsec sigma, 26-34 % of epochs inside 2 sigma).

    ``first``: the first alignment. One made in motion keeps its epoch and heading when the
    redone one takes the same heading source and is no better than a near-tie in yaw sigma
    (see :func:`keeps_first_alignment`); the start is still rebuilt with the identified model."""
    from .estimation import imu_noise
    from .estimation.align import align

    new = align(log, config.imu, heading_source=options.heading_source,
                initial_yaw=options.initial_yaw, initial_yaw_sigma=options.initial_yaw_sigma,
                window=options.align_window,
                ground_vehicle=config.aiding.nhc or config.aiding.vehicle in WHEELED_VEHICLES,
                # the rest periods depend on the samples only: the first alignment's
                periods=None if first is None else first.stationary_periods)
    if first is not None and keeps_first_alignment(first, new):
        new = first
    fresh = initial_state(new, gnss, config, layout, quality)
    fresh.aux = aligned.aux.copy()
    if delay_index >= 0:
        k = delay_index - layout.n_imu
        fresh.aux[k] = init.aux[k]
        fresh.P0[delay_index, delay_index] = init.P0[delay_index, delay_index]
    joined = start_from(fresh, new)
    # its rest noise against the identified white noise is no news: that noise was identified
    # from the motion, above the rest figure on purpose (the summary gives both)
    said = [w for w in getattr(new, "warnings", []) if not imu_noise.is_noise_comparison(w)]
    warnings += [w for w in said if w not in warnings]
    return new, fresh, joined


def keeps_first_alignment(first, new) -> bool:
    """Whether realignment keeps the ``first`` alignment over the ``new`` one: both made in
    motion from the same heading source, the new yaw sigma within the alignment's own near-tie
    tolerance of the first (``align.CHOICE_SIGMA_FACTOR`` / ``CHOICE_SIGMA_MARGIN``). Without a
    rest the identified model neither levels nor gyrocompasses differently; it only moves the
    candidates' sigmas by a little (the gyro bias sigma that turns a course back to its
    epoch), and that was enough to move the alignment to another epoch of a never-at-rest
    slow rover, whose whole-log run then settled 12-27 deg off in yaw at a 7-12 deg sigma
    (12 % of epochs inside 2 sigma, against 100 % from the first alignment)."""
    from .estimation.align import CHOICE_SIGMA_FACTOR, CHOICE_SIGMA_MARGIN

    if getattr(first, "stationary", True) or getattr(new, "stationary", True):
        return False
    if getattr(first, "heading_source", None) != getattr(new, "heading_source", None):
        return False
    s_first, s_new = float(first.euler_sigma[2]), float(new.euler_sigma[2])
    return s_first <= max(s_new * CHOICE_SIGMA_FACTOR, s_new + CHOICE_SIGMA_MARGIN)


def scale_factor_aiding(log, config, options, gnss, quality):
    """The aiding setup and the GNSS states' indices (lever arm, delay, error) for the layout
    with the IMU scale-factor states, which noise identification switched on
    (:mod:`insproc.estimation.scale_factor_id`): every aux state sits ``N_SCALE`` further on."""
    aiding = aiding_setup(log, config, error_model.StateLayout(scale_factors=True),
                          options.gnss_outages)
    _, *indices = gnss_states(config, aiding.layout, gnss, quality)
    return aiding, tuple(indices)


def identify_noise_model(t_imu, dt, dtheta, dvel, init, layout, aiding, gnss, config, options,
                         latency_s, indices, alignment, imu, quality=None):
    """The configuration (and layout, start) with the noise model identified by
    :func:`insproc.estimation.tuning.identify`, its report, and the self-test's pass
    (``withheld((config, layout, start), windows) -> outage rows``, see
    :func:`insproc.estimation.tuning.checked`). Its forward passes run on
    ``config.tuning.window_s`` of the log after the start, with the IMU increments summed down
    to ``max_imu_rate_hz`` and the covariance stepped by ``covariance_step_s``."""
    from .estimation import scale_factor_id, tuning

    tc = config.tuning
    rate = 1.0 / float(np.median(dt))
    k = max(1, int(rate / tc.max_imu_rate_hz + 1e-9)) if tc.max_imu_rate_hz > 0 else 1

    def decimated(t0, t1):
        # whole groups of k samples from t0 to t1, the first ending at t0
        i0 = int(np.searchsorted(t_imu, t0))
        first = max(0, i0 - k + 1)
        n = (min(int(np.searchsorted(t_imu, t1, side="right")), len(t_imu)) - first) // k
        seg = slice(first, first + n * k)
        return (np.ascontiguousarray(t_imu[seg][k - 1::k]), dt[seg].reshape(n, k).sum(axis=1),
                dtheta[seg].reshape(n, k, 3).sum(axis=1), dvel[seg].reshape(n, k, 3).sum(axis=1))

    t_q, dt_q, dth_q, dv_q = decimated(init.time_s, init.time_s + tc.window_s)
    n = len(t_q)
    out_q = np.array([init.time_s])  # no outputs needed: the innovations are the result
    # GNSS thinned to at most max_gnss_rate_hz (white receiver noise scales the same at any
    # rate; updates are most of a pass's cost)
    gnss_rate = (len(gnss) - 1) / max(float(gnss.time_s[-1] - gnss.time_s[0]), 1e-9)
    every = max(1, int(gnss_rate / tc.max_gnss_rate_hz + 0.5)) if tc.max_gnss_rate_hz > 0 else 1
    gnss_q = GnssData(**{f.name: (np.ascontiguousarray(v[::every]) if isinstance(v, np.ndarray)
                                  else v)
                         for f in dataclasses.fields(gnss) for v in [getattr(gnss, f.name)]})
    quality = assessed(gnss, config.gnss, quality)
    quality_q = assess_gnss_quality(gnss_q, config.gnss)  # the thinned fixes, once

    def quick(cfg: Config, outages, gnss_indices=indices):
        # the candidate's filter settings and GNSS measurements for a quick pass
        cfg = dataclasses.replace(cfg, filter=dataclasses.replace(
            cfg.filter, max_propagation_step_s=max(cfg.filter.max_propagation_step_s,
                                                   tc.covariance_step_s)))
        g = dataclasses.replace(cfg.gnss, latency_s=latency_s)
        return cfg, gnss_measurements(gnss_q, dataclasses.replace(cfg, gnss=g), outages,
                                      *gnss_indices, quality_q)

    def evaluate(cfg: Config):
        lay, start = _with_error_states(cfg, layout, init, aiding, gnss, quality)
        # a candidate with the IMU scale-factor states (scale_factor_id): the aux states move
        lay, start, idx = scale_factor_id.with_scale_states(lay, start, cfg.imu, indices) \
            if cfg.imu.estimate_scale_factors else (lay, start, indices)
        # INS and GNSS only: the vehicle constraints and the other aiding keep their configured
        # noise in the final run, and one that is wrong (a false rest, a crooked mounting) must
        # not be "explained" by the IMU noise model (see tuning.SCORED_RECORDS)
        cfg, meas = quick(cfg, options.gnss_outages, idx)
        return _filter_and_smooth(t_q, dt_q, dth_q, dv_q, start, meas, lay, cfg, out_q, False,
                                  None)[2]

    whole_log = {}  # start time -> the decimated IMU from there to the end

    def withheld(run, windows):
        # the self-test (tuning.checked): a quick pass over the whole log from the run's start
        # with every aid of the final run, GNSS withheld over the windows too; the forward
        # solution inside them against the withheld fixes; ``run`` is (config, layout, start,
        # aiding measurements, GNSS state indices) of that run
        cfg, lay, start, aid, idx = run
        cfg, meas = quick(cfg, list(options.gnss_outages) + list(windows), idx)
        # decimated once per start, not once per pass (3 passes per model, and both models
        # usually start at the same epoch): on the 1 h log each decimation is 0.1 CPU-s
        key = float(start.time_s)
        if key not in whole_log:
            whole_log[key] = decimated(start.time_s, t_imu[-1])
        t_w, dt_w, dth_w, dv_w = whole_log[key]
        out_t = np.concatenate([np.arange(a, a + d, 0.5) for a, d in windows]) - latency_s
        out_t = out_t[(out_t >= start.time_s) & (out_t <= t_w[-1])]
        fwd = _filter_and_smooth(t_w, dt_w, dth_w, dv_w, start, meas + aid, lay, cfg, out_t,
                                 False, None)[0]
        rows = outage_drift(windows, [fwd], gnss, cfg.gnss.lever_arm_m, None, latency_s)
        for r in rows:  # the fixes' sigma as this run's model takes it
            if "reference_sigma_h_end_m" in r.get("forward", {}):
                r["forward"]["reference_sigma_h_end_m"] *= cfg.gnss.pos_sigma_scale
        return rows

    tuned, report = tuning.identify(evaluate, config, alignment, imu,
                                    (float(init.time_s), float(init.time_s) + tc.window_s))
    if tc.scale_factors:
        tuned, report["scale_factors"] = scale_factor_id.identify(
            evaluate, lambda inn: tuning.innovation_loglik(inn, config.filter.gate_probability,
                                                           tc.trim_fraction)[0],
            tuned, scale_factor_id.excitation(dt_q, dth_q))
        # reported with the other identified parameters
        report["parameters"].update(report["scale_factors"].pop("parameters"))
    report["pass"] = {"window_s": float(t_q[-1] - init.time_s) if n else 0.0,
                      "imu_rate_hz": rate / k, "gnss_every": every,
                      "covariance_step_s": tc.covariance_step_s}
    layout, init = _with_error_states(tuned, layout, init, aiding, gnss, quality)
    if tuned.imu.estimate_scale_factors:
        layout, init, _ = scale_factor_id.with_scale_states(layout, init, tuned.imu)
    return tuned, layout, init, report, withheld


def choose_imu(log: Log, config: Config, options: SolveOptions):
    """The log with the IMU that fits the GNSS best, and the scores of the candidates.

    Candidates are the IMU streams at the primary one's rate; each gets a forward run (no
    smoother); the score is the fraction of GNSS velocity updates (position
    when there is no velocity) that the chi-square gate rejected. Returns ``(log, None)`` when
    there is nothing to choose.
    """
    # scored after the alignment epoch only (no backward pass), to keep it quick
    options = dataclasses.replace(options, whole_log=False)
    rate = log.imu.rate_hz
    candidates = [i for i in [log.imu, *log.other_imus]
                  if abs(i.rate_hz - rate) < 0.1 * rate and len(i) > 0.9 * len(log.imu)]
    if len(candidates) < 2:
        return log, None
    quick = dataclasses.replace(config, filter=dataclasses.replace(config.filter, smooth=False))
    # chosen on all the GNSS: outages withheld on purpose test the chosen IMU, not the choice
    quick_opts = dataclasses.replace(options, choose_imu=False, progress=None, gnss_outages=[],
                                     tune=False)
    scores = {}
    for cand in candidates:
        trial = dataclasses.replace(log, imu=cand,
                                    other_imus=[i for i in candidates if i is not cand])
        opts = quick_opts if options.progress is None else dataclasses.replace(
            quick_opts, progress=lambda s, f, n=cand.name: options.progress(f"IMU {n}: {s}", f))
        try:
            result = solve(trial, quick, opts)
        except InsprocError:
            scores[cand.name] = float("inf")
            continue
        upd = result.stats["updates"]
        key = "gnss_vel" if upd.get("gnss_vel", {}).get("used", 0) else "gnss_pos"
        tried = upd[key]["used"] + upd[key]["rejected"]
        scores[cand.name] = upd[key]["rejected"] / tried if tried else float("inf")
    best = min(candidates, key=lambda c: scores[c.name])
    chosen = dataclasses.replace(log, imu=best,
                                 other_imus=[i for i in log.other_imus + [log.imu] if i is not best],
                                 warnings=list(log.warnings))
    if best is not log.imu:
        listing = ", ".join(f"{n} {v:.0%}" for n, v in scores.items())
        chosen.warnings.append(
            f"using IMU {best.name} instead of {log.imu.name}: it fits the GNSS best (updates "
            f"rejected by the gate: {listing}); --imu N chooses one yourself")
    return chosen, {"chosen": best.name, "rejected_fraction": scores}


def _filter_and_smooth(t_imu, dt, dtheta, dvel, init, measurements, layout, config,
                       output_times, smooth_too, progress, earth_rate=OMEGA_IE, clock=None):
    """Forward filter and (optionally) smoother: (forward, smoothed or None, innovations, stats).

    ``clock`` (a :class:`StageClock`): adds the time of the first forward pass ("forward"),
    its re-runs ("forward_reruns"), the smoother ("smoother") and the solutions taken from
    the states ("output").

    ``earth_rate`` (rad/s): Earth's rotation rate of the run; ``-OMEGA_IE`` for increments
    that run backwards in time (see :func:`insproc.estimation.ekf.run_forward`).

    When the forward filter had to re-acquire after an outage and the smoother will run, the
    forward pass is repeated with the process noise over each such outage raised to the drift
    it showed (:func:`insproc.estimation.ekf.reacquisition_boosts`)."""
    policies = FilterPolicies.from_config(config.filter)
    clock = StageClock() if clock is None else clock

    def forward_pass(boosts=()):
        return run_forward(t_imu, dt, dtheta, dvel, init, measurements, layout,
                           error_model.noise_vector(config.imu, layout), output_times,
                           gate_probability=config.filter.gate_probability,
                           max_step=config.filter.max_propagation_step_s,
                           reacquire_s=config.filter.reacquire_after_s,
                           reacquire_vouched_s=config.filter.reacquire_vouched_after_s,
                           gap=(gap_threshold_s(t_imu, config.filter.gap_factor),
                                config.filter.gap_accel_sigma_m_s2,
                                config.filter.gap_rate_sigma_rad_s),
                           progress=progress, noise_boosts=boosts, earth_rate=earth_rate,
                           policies=policies)

    with clock("forward"):
        run = forward_pass()
    try:
        first = run.stats["reacquisitions"]
        boosts: dict = {}
        for _ in range(REACQUIRE_RERUNS if smooth_too and policies.reacquire_rerun else 0):
            # the process noise drives only part of the covariance growth, so one boost may not
            # be enough: repeat (a few times at most) while an outage still ends in a
            # re-acquisition
            new = reacquisition_boosts(run)
            if not new:
                break
            for t0, t1, factor in new:
                boosts[(t0, t1)] = min(boosts.get((t0, t1), 1.0) * factor, MAX_NOISE_BOOST)
            run.close()
            with clock("forward_reruns"):
                run = forward_pass([(a, b, f) for (a, b), f in boosts.items()])
        if boosts:
            run.stats["reacquisition_boosts"] = [
                {"start_s": a, "end_s": b, "noise_factor": f} for (a, b), f in boosts.items()]
            run.stats["reacquisitions_first_pass"] = first
        sel = np.flatnonzero(run.is_output)
        st = run.store
        times = run.epoch_time_s[sel]
        # the covariances are read from the store a block at a time, not copied whole
        with clock("output"):
            forward = solution_from_states("forward", times, np.asarray(st.nav[sel]),
                                           np.asarray(st.corr[sel]), np.asarray(st.aux[sel]),
                                           EpochRows(st.p_post, sel), layout)
        smoothed = None
        if smooth_too:
            t_s = time.perf_counter()
            with clock("smoother"):
                nav, corr, aux, P = smooth(run, covariance_rows=True)
            with clock("output"):
                smoothed = solution_from_states("smoothed", times, nav, corr, aux, P, layout)
            run.stats["smoother_wall_s"] = time.perf_counter() - t_s
    finally:
        # also on a failed re-run (its own store is closed by run_forward) and on Ctrl-C
        run.close()
    return forward, smoothed, run.innovations, run.stats
