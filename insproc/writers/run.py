"""The output folder of ``insproc solve`` and reading it back for ``insproc diagnose``.

Files (all written atomically, see :mod:`insproc.writers.atomic`):

* ``solution.csv``: the best solution (smoothed when there is one), layout in
  :mod:`insproc.writers.csv`; ``solution_forward.csv``: the forward filter, when smoothed exists;
* ``innovations.npz``: per measurement type ``<name>/time_s`` (M,), ``<name>/innovation``
  (M, d), ``<name>/innovation_cov`` (M, d, d), ``<name>/nis`` (M,), ``<name>/accepted`` (M,)
  and a JSON string ``meta`` listing names, components and units; read with numpy alone;
* ``reference.csv`` / ``truth.csv``: the log's onboard estimator / simulator truth, when present
  (``time_s, lat_deg, lon_deg, alt_m, vn_m_s, ve_m_s, vd_m_s, roll_deg, pitch_deg, yaw_deg``;
  empty columns where the source lacks them; then ``gps_time_s, utc`` when the log knows UTC);
* ``summary.json``: input and its SHA-256, version, configuration, alignment, updates
  used/rejected per measurement, final sigmas, statistics (wall time ...), warnings, the
  clocks (``time``: the log's clock, its offset to UTC and where that came from);
* ``solution.mcap``: see :mod:`insproc.writers.mcap`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import time
import zipfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InsprocError
from ..jsonable import to_json
from ..log import Log, Trajectory
from ..solution import InnovationRecord, NavSolution, RunResult
from .atomic import output_dir
from .csv import read_solution_csv, write_solution_csv, write_timed_table
from .mcap import write_solution_mcap
from .timebase import TimeBase

SUMMARY = "summary.json"
TRAJECTORY_COLS = ["time_s", "lat_deg", "lon_deg", "alt_m", "vn_m_s", "ve_m_s", "vd_m_s",
                   "roll_deg", "pitch_deg", "yaw_deg"]



#: above this many output epochs (about 5.5 h at 10 Hz) the solution tables are written after
#: solution.mcap instead of beside it on a second thread: both writers' buffers at once raised
#: a 10 h log's peak memory by about 0.2 GB
SIDE_TABLES_MAX_EPOCHS = 200_000

def write_run(result: RunResult, log: Log | None, outdir: str | Path, force: bool = False,
              mcap_flavor: str = "foxglove", config_dict: dict | None = None,
              input_path: str | Path | None = None, export=(),
              input_sha256: Future | None = None) -> list[Path]:
    """Write every output of one ``solve`` run into ``outdir``; return the final file paths.

    ``log`` supplies the onboard reference / truth trajectories, the raw GNSS fixes, the
    clock's UTC offset and the log's warnings; ``input_path`` (default ``log.source``) is
    hashed into the summary, unless ``input_sha256`` (from :func:`hash_in_background` of that
    path) brings its hash; ``export``: track / table formats to add
    (:mod:`insproc.writers.export`).
    """
    if input_path is None and log is not None:
        input_path = log.source
    reference = log.reference if log is not None else None
    truth = log.truth if log is not None else None
    outdir = Path(outdir)
    timebase = TimeBase.from_log(log)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    hashed = Path(input_path) if input_path is not None else None
    trajectories = {name: traj.name for name, traj in (("reference", reference), ("truth", truth))
                    if traj is not None and len(traj)}
    names = (["solution.csv"] + (["solution_forward.csv"] if result.smoothed is not None else [])
             + ["innovations.npz"] + [f"{name}.csv" for name in trajectories])

    def tables(tmp: Path) -> None:
        write_solution_csv(result.best, tmp / "solution.csv", timebase)
        if result.smoothed is not None:
            write_solution_csv(result.forward, tmp / "solution_forward.csv", timebase)
        write_innovations(result.innovations, tmp / "innovations.npz")
        for name, traj in (("reference", reference), ("truth", truth)):
            if name in trajectories:
                write_trajectory_csv(traj, tmp / f"{name}.csv", timebase)

    # the input's hash and the tables on a second thread while this one writes solution.mcap:
    # their kernels, zlib and hashlib release the GIL, so on two cores they overlap; a long
    # solution's tables come after the MCAP, so that the two writers' buffers are not held at
    # once (memory over time on long logs)
    beside = len(result.best) <= SIDE_TABLES_MAX_EPOCHS
    with output_dir(outdir, force) as tmp, ThreadPoolExecutor(max_workers=1) as side:
        input_hash = input_sha256
        if input_hash is None and hashed and hashed.exists():
            input_hash = side.submit(sha256_file, hashed)
        tables_done = side.submit(tables, tmp) if beside else None
        counts = write_solution_mcap(result, tmp / "solution.mcap", mcap_flavor, reference,
                                     gnss=log.gnss if log is not None else None, truth=truth,
                                     timebase=timebase)
        if tables_done is None:
            tables(tmp)
        else:
            tables_done.result()
        names.append("solution.mcap")
        if export:
            from .export import write_exports

            sols = [s for s in (result.smoothed, result.forward) if s is not None]
            label = Path(input_path).name if input_path is not None else outdir.name
            names += [p.name for p in write_exports(sols, timebase, tmp, export, label)]
        if "stage_wall_s" in result.stats:  # the files so far: summary.json cannot time itself
            result.stats["stage_wall_s"]["write"] = time.perf_counter() - wall0
            if "stage_cpu_s" in result.stats:
                result.stats["stage_cpu_s"]["write"] = time.process_time() - cpu0
        summary = run_summary_dict(result, log, config_dict, input_path, mcap_flavor, counts,
                                   input_hash.result() if input_hash is not None else None)
        summary["trajectories"] = trajectories
        summary["files"] = names + [SUMMARY]
        (tmp / SUMMARY).write_text(json.dumps(to_json(summary), indent=2, allow_nan=False) + "\n")
        names.append(SUMMARY)
    return [outdir / n for n in names]


def hash_in_background(path: str | Path) -> Future:
    """:func:`sha256_file` of ``path`` beside the main thread (:func:`insproc.overlap.beside`;
    hashlib releases the GIL): ``solve`` starts it once the log is read, so that the input is
    hashed while the alignment runs instead of in the write stage (0.2-0.3 CPU-s for a 1-hour
    400 Hz CSV log). A missing file gives None, as :func:`run_summary` has it."""
    from ..overlap import beside

    return beside(lambda: sha256_file(path) if Path(path).exists() else None)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file (a folder input, e.g. a ROS bag folder, hashes its files in order)."""
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def update_counts(innovations: dict[str, InnovationRecord]) -> dict[str, dict]:
    """Updates attempted, used and rejected by the gate, per measurement type."""
    out = {}
    for name, rec in innovations.items():
        acc = np.asarray(rec.accepted, dtype=bool)
        out[name] = {"attempted": int(len(acc)), "used": int(acc.sum()),
                     "rejected": int((~acc).sum()), "dim": int(rec.dim), "unit": rec.unit,
                     "components": list(rec.components)}
    return out


