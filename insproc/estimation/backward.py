"""Time-reversed processing: navigate from the alignment epoch back to the start of the log, and
join that to the forward solution so that ``solve`` covers the whole IMU+GNSS span.

Time reversal. With ``tau = T - t`` the strapdown equations keep their form when the same
forward kernels are fed

* the IMU increments in reverse order, gyro increments negated, accelerometer increments as
  they are; an increment covers the interval ending at its stamp, so in reversed time it ends
  at the other end of that interval (``T - (t - dt)``);
* the velocity negated (``dr/dtau = -dr/dt``), the attitude unchanged;
* the gyro biases negated (the gyro reads ``-w``), accelerometer biases and scale factors
  unchanged;
* Earth's rotation rate negated: Coriolis and Earth-rate terms are odd in the rates, so the
  reversed world is a valid world with the Earth spinning the other way; normal gravity (its
  centrifugal part is even in the rate) is unchanged.

The measurements transform with the state (:data:`VALUE_SIGN`): GNSS position, baro, ZUPT, NHC
and magnetometer heading unchanged; GNSS velocity and odometer speed negated; the ZARU value
(the mean *raw* gyro rate) negated. A measurement's time is its fix time (the latency already
removed), mapped by ``T - t``; an estimated extra GNSS delay changes sign (a fix late in
forward time is early in reversed time). First-order Gauss-Markov states are time-symmetric.

Joining (:func:`whole_log_start`): the backward pass is a forward filter on the reversed data,
from the alignment state to the first epoch with IMU and GNSS. Its state there starts the
ordinary forward filter and RTS smoother over the whole log, so the result is one trajectory
from one pass over the data. The start covariance is the backward pass's, inflated by
:data:`START_INFLATION` in sigma: the start then carries 1/9 of the information the backward
pass drew from the data the forward pass uses again, so counting it twice makes the sigmas
at most about 5 % optimistic. The alignment's heading, the one piece of information the data
may not hold, is applied again at the alignment epoch as a measurement
(:class:`AlignmentHeading`); its innovation is the check that the whole-log run agrees with
the alignment.

The inflation is gap-aware. It pays for data used twice, so it is only due when the backward
pass used data: when the alignment epoch is less than :data:`MIN_BACKWARD_S` after the start
(a rest period detected a fraction of a second into the log, an IMU gap before it), the pass
is a prediction only, IMU mechanization and covariance growth with no measurement, and its
state starts the forward filter as it is (inflation 1): nothing of the alignment is thrown
away, and the forward run still uses every measurement once.

Nothing here calls the filter kernels directly: the caller passes the pipeline's run function.
"""

from __future__ import annotations

import copy
import dataclasses
import time

import numpy as np

from ..errors import InsprocError
from ..nav.attitude import quat_from_euler, quat_to_dcm
from ..nav.earth import OMEGA_IE
from ..solution import NavSolution
from .aiding import MagHeading
from .ekf import InitialState
from .error_model import BG, IMU_CORR_SIZE, VEL, StateLayout
from .measurements import Measurement

#: sign of each measurement's values under time reversal, by measurement name; a measurement
#: not listed has no known reversal and stops the backward pass (no silent wrong physics)
VALUE_SIGN = {"gnss_pos": 1.0, "gnss_vel": -1.0, "baro": 1.0, "zupt": 1.0, "zaru": -1.0,
              "nhc": 1.0, "odometry": -1.0, "mag_heading": 1.0, "alignment_heading": 1.0}
