"""``insproc info``: the summary of a log a person reads first, as a JSON-ready dict and as text.

:func:`summarize` gathers, from a :class:`~insproc.log.Log` that :func:`insproc.readers.read_log`
returned (so the sanity checks of :mod:`insproc.sanity` have already run): format and metadata,
duration, every stream with its median rate, sample count, gaps and time jumps, the units the
model holds and what the reader assumed, GNSS fix quality over time, the onboard estimator and
truth, stationary periods, dropped records and warnings. :func:`format_summary` prints it.
All times are on the log's own clock, in seconds.
"""

from __future__ import annotations

import math

import numpy as np

from .config import GnssConfig
from .estimation.gnss_quality import assess as assess_gnss_quality
from .estimation.gnss_quality import value_range
from .jsonable import to_json
from .log import GnssData, ImuData, Log, Trajectory
from .sanity import counted, find_gaps, find_time_jumps, median_interval, quietest_window

#: a GNSS outage: no usable fix for longer than this (and than OUTAGE_FACTOR median intervals)
OUTAGE_MIN_S = 1.0
OUTAGE_FACTOR = 3.0
#: longest fix-type timeline kept in the summary; a flickering receiver is summarized by the
#: fractions and outages instead
MAX_FIX_SEGMENTS = 50

#: GnssData.fix_type numbering -> name
FIX_TYPE_NAMES = {0: "no fix", 1: "dead reckoning/time only", 2: "2D", 3: "3D", 4: "DGPS",
                  5: "RTK float", 6: "RTK fixed"}

#: what the in-memory model holds, by stream kind (the readers convert to these)
MODEL_UNITS = {
    "imu": "angular rate rad/s, specific force m/s^2, body FRD",
    "imu increments": "delta angle rad, delta velocity m/s (over the interval ending at each "
                      "sample), body FRD",
    "gnss": "latitude/longitude rad (shown in deg), WGS84 ellipsoidal height m, velocity NED "
            "m/s, 1-sigma accuracies m and m/s",
    "baro": "altitude m above the pressure reference (positive up), pressure Pa",
    "mag": "magnetic field T, body FRD",
    "odometry": "velocity m/s, body FRD",
    "trajectory": "latitude/longitude rad, ellipsoidal height m, velocity NED m/s, roll/pitch/"
                  "yaw rad",
}


def summarize(log: Log) -> dict:
    """JSON-ready summary of ``log`` (plain dicts, lists, str, int, float, bool, None)."""
    t0, t1 = log.time_span()
    has_data = math.isfinite(t0)
    streams = {}
    for kind, stream, primary in _all_streams(log):
        key = stream.name if stream.name not in streams else f"{stream.name}_{kind}"
        streams[key] = _stream_summary(kind, stream, primary)
    summary = {
        "source": log.source,
        "format": log.format,
        "metadata": log.metadata,
        "start_s": t0 if has_data else None,
        "end_s": t1 if has_data else None,
        "duration_s": t1 - t0 if has_data else 0.0,
        "streams": streams,
        "units": {
            "model": {kind: MODEL_UNITS[kind] for kind in
                      dict.fromkeys(s["kind"] for s in streams.values())},
            "assumptions": list(log.assumptions),
        },
        "gnss_fix": _gnss_fix_summary(log.gnss) if log.gnss is not None else None,
        "onboard_estimator": _trajectory_summary(log.reference),
        "truth": _trajectory_summary(log.truth),
        "installation": {
            "antenna_lever_arm_m": None if log.antenna_lever_arm_m is None
            else [float(x) for x in log.antenna_lever_arm_m],
            "onboard_gnss_delay_s": log.metadata.get("onboard_gnss_delay_s")},
        "dropped": dict(log.dropped),
        "dropped_total": int(sum(log.dropped.values())),
        "warnings": list(log.warnings),
    }
    summary["stationary_periods"] = _stationary_periods(log)
    return to_json(summary)


def _all_streams(log: Log):
    """(kind, stream, is the IMU used for navigation) for every stream present."""
    if log.imu is not None:
        yield ("imu increments" if log.imu.increments else "imu"), log.imu, True
    for imu in log.other_imus:
        yield ("imu increments" if imu.increments else "imu"), imu, False
    for kind in ("gnss", "baro", "mag", "odometry"):
        stream = getattr(log, kind)
        if stream is not None:
            yield kind, stream, False
    for stream in (log.reference, log.truth):
        if stream is not None:
            yield "trajectory", stream, False