def final_sigmas(sol: NavSolution) -> dict:
    """1-sigma of the last epoch, in the units of solution.csv."""
    if not len(sol):
        return {}
    deg_h = math.degrees(1.0) * 3600.0
    return {
        "position_ned_m": sol.pos_sigma_ned[-1].tolist(),
        "velocity_ned_m_s": sol.vel_sigma_ned[-1].tolist(),
        "attitude_deg": np.degrees(sol.euler_sigma[-1]).tolist(),
        "accel_bias_m_s2": sol.accel_bias_sigma[-1].tolist(),
        "gyro_bias_deg_h": (sol.gyro_bias_sigma[-1] * deg_h).tolist(),
    }


def run_summary_dict(result: RunResult, log: Log | None, config_dict, input_path, mcap_flavor,
                     mcap_counts, input_sha256: str | None = None) -> dict:
    """The content of summary.json as a dict (with the clocks: ``time``); ``input_sha256``:
    the input's hash when already computed."""
    summary = run_summary(result, log, config_dict, input_path, mcap_flavor, mcap_counts,
                          input_sha256)
    summary["time"] = TimeBase.from_log(log).as_dict(summary["solution"]["start_s"])
    return summary


def run_summary(result: RunResult, log: Log | None, config_dict, input_path, mcap_flavor,
                mcap_counts, input_sha256: str | None = None) -> dict:
    """The content of summary.json as a dict; ``input_sha256``: the input's hash when already
    computed."""
    best = result.best
    input_info = None
    if input_path is not None:
        p = Path(input_path)
        digest = input_sha256 or (sha256_file(p) if p.exists() else None)
        input_info = {"path": str(p.resolve()) if p.exists() else str(p),
                      "sha256": digest if p.exists() else None,
                      "format": log.format if log is not None else None}
    return {
        "insproc_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "input": input_info,
        "configuration": config_dict,
        "alignment": result.alignment,
        "solution": {"smoothed": result.smoothed is not None, "epochs": len(best),
                     "start_s": float(best.time_s[0]) if len(best) else None,
                     "end_s": float(best.time_s[-1]) if len(best) else None},
        "updates": update_counts(result.innovations),
        "final_sigmas": {"forward": final_sigmas(result.forward),
                         **({"smoothed": final_sigmas(result.smoothed)}
                            if result.smoothed is not None else {})},
        "stats": result.stats,
        "mcap": {"flavor": mcap_flavor, "messages": mcap_counts},
        "log": ({"assumptions": log.assumptions, "warnings": log.warnings,
                 "dropped": log.dropped} if log is not None else None),
        "warnings": result.warnings,
    }