#: auxiliary states that change sign under time reversal (an extra delay of the fixes)
ODD_AUX_STATES = ("gnss_delay",)
#: the backward pass uses the measurements when the alignment epoch is this much later than
#: where the solution should start, s; closer, it is a prediction only (see the module doc).
#: Not shorter: its start inflation (START_INFLATION) assumes that the data it shares with the
#: forward run carries real information; over a fraction of a second at rest it would only
#: throw away most of the alignment's (a heading sigma at rest then shrank from 10 to 1.9 deg
#: over 300 s, tests/test_heading_at_rest.py). Free-inertial growth over this long is small.
MIN_BACKWARD_S = 2.0
#: IMU data before the first GNSS fix is navigated backwards, IMU only (with ZUPT/ZARU where
#: the vehicle rests), for at most this long, s: the RTS smoother then gives it the sigma that
#: grows from the first fix back in time. Longer than this, a consumer IMU's free-inertial
#: error (tens of metres after 10-20 s, growing with the cube of time) says nothing useful.
MAX_IMU_ONLY_S = 10.0
#: the backward pass's start covariance is inflated by this factor in sigma (see module doc)
START_INFLATION = 3.0
#: the alignment heading is re-applied at the alignment epoch only when it is this good, rad
MAX_REAPPLIED_YAW_SIGMA = np.radians(20.0)
#: output rate of the backward pass (only its last state and a coarse track are kept), Hz
BACKWARD_OUTPUT_RATE_HZ = 1.0
#: disagreements with the alignment beyond this many sigma are reported
CHECK_SIGMAS = 3.0


# --- the reversal transforms -------------------------------------------------------------------

def reverse_imu(t_imu, dt, dtheta, dvel, origin: float):
    """IMU increments of the time-reversed run ``tau = origin - t``: ``(tau, dt, dtheta,
    dvel)`` in increasing ``tau``. Increment ``k`` covers ``(t_k - dt_k, t_k]``; reversed it
    covers ``[origin - t_k, origin - t_k + dt_k)`` and is stamped at its end."""
    t_imu = np.asarray(t_imu, float)
    dt = np.asarray(dt, float)
    return ((origin - (t_imu - dt))[::-1].copy(), dt[::-1].copy(),
            -np.asarray(dtheta, float)[::-1], np.asarray(dvel, float)[::-1].copy())


def reverse_measurement(m: Measurement, origin: float) -> Measurement:
    """A copy of ``m`` for the reversed run: times ``origin - t`` in increasing order, values
    with the sign :data:`VALUE_SIGN` gives, sigmas unchanged."""
    if m.name not in VALUE_SIGN:
        raise InsprocError(f"measurement '{m.name}' has no time-reversal rule; the log before "
                           "the alignment epoch cannot be processed backwards")
    out = copy.copy(m)
    out.time_s = (origin - m.time_s)[::-1].copy()
    out.values = VALUE_SIGN[m.name] * m.values[::-1]
    out.sigma = m.sigma[::-1].copy()
    return out


def state_signs(layout: StateLayout) -> np.ndarray:
    """Sign of each error state under time reversal (velocity, gyro bias and odd aux states
    change sign)."""
    s = np.ones(layout.size)
    s[VEL] = -1.0
    s[BG] = -1.0
    for name in ODD_AUX_STATES:
        try:
            s[layout.aux_index(name)] = -1.0
        except KeyError:
            pass
    return s


def reverse_initial_state(init: InitialState, layout: StateLayout, origin: float) -> InitialState:
    """``init`` as the start of the reversed run (its own inverse with the same ``origin``)."""
    s = state_signs(layout)
    corr = np.asarray(init.imu_corr, float).copy()
    corr[3:6] *= -1.0
    aux = np.asarray(init.aux, float) * s[layout.n_imu:]
    return InitialState(time_s=origin - init.time_s, lla=np.asarray(init.lla, float).copy(),
                        vel_ned=-np.asarray(init.vel_ned, float), quat=np.asarray(init.quat,
                                                                                float).copy(),
                        P0=init.P0 * np.outer(s, s), imu_corr=corr, aux=aux)