def _stream_summary(kind: str, stream, primary: bool) -> dict:
    t = np.asarray(stream.time_s, dtype=float)
    n = len(t)
    dt = median_interval(t)
    gaps = find_gaps(t)
    jumps = find_time_jumps(t)
    out = {
        "kind": kind,
        "samples": n,
        "rate_hz": 1.0 / dt if np.isfinite(dt) else None,
        "start_s": float(t[0]) if n else None,
        "end_s": float(t[-1]) if n else None,
        "gaps": {"count": gaps.count, "largest_s": gaps.largest_s,
                 "largest_at_s": gaps.largest_at_s, "total_s": gaps.total_s},
        "time_jumps": {"forward": jumps.forward, "largest_s": jumps.largest_s,
                       "largest_at_s": jumps.largest_at_s,
                       "not_increasing": jumps.not_increasing},
    }
    if isinstance(stream, ImuData):
        out["used_for_navigation"] = primary
        quiet = quietest_window(stream)
        if quiet is not None:
            out["quietest_window"] = {
                "start_s": quiet.start_s, "end_s": quiet.end_s, "at_rest": quiet.at_rest,
                "specific_force_magnitude_m_s2": quiet.gravity_magnitude,
                "mean_rate_magnitude_rad_s": quiet.mean_gyro_norm,
                "mean_specific_force_m_s2": quiet.mean_accel.tolist()}
    elif isinstance(stream, Trajectory):
        out["fields"] = _trajectory_fields(stream)
    return out


def _trajectory_fields(traj: Trajectory) -> list[str]:
    return [name for name, arr in (("position", traj.lla), ("velocity", traj.vel_ned),
                                   ("attitude", traj.euler)) if arr is not None]


def _trajectory_summary(traj: Trajectory | None) -> dict:
    if traj is None:
        return {"present": False}
    return {"present": True, "name": traj.name, "samples": len(traj),
            "fields": _trajectory_fields(traj)}


def _gnss_fix_summary(gnss: GnssData) -> dict:
    n = len(gnss)
    usable = gnss.usable()
    t = gnss.time_s
    if gnss.fix_type is not None:
        fix = np.asarray(gnss.fix_type, dtype=int)
        # rows without a finite position count as no fix whatever the receiver claimed
        fix = np.where(np.all(np.isfinite(gnss.lla), axis=1), fix, 0)
    else:
        fix = np.where(usable, 3, 0)
    types, counts = np.unique(fix, return_counts=True)
    fractions = {FIX_TYPE_NAMES.get(int(k), f"type {int(k)}"): float(c / n)
                 for k, c in zip(types, counts)} if n else {}
    first = float(t[np.argmax(usable)]) if usable.any() else None
    first_lla = gnss.lla[np.argmax(usable)] if usable.any() else None
    sats = gnss.num_sats[np.isfinite(gnss.num_sats)] if gnss.num_sats is not None else []
    return {
        "fix_type_known": gnss.fix_type is not None,
        "usable_fraction": float(usable.mean()) if n else 0.0,
        "fraction_by_fix_type": fractions,
        "first_3d_fix_s": first,
        "first_fix_lat_lon_deg": (np.degrees(first_lla[:2]).tolist()
                                  if first_lla is not None else None),
        "satellites_min": int(np.min(sats)) if len(sats) else None,
        "satellites_max": int(np.max(sats)) if len(sats) else None,
        # over the 3D fixes: receivers send 99.99 while they have no fix
        "satellites_3d_fixes": value_range(_positive(gnss.num_sats, usable)),
        "hdop_3d_fixes": value_range(_positive(gnss.hdop, usable)),
        "vdop_3d_fixes": value_range(_positive(gnss.vdop, usable)),
        "quality_screen": _quality_screen(gnss),
        "accuracy_fields": {"position_sigma": gnss.pos_sigma_ned is not None,
                            "velocity_sigma": gnss.vel_sigma_ned is not None,
                            "velocity": gnss.vel_ned is not None,
                            "heading": gnss.heading_rad is not None},
        "outages": _gnss_outages(t, usable),
        "fix_timeline": _fix_timeline(t, fix),
    }


def _positive(values, mask: np.ndarray) -> np.ndarray:
    if values is None:
        return np.zeros(0)
    v = np.asarray(values, dtype=float)[mask]
    return v[v > 0]


def _quality_screen(gnss: GnssData) -> dict:
    """What solve's GNSS quality screen, with the default limits, would leave out."""
    report = assess_gnss_quality(gnss, GnssConfig()).report
    return {"min_satellites": report["min_satellites"], "max_hdop": report["max_hdop"],
            "few_satellites": report["dropped"]["few_satellites"],
            "high_hdop": report["dropped"]["high_hdop"]}