# --- innovations ----------------------------------------------------------------------------

def write_innovations(innovations: dict[str, InnovationRecord], path: Path) -> None:
    """innovations.npz (layout in the module docstring)."""
    arrays = {}
    meta = []
    for name, rec in innovations.items():
        meta.append({"name": name, "components": list(rec.components), "unit": rec.unit})
        arrays[f"{name}/time_s"] = np.asarray(rec.time_s, dtype=float)
        arrays[f"{name}/innovation"] = np.asarray(rec.innovation, dtype=float)
        arrays[f"{name}/innovation_cov"] = np.asarray(rec.innovation_cov, dtype=float)
        arrays[f"{name}/nis"] = np.asarray(rec.nis, dtype=float)
        arrays[f"{name}/accepted"] = np.asarray(rec.accepted, dtype=bool)
    arrays["meta"] = np.array(json.dumps(meta))
    # np.savez_compressed's layout (a zip of .npy files), at zlib level 1 rather than 6: the
    # float columns hardly compress either way (5.71 vs 5.69 MB for the 1 h benchmark), and
    # level 1 takes half the time
    with open(path, "wb") as f, zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED,
                                                 compresslevel=1) as zf:
        for key, value in arrays.items():
            with zf.open(key + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def read_innovations(path: str | Path) -> dict[str, InnovationRecord]:
    with np.load(path, allow_pickle=False) as z:
        out = {}
        for m in json.loads(str(z["meta"])):
            n = m["name"]
            out[n] = InnovationRecord(
                name=n, components=m["components"], unit=m["unit"],
                time_s=z[f"{n}/time_s"], innovation=z[f"{n}/innovation"],
                innovation_cov=z[f"{n}/innovation_cov"], nis=z[f"{n}/nis"],
                accepted=z[f"{n}/accepted"])
    return out


# --- trajectories ---------------------------------------------------------------------------

def write_trajectory_csv(traj: Trajectory, path: Path, timebase: TimeBase | None = None) -> None:
    """``reference.csv`` / ``truth.csv``: a plain header row (``pd.read_csv`` loads it as it
    is; the trajectory's name is in summary.json ``trajectories``), UTC columns as in
    solution.csv when the log knows UTC."""
    n = len(traj)
    nan3 = np.full((n, 3), np.nan)
    lla = traj.lla if traj.lla is not None else nan3
    vel = traj.vel_ned if traj.vel_ned is not None else nan3
    eul = np.degrees(traj.euler) if traj.euler is not None else nan3.copy()
    eul[:, 2] %= 360.0
    data = np.column_stack([traj.time_s, np.degrees(lla[:, 0]), np.degrees(lla[:, 1]), lla[:, 2],
                            vel, eul])
    write_timed_table(path, pd.DataFrame(data, columns=TRAJECTORY_COLS), timebase)


def read_trajectory_csv(path: str | Path, name: str | None = None) -> Trajectory:
    """A trajectory CSV back (older runs' files with a ``# name`` first line too)."""
    with open(path) as f:
        first = f.readline()
    if name is None:
        name = first[2:].strip() if first.startswith("# ") else Path(path).stem
    df = pd.read_csv(path, comment="#")

    def part(cols, radian_cols):
        a = df[cols].to_numpy(float)
        a[:, radian_cols] = np.radians(a[:, radian_cols])
        return None if np.all(np.isnan(a)) else a

    return Trajectory(time_s=df["time_s"].to_numpy(float),
                      lla=part(["lat_deg", "lon_deg", "alt_m"], [0, 1]),
                      vel_ned=part(["vn_m_s", "ve_m_s", "vd_m_s"], []),
                      euler=part(["roll_deg", "pitch_deg", "yaw_deg"], [0, 1, 2]), name=name)


# --- reading a run back ---------------------------------------------------------------------

def is_run_dir(path: str | Path) -> bool:
    return (Path(path) / SUMMARY).is_file()


def load_summary(outdir: str | Path) -> dict:
    path = Path(outdir) / SUMMARY
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InsprocError(f"{outdir}: no {SUMMARY}; give the output folder of "
                           f"'insproc solve'") from None
    except json.JSONDecodeError as exc:
        raise InsprocError(f"{path}: not valid JSON ({exc.msg}); run 'insproc solve' "
                           f"again") from None


def load_run(outdir: str | Path) -> RunResult:
    """RunResult from a solve output folder (position covariance rebuilt diagonal from the
    sigmas, extra states not restored: what diagnostics need)."""
    outdir = Path(outdir)
    summary = load_summary(outdir)
    try:
        has_smoothed = summary["solution"]["smoothed"]
        best = read_solution_csv(outdir / "solution.csv",
                                 label="smoothed" if has_smoothed else "forward")
        forward = (read_solution_csv(outdir / "solution_forward.csv", label="forward")
                   if has_smoothed else best)
        innovations = read_innovations(outdir / "innovations.npz")
    except (FileNotFoundError, KeyError) as exc:
        raise InsprocError(f"{outdir}: incomplete solve output ({exc}); run 'insproc solve' "
                           f"again") from None
    return RunResult(forward=forward, smoothed=best if has_smoothed else None,
                     innovations=innovations, stats=summary.get("stats") or {},
                     alignment=summary.get("alignment") or {},
                     warnings=summary.get("warnings") or [])


def load_reference(outdir: str | Path, which: str = "reference") -> Trajectory | None:
    """The onboard estimator (``which="reference"``) or simulator truth (``"truth"``) saved by
    :func:`write_run`, or None."""
    path = Path(outdir) / f"{which}.csv"
    if not path.is_file():
        return None
    try:
        name = (load_summary(outdir).get("trajectories") or {}).get(which)
    except InsprocError:
        name = None
    return read_trajectory_csv(path, name)