def forward_time_solution(sol: NavSolution, layout: StateLayout, origin: float) -> NavSolution:
    """The reversed run's solution in forward time: rows in increasing ``t = origin - tau``,
    velocity, gyro biases and odd aux states negated, sigmas unchanged."""
    r = slice(None, None, -1)
    extra = {k: (-v[r] if k in ODD_AUX_STATES else v[r].copy()) for k, v in sol.extra.items()}
    return dataclasses.replace(
        sol, label=sol.label, time_s=(origin - sol.time_s)[r], lla=sol.lla[r].copy(),
        vel_ned=-sol.vel_ned[r], euler=sol.euler[r].copy(), pos_sigma_ned=sol.pos_sigma_ned[r],
        vel_sigma_ned=sol.vel_sigma_ned[r], euler_sigma=sol.euler_sigma[r],
        accel_bias=sol.accel_bias[r].copy(), gyro_bias=-sol.gyro_bias[r],
        accel_bias_sigma=sol.accel_bias_sigma[r], gyro_bias_sigma=sol.gyro_bias_sigma[r],
        pos_cov_ned=sol.pos_cov_ned[r], extra=extra,
        extra_sigma={k: v[r] for k, v in sol.extra_sigma.items()},
        extra_units=dict(sol.extra_units))


# --- spans -------------------------------------------------------------------------------------

def imu_gnss_span(t_imu: np.ndarray, gnss_times: np.ndarray) -> tuple[float, float]:
    """(first, last) time at which both the IMU and (usable) GNSS exist, s."""
    if not len(gnss_times):
        return float(t_imu[0]), float(t_imu[0])
    return (max(float(t_imu[0]), float(np.min(gnss_times))),
            min(float(t_imu[-1]), float(np.max(gnss_times))))


def navigation_start(t_imu: np.ndarray, span: tuple[float, float]) -> float:
    """Where the solution should start: the start of the IMU+GNSS span, or up to
    :data:`MAX_IMU_ONLY_S` earlier when the IMU starts before the first GNSS fix."""
    t_imu0, s0 = float(t_imu[0]), float(span[0])
    if not t_imu0 < s0 - MIN_BACKWARD_S:
        return s0
    return max(t_imu0, s0 - MAX_IMU_ONLY_S)


def imu_only_report(t_imu0: float, span: tuple[float, float], start_s: float) -> dict:
    """``stats.coverage.imu_only``: the IMU data before the first GNSS fix, the part of it the
    solution (starting at ``start_s``) covers, and the part it does not with the reason; empty
    when the IMU does not start before the first fix."""
    s0 = float(span[0])
    if not t_imu0 < s0 - MIN_BACKWARD_S:
        return {}
    report = {"span_s": [float(t_imu0), s0], "navigated_s": [min(float(start_s), s0), s0]}
    if start_s > t_imu0 + MIN_BACKWARD_S:
        report["not_navigated_s"] = [float(t_imu0), min(float(start_s), s0)]
        report["reason"] = (f"IMU only, more than {MAX_IMU_ONLY_S:g} s before the first GNSS "
                            "fix (and not at rest there): free-inertial drift is unbounded")
    return report


def coverage_report(span, sol_times, join: dict) -> dict:
    """``stats.coverage``: the IMU+GNSS span, the solution's span, the covered fraction, and
    ``join`` (the report of :func:`whole_log_start`: alignment epoch, method, backward span)."""
    s0, s1 = span
    a, b = (float(sol_times[0]), float(sol_times[-1])) if len(sol_times) else (s1, s1)
    covered = max(0.0, min(b, s1) - max(a, s0))
    frac = covered / (s1 - s0) if s1 > s0 else 1.0
    return {"imu_gnss_span_s": [s0, s1], "solution_span_s": [a, b],
            "fraction_covered": float(min(1.0, frac)), **join}


def format_coverage(cov: dict) -> list[str]:
    """One or two lines for the solve summary."""
    if not cov:
        return []
    s0, s1 = cov["imu_gnss_span_s"]
    a, b = cov["solution_span_s"]
    lines = [f"coverage: solution {a:.1f}-{b:.1f} s, {100 * cov['fraction_covered']:.1f} % of "
             f"the IMU+GNSS span {s0:.1f}-{s1:.1f} s"]
    imu_only = cov.get("imu_only")
    if imu_only:
        a0, a1 = imu_only["navigated_s"]
        if a1 > a0:
            lines.append(f"          IMU only before the first GNSS fix: {a0:.1f}-{a1:.1f} s "
                         "navigated (its sigma grows back in time from the fix)")
        if imu_only.get("not_navigated_s"):
            b0, b1 = imu_only["not_navigated_s"]
            lines.append(f"          not navigated: {b0:.1f}-{b1:.1f} s ({imu_only['reason']})")
    back = cov.get("backward")
    if back:
        what = "pass" if back.get("measurements", True) else "prediction (IMU only)"
        lines.append(f"          aligned at t={cov['alignment_time_s']:.1f} s; backward {what} "
                     f"{back['span_s'][1]:.1f} -> {back['span_s'][0]:.1f} s started the "
                     "forward filter + smoother over the whole log")
    elif cov.get("not_covered"):
        lines.append(f"          not covered: {cov['not_covered']}")
    return lines


