"""Aiding measurements beyond GNSS: barometric altitude, zero velocity (ZUPT), zero angular
rate (ZARU), non-holonomic constraints (NHC) and odometer speed, and the builder that makes them
from a :class:`insproc.log.Log` and the ``[aiding]`` configuration.

Models (residual functions in :mod:`.aiding_residuals`):

* **baro**: ``baro_alt = h + b + noise``; ``b`` is an auxiliary state (first-order Gauss-Markov,
  long correlation time) that absorbs the offset between pressure altitude and ellipsoidal
  height and its weather drift. It starts at the median of ``baro_alt - h_gnss`` over the first
  seconds of GNSS. Optionally (``baro_scale``) ``baro_alt = h + b + s (h - h_ref)`` with a
  constant scale error ``s`` (a baro whose altitude changes are a few per cent off) and
  ``h_ref`` the GNSS height where the bias was initialised. Logged pressure alone is
  converted with the ISA troposphere (:func:`pressure_altitude_isa`). Samples are averaged to
  a few Hz.
* **ZUPT**: NED velocity is zero; **ZARU**: the gyro, corrected by the current bias (and scale)
  estimates, senses only Earth rate. Both at a few Hz inside stationary periods (given as
  ``(start_s, end_s)``; the pipeline takes them from ``align.detect_stationary``), minus a short
  margin at each end, and not where GNSS or odometer speed says the vehicle moves. ZARU
  compares the mean raw rate over the update interval, so its noise is
  the angle random walk over that window plus the resting vehicle's vibration.
* **NHC**: lateral and vertical velocity in the vehicle frame are zero, outside stationary
  periods and where a known speed (GNSS, else odometry) is above a threshold. The vehicle frame
  is the IMU body frame turned by the configured mounting yaw and pitch. The constraint holds
  at one point of the vehicle (a car's rear axle centre, a skid-steer rover's centre), at
  ``nhc_lever_arm_m`` (body FRD) from the IMU: its velocity is ``C^T v + w_eb x l``, so an IMU
  ahead of the rear axle is not taken to slide sideways in turns.
* **odometry**: ``v_odo = (1 + k) v_forward + noise`` at the same point; ``k`` is a constant
  auxiliary state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import AidingConfig, Config
from ..errors import InsprocError
from ..log import BaroData, GnssData, ImuData, Log, OdometryData
from .aiding_residuals import (  # noqa: F401  (the aiding measurement types, re-exported)
    BaroAltitude,
    MagHeading,
    NonHolonomic,
    OdometerSpeed,
    ZeroAngularRate,
    ZeroVelocity,
)
from .error_model import AuxState, StateLayout
from .measurement_registry import Measurement
from .stationary import cumulative_sums_at

#: ISA troposphere: sea-level pressure (Pa) and temperature (K), lapse rate (K/m), and the
#: exponent R L / (g0 M) with R = 8.314462618 J/(mol K), g0 = 9.80665, M = 0.0289644 kg/mol
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 8.314462618 * ISA_LAPSE_K_M / (9.80665 * 0.0289644)

#: GNSS seconds used to initialise the baro bias
BARO_INIT_WINDOW_S = 10.0
#: a GNSS or odometry speed further than this from an NHC time is not used to gate it, s
SPEED_REFERENCE_MAX_GAP_S = 1.0


def pressure_altitude_isa(pressure_pa) -> np.ndarray:
    """Pressure altitude (m above the 1013.25 hPa level) in the ISA troposphere (< 11 km):
    ``h = T0 / L * (1 - (p / p0) ** (R L / (g0 M)))``."""
    p = np.asarray(pressure_pa, dtype=float)
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (p / ISA_P0_PA) ** ISA_EXPONENT)


def bin_average(time_s: np.ndarray, values: np.ndarray, rate_hz: float):
    """Average samples into consecutive bins of ``1 / rate_hz`` seconds.

    Returns (mean time, mean value) of the non-empty bins; ``values`` is (N,) or (N, k).
    """
    bins = np.floor((time_s - time_s[0]) * rate_hz).astype(np.int64)
    _, first, count = np.unique(bins, return_index=True, return_counts=True)
    t = np.add.reduceat(time_s, first) / count
    v = np.add.reduceat(values, first, axis=0)
    v = v / (count if v.ndim == 1 else count[:, None])
    return t, v


#: magnetometer samples whose field strength is this far from the log's median are disturbed
MAG_STRENGTH_TOLERANCE = 0.15
#: the accelerometer shows the down direction where |specific force| is this close to gravity
#: (relative); 2 % still allows ~0.2 g of horizontal acceleration, about 11 deg of tilt error
MAG_LEVEL_TOLERANCE = 0.02
#: the specific force is averaged over this window around each magnetometer sample, s
MAG_LEVEL_WINDOW_S = 0.5
#: if more than this share of the checked samples fail the inclination test, the compass (not
#: the surroundings) is off and magnetic heading aiding is switched off
MAG_INCLINATION_FAIL_SHARE = 0.5
#: fewer checked samples than this say nothing about the calibration as a whole
MAG_INCLINATION_MIN_CHECKED = 20


def measured_inclination(imu: ImuData, time_s: np.ndarray, field_b: np.ndarray, g: float):
    """Inclination (dip, rad, positive down) of the body field ``field_b`` (M, 3) against the
    down direction the accelerometer shows at ``time_s``, and the mask of the samples where it
    does: the mean specific force over :data:`MAG_LEVEL_WINDOW_S` has a magnitude within
    :data:`MAG_LEVEL_TOLERANCE` of the resting one (the log's median, or ``g`` m/s^2 when that
    is more than 10 % off), so the vehicle is not accelerating much.
    Elsewhere the dip is NaN."""
    lo = np.searchsorted(imu.time_s, time_s - 0.5 * MAG_LEVEL_WINDOW_S)
    hi = np.searchsorted(imu.time_s, time_s + 0.5 * MAG_LEVEL_WINDOW_S)
    count = hi - lo
    # the rates a block at a time (a long log's are never all in memory)
    csum = cumulative_sums_at(lambda a, b: imu.rates(slice(a, b))[1], len(imu),
                              np.concatenate([lo, hi]))
    f = (csum[len(lo):] - csum[:len(lo)]) / np.maximum(count, 1)[:, None]
    f_norm = np.linalg.norm(f, axis=1)
    # an accelerometer bias or scale error (tens of mg on consumer parts) moves the resting
    # magnitude off g; the log's median magnitude is the resting one unless the vehicle
    # accelerates most of the time, so it is the reference where it is near g
    ref = float(np.median(f_norm[count > 0])) if np.any(count > 0) else g
    ref = ref if abs(ref - g) < 0.1 * g else g
    level = (count > 0) & (np.abs(f_norm - ref) < MAG_LEVEL_TOLERANCE * ref)
    m_norm = np.linalg.norm(field_b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # down = -f / |f|; sin(dip) = m . down / |m|
        sin_dip = -np.einsum("ij,ij->i", field_b, f) / (f_norm * m_norm)
    dip = np.where(level, np.arcsin(np.clip(sin_dip, -1.0, 1.0)), np.nan)
    return dip, level & np.isfinite(dip)


def mag_heading_measurements(log: Log, cfg: AidingConfig, warnings: list[str]):
    """Magnetic heading updates at ``cfg.mag_rate_hz`` from a calibrated magnetometer, with the
    World Magnetic Model declination at the log's first GNSS fix. Disturbed samples are left
    out and counted: field strength more than 15 % from the median (motors, metal), or, where
    the accelerometer shows the down direction, an inclination (dip) more than
    ``cfg.mag_inclination_tolerance_rad`` from the model's. When most checked samples fail the
    dip test the calibration is off, and the aiding is switched off with a warning."""
    from ..nav.earth import gravity
    from .heading import log_date, magnetic_model

    mag = log.mag
    if not mag.calibrated:
        warnings.append("magnetometer offsets not known to be applied; magnetic heading aiding "
                        "off")
        return [], {}
    if log.gnss is None or not log.gnss.usable().any():
        return [], {}
    lla0 = log.gnss.lla[np.flatnonzero(log.gnss.usable())[0]]
    field_ned, declination, decl_sigma, model = magnetic_model(lla0, log_date(log, warnings))
    dip_model = float(np.arctan2(field_ned[2], np.hypot(field_ned[0], field_ned[1])))
    ok = np.all(np.isfinite(mag.field_t), axis=1)
    strength = np.linalg.norm(mag.field_t, axis=1)
    median = np.median(strength[ok])
    steady = ok & (np.abs(strength - median) < MAG_STRENGTH_TOLERANCE * median)
    summary = {"declination_deg": float(np.degrees(declination)), "model": model,
               "inclination_model_deg": float(np.degrees(dip_model)),
               "disturbed_samples": int((ok & ~steady).sum())}
    dip_bad = np.zeros(len(mag), bool)
    if log.imu is not None and len(log.imu):
        dip, checked = measured_inclination(log.imu, mag.time_s, mag.field_t,
                                            float(gravity(lla0[0], lla0[2])))
        checked &= steady
        dip_bad = checked & (np.abs(dip - dip_model) > cfg.mag_inclination_tolerance_rad)
        summary["inclination_checked_samples"] = int(checked.sum())
        summary["inclination_rejected_samples"] = int(dip_bad.sum())
        if checked.any():
            summary["inclination_median_deg"] = float(np.degrees(np.median(dip[checked])))
        if (checked.sum() >= MAG_INCLINATION_MIN_CHECKED
                and dip_bad.sum() > MAG_INCLINATION_FAIL_SHARE * checked.sum()):
            off = np.degrees(np.median(dip[checked]) - dip_model)
            warnings.append(
                f"magnetometer inclination is {off:+.0f} deg off the World Magnetic Model's "
                f"({np.degrees(dip_model):.0f} deg) in {dip_bad.sum()} of {checked.sum()} level "
                "samples: the compass calibration is off; magnetic heading aiding off "
                "(recalibrate the compass, or set mag_heading = false in [aiding])")
            summary["off"] = "inclination disagrees with the World Magnetic Model"
            return [], summary
    steady &= ~dip_bad
    if steady.sum() < 2:
        return [], {}
    t_m, f_m = bin_average(mag.time_s[steady], mag.field_t[steady], cfg.mag_rate_hz)
    sigma = np.full(len(t_m), np.hypot(cfg.mag_heading_sigma_rad, decl_sigma))
    summary = {"samples": len(t_m), **summary}
    return [MagHeading(t_m, f_m, sigma, declination)], summary


@dataclass
class AidingSetup:
    """What :func:`aiding_measurements` adds to a run."""

    layout: StateLayout  #: the run's layout with the aiding aux states appended
    measurements: list[Measurement]
    aux_initial: np.ndarray  #: initial values of all aux states of ``layout``
    warnings: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)  #: per source: samples used, settings


def _gnss_mask(gnss: GnssData | None, outages) -> np.ndarray:
    if gnss is None:
        return np.zeros(0, bool)
    ok = gnss.usable()
    for start, duration in outages:
        ok &= ~((gnss.time_s >= start) & (gnss.time_s < start + duration))
    return ok


def baro_altitude_series(baro: BaroData) -> tuple[np.ndarray, np.ndarray, str]:
    """(time, altitude m, source) of the finite baro samples; pressure-only logs via ISA."""
    alt = None if baro.alt_m is None else np.asarray(baro.alt_m, dtype=float)
    source = "altitude"
    if (alt is None or not np.isfinite(alt).any()) and baro.pressure_pa is not None:
        alt = pressure_altitude_isa(baro.pressure_pa)
        source = "pressure (ISA)"
    if alt is None:
        return np.zeros(0), np.zeros(0), source
    ok = np.isfinite(alt) & np.isfinite(baro.time_s)
    return np.asarray(baro.time_s, float)[ok], alt[ok], source


def baro_bias_initial(t_baro, alt_baro, gnss: GnssData, gnss_ok: np.ndarray):
    """Median of baro altitude minus GNSS height over the first seconds of overlap, and the
    median GNSS height there (m), or None without overlap."""
    t_g = gnss.time_s[gnss_ok]
    h_g = gnss.lla[gnss_ok, 2]
    inside = (t_g >= t_baro[0]) & (t_g <= t_baro[-1])
    if not inside.any():
        return None
    t_g, h_g = t_g[inside], h_g[inside]
    first = t_g <= t_g[0] + BARO_INIT_WINDOW_S
    bias = float(np.median(np.interp(t_g[first], t_baro, alt_baro) - h_g[first]))
    return bias, float(np.median(h_g[first]))


def stationary_updates(imu: ImuData, periods, cfg: AidingConfig, gyro_arw: float,
                       speed_veto: tuple = ()):
    """ZUPT and ZARU measurements inside ``periods`` ((start_s, end_s) pairs, or objects with
    ``start_s``/``end_s``), at ``cfg.zupt_rate_hz`` without ``cfg.zupt_edge_s`` at each end.

    ``speed_veto``: ``(t_ref, speed)`` pairs (e.g. GNSS and odometer speed, m/s); a time whose
    nearest reference speed exceeds ``cfg.zupt_max_speed_m_s`` gets no update, because an
    IMU-only detector takes a smooth, steady drive for rest."""
    step = 1.0 / cfg.zupt_rate_hz
    times = []
    for p in periods:
        start, end = (p.start_s, p.end_s) if hasattr(p, "start_s") else p
        if end - start < cfg.stationary_min_duration_s:
            continue
        times.append(np.arange(start + cfg.zupt_edge_s + 0.5 * step,
                               end - cfg.zupt_edge_s - 0.5 * step + 1e-9, step))
    t = np.concatenate(times) if times else np.zeros(0)
    for t_ref, speed in speed_veto:
        t = t[~(_speed_at(t, t_ref, speed) > cfg.zupt_max_speed_m_s)]
    out: list[Measurement] = []
    if len(t) == 0:
        return out
    if cfg.zupt:
        out.append(ZeroVelocity(t, np.full((len(t), 3), cfg.zupt_sigma_m_s)))
    if cfg.zaru:
        # mean raw gyro over [t - step/2, t + step/2] from cumulative sums of the samples
        lo = np.searchsorted(imu.time_s, t - 0.5 * step)
        hi = np.maximum(np.searchsorted(imu.time_s, t + 0.5 * step), lo + 1)
        hi = np.minimum(hi, len(imu.time_s))
        lo = np.minimum(lo, hi - 1)
        csum = cumulative_sums_at(lambda a, b: imu.rates(slice(a, b))[0], len(imu),
                                  np.concatenate([lo, hi]))
        mean_rate = (csum[len(lo):] - csum[:len(lo)]) / (hi - lo)[:, None]
        sigma = np.sqrt(cfg.zaru_sigma_rad_s**2 + gyro_arw**2 / step)
        out.append(ZeroAngularRate(t, mean_rate, np.full((len(t), 3), sigma)))
    return out


def _speed_at(t, t_ref, speed_ref):
    """Reference speed at ``t`` from the nearest sample, NaN beyond the allowed gap."""
    if len(t_ref) == 0:
        return np.full(len(t), np.nan)
    after = np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)
    before = np.maximum(after - 1, 0)
    idx = np.where(np.abs(t_ref[before] - t) < np.abs(t_ref[after] - t), before, after)
    near = np.abs(t_ref[idx] - t) <= SPEED_REFERENCE_MAX_GAP_S
    return np.where(near, speed_ref[idx], np.nan)


def reference_speeds(gnss: GnssData | None, gnss_ok: np.ndarray,
                     odometry: OdometryData | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(time, speed m/s) series that say how fast the vehicle moves, independently of the
    IMU: GNSS horizontal speed of the usable fixes, then the odometer's forward speed."""
    out = []
    if gnss is not None and gnss.vel_ned is not None:
        ok = gnss_ok & np.all(np.isfinite(gnss.vel_ned[:, :2]), axis=1)
        out.append((gnss.time_s[ok], np.hypot(*gnss.vel_ned[ok, :2].T)))
    if odometry is not None and len(odometry):
        ok = np.isfinite(odometry.vel_body[:, 0])
        out.append((odometry.time_s[ok], np.abs(odometry.vel_body[ok, 0])))
    return out