def _gnss_outages(t: np.ndarray, usable: np.ndarray) -> dict:
    """Periods after the first 3D fix with no usable fix for longer than ``limit_s``,
    including a loss that lasts to the end of the stream."""
    limit = max(OUTAGE_MIN_S, float(np.nan_to_num(OUTAGE_FACTOR * median_interval(t))))
    out = {"count": 0, "longest_s": 0.0, "longest_at_s": None, "total_s": 0.0, "limit_s": limit}
    good = t[usable]
    if len(good) == 0:
        return out
    # time from each usable fix to the next one (the last to the end of the stream)
    spans = np.diff(np.append(good, t[-1]))
    is_out = spans > limit
    if is_out.any():
        i = int(np.argmax(np.where(is_out, spans, -np.inf)))
        out.update(count=int(is_out.sum()), longest_s=float(spans[i]),
                   longest_at_s=float(good[i]), total_s=float(spans[is_out].sum()))
    return out


def _fix_timeline(t: np.ndarray, fix: np.ndarray) -> list[dict]:
    """Runs of constant fix type: [{start_s, end_s, fix}]; cut to MAX_FIX_SEGMENTS."""
    if len(t) == 0:
        return []
    change = np.flatnonzero(np.diff(fix) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change - 1, [len(t) - 1]])
    return [{"start_s": float(t[s]), "end_s": float(t[e]),
             "fix": FIX_TYPE_NAMES.get(int(fix[s]), f"type {int(fix[s])}")}
            for s, e in zip(starts[:MAX_FIX_SEGMENTS], ends[:MAX_FIX_SEGMENTS])]


def _stationary_periods(log: Log) -> list[dict]:
    """Stationary periods found by the alignment's detector (one detector for the whole tool)."""
    from .estimation.stationary import detect_stationary

    if log.imu is None or len(log.imu) < 2:
        return []
    periods = detect_stationary(log.imu, gnss=log.gnss)
    return [{"start_s": float(p.start_s), "end_s": float(p.end_s),
             "duration_s": float(p.end_s - p.start_s), "confidence": float(p.confidence)}
            for p in periods]


# ---------------------------------------------------------------------------------------------
# text


def _t(x) -> str:
    return "?" if x is None else f"{x:.3f}"


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.1f} s"
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return (f"{int(h)} h " if h else "") + f"{int(m)} min {sec:.0f} s"


def _gaps_text(stream: dict) -> str:
    g, j = stream["gaps"], stream["time_jumps"]
    parts = []
    if g["count"]:
        parts.append(f"{counted(g['count'], 'gap')} (largest {g['largest_s']:.3g} s at "
                     f"t={_t(g['largest_at_s'])})")
    if j["forward"]:
        parts.append(f"{counted(j['forward'], 'time jump')} (largest {j['largest_s']:.4g} s at "
                     f"t={_t(j['largest_at_s'])})")
    if j["not_increasing"]:
        parts.append(f"{counted(j['not_increasing'], 'non-increasing time step')}")
    return "; ".join(parts) if parts else "no gaps"