# --- the join ----------------------------------------------------------------------------------

class AlignmentHeading(MagHeading):
    """The alignment's heading as a measurement at the alignment epoch: the body vector that
    pointed north in the alignment's attitude must point north (azimuth 0) in the estimate.
    Its innovation says whether the whole-log run agrees with the alignment."""

    name = "alignment_heading"

    def __init__(self, time_s: float, quat, yaw_sigma: float):
        north_b = quat_to_dcm(np.asarray(quat, float))[0, :]
        super().__init__(np.array([float(time_s)]), north_b[None, :], np.array([yaw_sigma]),
                         0.0)


@dataclasses.dataclass
class WholeLogStart:
    """Where the whole-log forward filter starts, and what to add to its measurements."""

    start: InitialState
    extra_measurements: list
    report: dict
    backward: NavSolution | None = None  #: the backward pass in forward time (coarse)
    span: tuple[float, float] | None = None  #: the IMU+GNSS span, s


def _start_from_backward(sol: NavSolution, layout: StateLayout, prior: InitialState,
                         t_imu: np.ndarray, inflation: float = START_INFLATION) -> InitialState:
    """Initial state at the backward solution's first row (forward time), with its sigmas
    inflated by ``inflation`` (START_INFLATION, or 1 after a prediction-only pass), IMU sensor
    error sigmas never above the prior's; aux states
    (constants such as a lever arm, or slow biases) start at the backward estimate with the
    prior's sigma, so that the whole-log run estimates them afresh and reports their
    observability against the prior."""
    k = 0
    t0 = float(t_imu[int(np.argmin(np.abs(t_imu - sol.time_s[k])))])
    n = layout.size
    sig = np.zeros(n)
    sig[0:3] = sol.pos_sigma_ned[k]
    sig[3:6] = sol.vel_sigma_ned[k]
    level = max(sol.euler_sigma[k, 0], sol.euler_sigma[k, 1])
    sig[6:9] = [level, level, sol.euler_sigma[k, 2]]
    sig[9:12] = sol.accel_bias_sigma[k]
    sig[12:15] = sol.gyro_bias_sigma[k]
    corr = np.zeros(IMU_CORR_SIZE)
    corr[0:3] = sol.accel_bias[k]
    corr[3:6] = sol.gyro_bias[k]
    if layout.scale_factors:
        corr[6:9], corr[9:12] = sol.extra["accel_scale"][k], sol.extra["gyro_scale"][k]
        sig[15:18], sig[18:21] = sol.extra_sigma["accel_scale"][k], sol.extra_sigma["gyro_scale"][k]
    aux = np.zeros(len(layout.aux))
    for i, a in enumerate(layout.aux):
        aux[i] = sol.extra[a.name][k, 0]
        sig[layout.n_imu + i] = sol.extra_sigma[a.name][k, 0]
    back_yaw = sig[8]
    sig *= inflation
    prior_sig = np.sqrt(np.diagonal(prior.P0))
    # the yaw: where the backward pass learnt little about it (its sigma near the alignment's),
    # inflating it would start the filter with a wider heading than the alignment gave, and an
    # EKF with tens of degrees of heading error at low dynamics settles on a wrong heading
    # (the slow rover: 22 deg start sigma ended 40 deg off). Then the start takes the
    # alignment's sigma and carries the alignment's heading information itself (it is not
    # re-applied, see whole_log_start)
    sig[8] = min(sig[8], max(back_yaw, prior_sig[8]))
    sig[9:layout.n_imu] = np.minimum(sig[9:layout.n_imu], prior_sig[9:layout.n_imu])
    sig[layout.n_imu:] = prior_sig[layout.n_imu:]
    return InitialState(time_s=t0, lla=sol.lla[k].copy(), vel_ned=sol.vel_ned[k].copy(),
                        quat=quat_from_euler(sol.euler[k]), P0=np.diag(sig ** 2), imu_corr=corr,
                        aux=aux)