def nhc_times(t_start: float, t_end: float, periods, cfg: AidingConfig,
              speeds: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """NHC update times: every ``1 / nhc_rate_hz`` outside stationary periods, except where
    the first known reference speed (see :func:`reference_speeds`) is below
    ``nhc_min_speed_m_s``."""
    t = np.arange(t_start, t_end, 1.0 / cfg.nhc_rate_hz)
    keep = np.ones(len(t), bool)
    for p in periods:
        start, end = (p.start_s, p.end_s) if hasattr(p, "start_s") else p
        keep &= ~((t >= start) & (t <= end))
    speed = np.full(len(t), np.nan)
    for t_ref, s_ref in speeds:
        speed = np.where(np.isfinite(speed), speed, _speed_at(t, t_ref, s_ref))
    keep &= ~(speed < cfg.nhc_min_speed_m_s)  # NaN (unknown) keeps the update
    return t[keep]


def aiding_measurements(log: Log, config: Config, layout: StateLayout, stationary_periods=(),
                        gnss_outages=()) -> AidingSetup:
    """Aiding measurement models and their aux states for ``log`` under ``config.aiding``.

    ``layout``: the run's state layout without aiding aux states (a new one is returned).
    ``stationary_periods``: (start_s, end_s) pairs or objects with ``start_s``/``end_s``.
    ``gnss_outages``: (start_s, duration_s) pairs; GNSS inside them is not used to initialise
    the baro bias nor as the speed that vetoes ZUPT and schedules NHC.
    """
    cfg = config.aiding
    for key in ("baro_rate_hz", "zupt_rate_hz", "nhc_rate_hz", "odometry_rate_hz"):
        if not getattr(cfg, key) > 0:
            raise InsprocError(f"[aiding] {key} must be positive, got {getattr(cfg, key)}")
    aux = list(layout.aux)
    aux0 = [0.0] * len(aux)
    # the new layout holds this very list, so aux_index() sees each state as it is appended
    new_layout = StateLayout(scale_factors=layout.scale_factors, aux=aux)
    meas: list[Measurement] = []
    warnings: list[str] = []
    summary: dict = {"vehicle": cfg.vehicle}
    gnss_ok = _gnss_mask(log.gnss, gnss_outages)
    speeds = reference_speeds(log.gnss, gnss_ok, log.odometry)
    imu = log.imu

    if cfg.baro and log.baro is not None and len(log.baro):
        t_b, alt_b, source = baro_altitude_series(log.baro)
        if len(t_b) < 2:
            warnings.append("baro stream has no finite altitude or pressure; baro aiding off")
        else:
            t_avg, alt_avg = bin_average(t_b, alt_b, cfg.baro_rate_hz)
            init, sigma0 = None, cfg.baro_bias_init_sigma_m
            if gnss_ok.any():
                init = baro_bias_initial(t_b, alt_b, log.gnss, gnss_ok)
            if init is None:
                # no GNSS while the baro logs: the offset is unknown, so start wide
                init, sigma0 = (0.0, float(alt_b[0])), max(cfg.baro_bias_sigma_m, 1000.0)
                warnings.append("baro and GNSS do not overlap in time; the baro bias starts "
                                "unknown (1-sigma 1 km)")
            b0, h_ref = init
            aux.append(AuxState("baro_bias", sigma0, cfg.baro_bias_tau_s,
                                2.0 * cfg.baro_bias_sigma_m**2 / cfg.baro_bias_tau_s, "m"))
            aux0.append(b0)
            scale_index = -1
            if cfg.baro_scale:
                aux.append(AuxState("baro_scale", cfg.baro_scale_sigma, np.inf, 0.0))
                aux0.append(0.0)
                scale_index = new_layout.aux_index("baro_scale")
            meas.append(BaroAltitude(t_avg, alt_avg, np.full(len(t_avg), cfg.baro_sigma_m),
                                     new_layout.aux_index("baro_bias"), scale_index, h_ref))
            summary["baro"] = {"samples": len(t_avg), "source": source,
                               "initial_bias_m": b0}
            if cfg.baro_scale:
                summary["baro"]["scale_reference_height_m"] = h_ref

    if (cfg.zupt or cfg.zaru) and imu is not None:
        st = stationary_updates(imu, stationary_periods, cfg, config.imu.gyro_arw, speeds)
        meas += st
        summary["stationary"] = {"periods": len(stationary_periods),
                                 "updates": len(st[0]) if st else 0}

    if cfg.odometry and log.odometry is not None and len(log.odometry):
        odo = log.odometry
        ok = np.isfinite(odo.vel_body[:, 0]) & np.isfinite(odo.time_s)
        if ok.sum() >= 2:
            t_o, v_o = bin_average(odo.time_s[ok], odo.vel_body[ok, 0], cfg.odometry_rate_hz)
            aux.append(AuxState("odometry_scale", cfg.odometry_scale_sigma, np.inf, 0.0))
            aux0.append(0.0)
            meas.append(OdometerSpeed(t_o, v_o, np.full(len(t_o), cfg.odometry_sigma_m_s),
                                      new_layout.aux_index("odometry_scale"),
                                      cfg.mount_pitch, cfg.mount_yaw, cfg.nhc_lever_arm_m))
            summary["odometry"] = {"samples": len(t_o)}
        else:
            warnings.append("odometry stream has no finite forward speed; odometry aiding off")

    if cfg.mag_heading and log.mag is not None and len(log.mag):
        m, info = mag_heading_measurements(log, cfg, warnings)
        meas += m
        if info:
            summary["mag_heading"] = info

    if cfg.nhc and imu is not None:
        t_n = nhc_times(float(imu.time_s[0]), float(imu.time_s[-1]), stationary_periods, cfg,
                        speeds)
        if len(t_n):
            meas.append(NonHolonomic(t_n, np.tile(cfg.nhc_sigma_m_s, (len(t_n), 1)),
                                     cfg.mount_pitch, cfg.mount_yaw, cfg.nhc_lever_arm_m))
        summary["nhc"] = {"samples": len(t_n)}
    return AidingSetup(new_layout, meas, np.array(aux0, dtype=float), warnings, summary)