def format_summary(summary: dict) -> str:
    """Readable terminal text for a :func:`summarize` result."""
    lines = [f"{summary['source']}  ({summary['format']})"]
    for key, value in summary["metadata"].items():
        text = str(value)
        lines.append(f"  {key}: {text if len(text) <= 100 else text[:97] + '...'}")
    lines.append(f"  time: t={_t(summary['start_s'])} .. {_t(summary['end_s'])} s "
                 f"({_duration(summary['duration_s'])})")

    lines += ["", "Streams"]
    width = max([len(k) for k in summary["streams"]] + [4])
    for name, s in summary["streams"].items():
        rate = f"{s['rate_hz']:8.2f} Hz" if s["rate_hz"] is not None else "       ? Hz"
        lines.append(f"  {name:<{width}}  {s['kind']:<14} {rate} {s['samples']:>10,} samples  "
                     f"t={_t(s['start_s'])}-{_t(s['end_s'])} s  {_gaps_text(s)}")
        quiet = s.get("quietest_window")
        if quiet:
            state = "at rest" if quiet["at_rest"] else "not at rest"
            lines.append(f"  {'':<{width}}  stillest 1 s at t={quiet['start_s']:.1f} s ({state}): "
                         f"|f| = {quiet['specific_force_magnitude_m_s2']:.4g} m/s^2, "
                         f"|w| = {quiet['mean_rate_magnitude_rad_s']:.3g} rad/s"
                         + ("   [used for navigation]" if s.get("used_for_navigation") else ""))

    lines += ["", "Units"]
    for kind, text in summary["units"]["model"].items():
        lines.append(f"  {kind}: {text}")
    if summary["units"]["assumptions"]:
        lines.append("  the reader assumed:")
        lines += [f"    - {a}" for a in summary["units"]["assumptions"]]

    fix = summary["gnss_fix"]
    lines += ["", "GNSS fix quality"]
    if fix is None:
        lines.append("  no GNSS stream")
    else:
        fractions = ", ".join(f"{k} {v:.0%}" for k, v in fix["fraction_by_fix_type"].items())
        lines.append(f"  {fractions}" + ("" if fix["fix_type_known"] else
                                         " (the log gives no fix type: judged by position)"))
        first = fix["first_3d_fix_s"]
        where = fix["first_fix_lat_lon_deg"]
        lines.append("  first 3D fix: " + (f"t={first:.3f} s at {where[0]:.6f}, {where[1]:.6f} deg"
                                            if first is not None else "never"))
        sats = fix.get("satellites_3d_fixes")
        if sats is not None:
            lines.append(f"  satellites (3D fixes): {sats['min']:.0f}-{sats['max']:.0f}, "
                         f"median {sats['median']:.0f}")
        elif fix["satellites_min"] is not None:
            lines.append(f"  satellites: {fix['satellites_min']}-{fix['satellites_max']}")
        for key, label in (("hdop_3d_fixes", "HDOP"), ("vdop_3d_fixes", "VDOP")):
            dop = fix.get(key)
            if dop is not None:
                lines.append(f"  {label} (3D fixes): {dop['min']:.2f}-{dop['max']:.2f}, "
                             f"median {dop['median']:.2f}")
        screen = fix.get("quality_screen")
        if screen and (screen["few_satellites"] or screen["high_hdop"]):
            lines.append(f"  solve leaves out {screen['few_satellites']} fixes with fewer than "
                         f"{screen['min_satellites']} satellites and {screen['high_hdop']} with "
                         f"HDOP above {screen['max_hdop']:g} (defaults; [gnss] min_satellites, "
                         "max_hdop)")
        acc = fix["accuracy_fields"]
        lines.append("  fields: " + ", ".join(f"{k.replace('_', ' ')} {'yes' if v else 'no'}"
                                              for k, v in acc.items()))
        out = fix["outages"]
        lines.append(f"  outages: {out['count']}" + (
            f" (longest {out['longest_s']:.3g} s from t={out['longest_at_s']:.3f} s)"
            if out["count"] else ""))
        timeline = fix["fix_timeline"]
        if 1 < len(timeline) <= 8:
            lines.append("  timeline: " + "; ".join(
                f"{seg['fix']} t={seg['start_s']:.1f}-{seg['end_s']:.1f}" for seg in timeline))

    lines.append("")
    for label, key in (("Onboard estimator", "onboard_estimator"), ("Truth", "truth")):
        traj = summary[key]
        lines.append(f"{label}: " + (f"{traj['name']} ({', '.join(traj['fields']) or 'no fields'}"
                                     f", {traj['samples']:,} samples)"
                                     if traj["present"] else "none"))
    inst = summary["installation"]
    if inst["antenna_lever_arm_m"] is not None or inst["onboard_gnss_delay_s"]:
        arm = inst["antenna_lever_arm_m"]
        delays = inst["onboard_gnss_delay_s"] or {}
        lines.append("Installation (autopilot parameters): " + "; ".join(
            ([f"GNSS lever arm {arm[0]:.3f}, {arm[1]:.3f}, {arm[2]:.3f} m (body FRD)"]
             if arm is not None else [])
            + [f"onboard GNSS delay {name} = {1e3 * v:.0f} ms" for name, v in delays.items()]))
    if "stationary_periods" in summary:
        periods = summary["stationary_periods"]
        lines.append("Stationary periods: " + ("none" if not periods else "; ".join(
            f"t={p['start_s']:.1f}-{p['end_s']:.1f} s (confidence {p['confidence']:.2f})"
            for p in periods)))

    lines += ["", f"Dropped records: {summary['dropped_total']:,}" if summary["dropped"]
              else "Dropped records: none"]
    lines += [f"  {what}: {count:,}" for what, count in summary["dropped"].items()]
    lines.append(f"Warnings: {len(summary['warnings'])}" if summary["warnings"]
                 else "Warnings: none")
    lines += [f"  ! {w}" for w in summary["warnings"]]
    return "\n".join(lines)