def forward_only_report(t_align: float) -> dict:
    """The join report of a run that starts at the alignment epoch."""
    return {"alignment_time_s": float(t_align),
            "method": "forward filter and smoother from the alignment epoch"}


def whole_log_start(t_imu, dt, dtheta, dvel, init: InitialState, yaw_sigma: float,
                    measurements: list, layout: StateLayout, span: tuple[float, float],
                    run_filter, earth_rate: float = OMEGA_IE,
                    start_s: float | None = None) -> WholeLogStart:
    """Where the whole-log forward filter starts.

    ``init``: the alignment state (at ``init.time_s``) with its 1-sigma yaw ``yaw_sigma``
    (rad); ``span``: the IMU+GNSS span (:func:`imu_gnss_span`); ``measurements``: those of the
    forward run; ``run_filter(t, dt, dtheta, dvel, init, measurements, output_times,
    earth_rate)`` runs the forward filter (no smoother) and returns its NavSolution.

    ``start_s``: where the solution should start (:func:`navigation_start`; default the
    span's start). When the alignment epoch is that start, the start is ``init``. Otherwise
    the backward pass runs from ``init`` to the span's start (see the module docstring), on
    the IMU alone (a prediction) when the alignment epoch is within :data:`MIN_BACKWARD_S` of
    it; if it cannot (a measurement without a reversal rule, a diverging filter), the start
    stays ``init`` and the report says which stretch is not covered and why.
    """
    t_a = float(init.time_s)
    t_first = float(span[0] if start_s is None else start_s)
    report = forward_only_report(t_a)
    origin = t_a + t_first  # maps [t_first, t_a] onto itself
    keep = ((t_imu - dt) >= t_first - 1e-9) & ((t_imu - dt) <= t_a + 1.0)
    if not (t_a > t_first and np.count_nonzero(keep & (t_imu <= t_a)) >= 1):
        return WholeLogStart(init, [], report, span=span)
    predict_only = not t_a > t_first + MIN_BACKWARD_S
    inflation = 1.0 if predict_only else START_INFLATION
    rev = reverse_imu(t_imu[keep], dt[keep], dtheta[keep], dvel[keep], origin)
    try:
        rev_meas = []
        for m in [] if predict_only else measurements:
            inside = (m.time_s >= t_first - 1.0) & (m.time_s <= t_a + 1.0)
            if inside.any():
                part = copy.copy(m)
                part.time_s, part.values, part.sigma = (m.time_s[inside], m.values[inside],
                                                        m.sigma[inside])
                rev_meas.append(reverse_measurement(part, origin))
        tau0, tau1 = origin - t_a, origin - t_first
        # the last output at the last reversed increment: one stamped after it is never
        # reached, and the pass would then end at the coarse output before it (up to
        # 1/BACKWARD_OUTPUT_RATE_HZ short of the start: the Husky lost 0.8 s)
        tau1 = min(tau1, float(rev[0][-1]))
        out_t = np.unique(np.concatenate([
            np.arange(tau0, tau1, 1.0 / BACKWARD_OUTPUT_RATE_HZ), [tau1]]))
        wall0 = time.perf_counter()
        sol = run_filter(*rev, reverse_initial_state(init, layout, origin), rev_meas, out_t,
                         -earth_rate)
        wall = time.perf_counter() - wall0
    except InsprocError as exc:
        why = str(exc)
        report["not_covered"] = f"{t_first:.1f}-{t_a:.1f} s: the backward pass failed ({why})"
        return WholeLogStart(init, [], report, span=span)
    back = forward_time_solution(sol, layout, origin)
    start = _start_from_backward(back, layout, init, t_imu, inflation)
    extra = []
    # a start whose yaw sigma was capped at the alignment's carries the alignment's heading,
    # and so does one that was not inflated
    yaw_capped = np.sqrt(start.P0[8, 8]) < 0.999 * inflation * float(back.euler_sigma[0, 2])
    if yaw_sigma <= MAX_REAPPLIED_YAW_SIGMA and not (yaw_capped or predict_only):
        extra.append(AlignmentHeading(t_a, init.quat, yaw_sigma))
    how = ("backward prediction (IMU only: the alignment epoch is within "
           f"{MIN_BACKWARD_S:g} s of the start) from the alignment epoch to the start, then the "
           "forward filter and smoother over the whole log from its state there (covariance "
           "not inflated: no measurement was used twice)" if predict_only else
           "backward pass from the alignment epoch to the start, then the forward filter "
           "and smoother over the whole log from the backward pass's state there "
           f"(covariance inflated x{START_INFLATION:g} in sigma"
           + ("; the alignment heading re-applied at its epoch)" if extra else ")"))
    report.update(
        method=how,
        backward={"span_s": [float(back.time_s[0]), t_a],
                  "start_sigma": {
                      "position_ned_m": back.pos_sigma_ned[0].tolist(),
                      "velocity_ned_m_s": back.vel_sigma_ned[0].tolist(),
                      "attitude_deg": np.degrees(back.euler_sigma[0]).tolist()},
                  "inflation": inflation, "measurements": not predict_only,
                  "wall_s": wall})
    return WholeLogStart(start, extra, report, back, span=span)


