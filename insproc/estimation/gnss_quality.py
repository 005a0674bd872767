"""GNSS fix quality: which fixes the filter may use, and the 1-sigma of each one.

Pure numpy on a :class:`insproc.log.GnssData` and a :class:`insproc.config.GnssConfig`; no file
formats and no filter. Rules, in order:

1. Only finite 3D (or better) fixes are candidates (:meth:`GnssData.usable`): no-fix, dead
   reckoning and 2D solutions are never taken for 3D fixes.
2. A candidate is dropped when the receiver reports fewer than ``min_satellites`` satellites, or
   an HDOP above ``max_hdop``. Unknown values (NaN, or 0 satellites, which no 3D fix can have)
   drop nothing. Each fix is counted under the first reason that applies.
3. Sigma of each fix and axis, the first source that is there:

   * the receiver's own accuracy (``pos_sigma_ned`` / ``vel_sigma_ned``), floored at
     ``min_pos_sigma_m`` / ``min_vel_sigma_m_s`` because receivers are optimistic;
   * with ``dop_scaling`` and a finite HDOP: north/east ``uere_m * HDOP``, down
     ``sqrt(2) * uere_m * VDOP`` (``uere_m`` is the range error per horizontal axis, and HDOP
     spreads it over two axes while VDOP concerns one), with ``VDOP = vdop_per_hdop * HDOP`` where
     the receiver gives no VDOP; velocity ``vel_sigma_m_s`` times the same geometry factors
     relative to HDOP 1 (Doppler velocity sees the same satellite geometry);
   * the configured defaults ``pos_sigma_m`` / ``vel_sigma_m_s``.

   DOPs are clipped from below at the nominal geometry (HDOP 1, VDOP ``vdop_per_hdop``): a DOP
   under 1 comes from many satellites, which averages down the independent part of the range
   errors but not the correlated part (multipath, atmosphere, orbit and clock errors shared by
   consecutive fixes), and the filter treats consecutive fixes as independent already. So good
   geometry never makes a sigma smaller than the configured defaults; poor geometry inflates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import GnssConfig
from ..log import GnssData

SOURCES = ("receiver", "dop", "default")
#: the :class:`GnssConfig` settings the assessment depends on (not the latency, lever arm or
#: sigma scales, which a solve varies between its passes)
SCREEN_SETTINGS = ("min_satellites", "max_hdop", "dop_scaling", "vdop_per_hdop", "uere_m",
                   "pos_sigma_m", "vel_sigma_m_s", "min_pos_sigma_m", "min_vel_sigma_m_s")


def _screen(config: GnssConfig) -> tuple:
    return tuple(np.asarray(getattr(config, k), dtype=float).tobytes() for k in SCREEN_SETTINGS)


@dataclass
class GnssQuality:
    """Result of :func:`assess`: ``usable`` (N,) bool, ``pos_sigma_ned`` (N, 3) m and
    ``vel_sigma_ned`` (N, 3) m/s for every row (meaningful where ``usable``), ``report`` a
    plain-JSON dict (counts of fixes dropped and why, which sigma source was used).

    A solve assesses its fixes once and hands the result to every pass (:meth:`check`)."""

    usable: np.ndarray
    pos_sigma_ned: np.ndarray
    vel_sigma_ned: np.ndarray
    report: dict
    screen: tuple = ()  #: the screen settings it was made with (see :data:`SCREEN_SETTINGS`)

    def check(self, gnss: GnssData, config: GnssConfig) -> GnssQuality:
        """This assessment, after making sure it is one of ``gnss`` with ``config``'s screen
        settings (a programming error otherwise: ValueError)."""
        if len(self.usable) != len(gnss) or self.screen != _screen(config):
            raise ValueError(f"GNSS quality assessed for other fixes or other [gnss] screen "
                             f"settings than those of {gnss.name}")
        return self

    @property
    def dropped_for_quality(self) -> int:
        """Fixes with a 3D fix that the satellite-count or HDOP screen left out."""
        d = self.report["dropped"]
        return int(d["few_satellites"] + d["high_hdop"])


def _column(values, n: int) -> np.ndarray:
    if values is None:
        return np.full(n, np.nan)
    return np.asarray(values, dtype=float).reshape(n)


def _sigma(receiver, dop_sigma, dop_known, default, floor, n):
    """(N, 3) sigma and (N, 3) source index (0 receiver, 1 dop, 2 default), per element."""
    rec = np.full((n, 3), np.nan) if receiver is None else np.asarray(receiver, float)
    use_rec = np.isfinite(rec) & (rec > 0)
    use_dop = ~use_rec & dop_known[:, None]
    out = np.where(use_rec, np.maximum(rec, floor),
                   np.where(use_dop, dop_sigma, np.asarray(default, float)[None, :]))
    source = np.where(use_rec, 0, np.where(use_dop, 1, 2))
    return out, source


def _source_counts(source: np.ndarray, keep: np.ndarray) -> dict:
    """Counts by source over the kept rows, for the horizontal (north) and vertical axes."""
    return {axis: {name: int(np.sum(source[keep, col] == k)) for k, name in enumerate(SOURCES)}
            for axis, col in (("horizontal", 0), ("vertical", 2))}


def value_range(values: np.ndarray) -> dict | None:
    """min / median / max of the finite values, or None when there are none."""
    v = values[np.isfinite(values)]
    if not len(v):
        return None
    # float32 fields (0.7 stored as 0.699999988): three decimals is what a DOP carries
    return {"min": round(float(v.min()), 3), "median": round(float(np.median(v)), 3),
            "max": round(float(v.max()), 3)}


def assess(gnss: GnssData, config: GnssConfig) -> GnssQuality:
    """Usable mask, position and velocity 1-sigma (NED) of every fix, and the report."""
    n = len(gnss)
    candidate = gnss.usable()
    sats = _column(gnss.num_sats, n)
    sats = np.where(sats > 0, sats, np.nan)
    hdop = _column(gnss.hdop, n)
    vdop = _column(gnss.vdop, n)
    hdop = np.where(hdop > 0, hdop, np.nan)
    vdop = np.where(vdop > 0, vdop, np.nan)

    few = candidate & (sats < config.min_satellites)  # NaN compares False: unknown passes
    high = candidate & ~few & (hdop > config.max_hdop)
    usable = candidate & ~few & ~high

    ratio = float(config.vdop_per_hdop)
    dop_known = np.isfinite(hdop) & bool(config.dop_scaling)
    h_eff = np.maximum(np.nan_to_num(hdop, nan=1.0), 1.0)
    v_raw = np.where(np.isfinite(vdop), vdop, ratio * np.nan_to_num(hdop, nan=1.0))
    v_eff = np.maximum(v_raw, ratio)
    u = float(config.uere_m)
    dop_pos = np.column_stack([u * h_eff, u * h_eff, math.sqrt(2.0) * u * v_eff])
    factors = np.column_stack([h_eff, h_eff, v_eff / ratio])
    dop_vel = np.asarray(config.vel_sigma_m_s, float)[None, :] * factors

    pos_sigma, pos_src = _sigma(gnss.pos_sigma_ned, dop_pos, dop_known, config.pos_sigma_m,
                                config.min_pos_sigma_m, n)
    vel_sigma, vel_src = _sigma(gnss.vel_sigma_ned, dop_vel, dop_known, config.vel_sigma_m_s,
                                config.min_vel_sigma_m_s, n)
    report = {
        "fixes": n,
        "used": int(usable.sum()),
        "dropped": {"no_3d_fix": int(n - candidate.sum()),
                    "few_satellites": int(few.sum()),
                    "high_hdop": int(high.sum())},
        "min_satellites": int(config.min_satellites),
        "max_hdop": float(config.max_hdop),
        "dop_scaling": bool(config.dop_scaling),
        "position_sigma_source": _source_counts(pos_src, usable),
        "velocity_sigma_source": _source_counts(vel_src, usable),
        "hdop_used": value_range(hdop[usable]),
        "satellites_used": value_range(sats[usable]),
    }
    return GnssQuality(usable, pos_sigma, vel_sigma, report, _screen(config))


def assessed(gnss: GnssData, config: GnssConfig, quality: GnssQuality | None = None
             ) -> GnssQuality:
    """``quality``, a solve's one assessment of ``gnss`` (checked, see
    :meth:`GnssQuality.check`), or a new assessment when it is None."""
    if quality is None:
        return assess(gnss, config)
    return quality.check(gnss, config)


def summary_note(report: dict) -> str | None:
    """One line for the solve summary when fixes were dropped for quality, else None."""
    d = report["dropped"]
    if not d["few_satellites"] and not d["high_hdop"]:
        return None
    parts = []
    if d["few_satellites"]:
        parts.append(f"{d['few_satellites']} with fewer than {report['min_satellites']} "
                     "satellites")
    if d["high_hdop"]:
        parts.append(f"{d['high_hdop']} with HDOP above {report['max_hdop']:g}")
    return (f"GNSS quality: {d['few_satellites'] + d['high_hdop']} of {report['fixes']} fixes not "
            f"used ({', '.join(parts)}; [gnss] min_satellites / max_hdop change the limits)")