def alignment_check(report: dict, alignment_euler, alignment_sigma, forward: NavSolution,
                    innovations: dict, updates: dict, warnings: list[str]) -> dict:
    """Compare the whole-log forward run with the alignment at its epoch: roll and pitch of the
    forward filter there against the alignment's (combined sigma), and the innovation of the
    re-applied alignment heading. Adds ``report['alignment_check']`` and a warning beyond
    :data:`CHECK_SIGMAS`. The heading's one update moves from ``innovations`` and ``updates``
    (the run's records) into the report: a single sample says nothing to the consistency
    checks of ``diagnose``, which would only flag it as too few data."""
    t_a = report["alignment_time_s"]
    k = int(np.argmin(np.abs(forward.time_s - t_a)))
    d = forward.euler[k] - np.asarray(alignment_euler, float)
    d = (d + np.pi) % (2 * np.pi) - np.pi
    s = np.hypot(forward.euler_sigma[k], np.asarray(alignment_sigma, float))
    check = {"time_s": float(forward.time_s[k]),
             "roll_pitch_difference_deg": np.degrees(d[:2]).tolist(),
             "roll_pitch_sigma_deg": np.degrees(s[:2]).tolist()}
    bad = [n for n, x, sx in zip(("roll", "pitch"), d[:2], s[:2]) if abs(x) > CHECK_SIGMAS * sx]
    rec = innovations.pop(AlignmentHeading.name, None)
    updates.pop(AlignmentHeading.name, None)
    if rec is not None and len(rec):
        nu, var = float(rec.innovation[0, 0]), float(rec.innovation_cov[0, 0, 0])
        check.update(heading_difference_deg=float(np.degrees(nu)),
                     heading_sigma_deg=float(np.degrees(np.sqrt(var))),
                     heading_accepted=bool(rec.accepted[0]))
        if abs(nu) > CHECK_SIGMAS * np.sqrt(var) or not rec.accepted[0]:
            bad.append("heading")
    check["agrees"] = not bad
    report["alignment_check"] = check
    if bad:
        warnings.append(
            f"the whole-log run disagrees with the alignment at t={t_a:.1f} s in "
            f"{', '.join(bad)} (beyond {CHECK_SIGMAS:g} sigma; stats.coverage.alignment_check): "
            "the backward pass or the alignment is off; --window START,END chooses another "
            "alignment")
    return check
