"""The Python API: the commands of the command line as functions, results as pandas tables.

::

    import insproc

    log = insproc.read_log("flight.bin")              # insproc.log.Log, SI units, NED/FRD
    alignment = insproc.align(log)                    # insproc.estimation.align.Alignment
    run = insproc.solve(log, output_dir="out", force=True)
    run.smoothed.head()                               # DataFrame, the solution.csv columns
    run.summary["final_sigmas"]                       # the summary.json content, as a dict
    report = insproc.diagnose(run)                    # or insproc.diagnose("out")
    report["verdict"], report["headline"]

Everything here goes through the same code as the commands (readers, pipeline, writers); the
functions take keyword options named like the command-line options, in SI units and degrees
where the command line uses degrees. Errors a user can fix raise
:class:`insproc.errors.InsprocError` (the command line prints them as one line).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["read_log", "align", "solve", "diagnose", "Solution"]


def read_log(path, *, imu: int | None = None, imu_rotation_deg=None, accel_unit: str | None = None,
             gyro_unit: str | None = None, **topics):
    """Read any supported log (format detected by content) into an :class:`insproc.log.Log`.

    ``imu``: IMU instance (0-based) to use; ``imu_rotation_deg``: (roll, pitch, yaw) of the IMU
    in the body frame; ``accel_unit`` / ``gyro_unit``: what the log really stores when the reader
    got it wrong; ``imu_topic=``, ``gnss_topic=`` ...: MCAP/ULog topics.
    """
    from .readers import ReadOptions
    from .readers import read_log as _read

    rot = None if imu_rotation_deg is None else tuple(float(x) for x in imu_rotation_deg)
    return _read(path, ReadOptions(imu=imu, imu_rotation_deg=rot, accel_unit=accel_unit,
                                   gyro_unit=gyro_unit, **topics))


def _log(log_or_path):
    from .log import Log

    return log_or_path if isinstance(log_or_path, Log) else read_log(log_or_path)


def _config(config=None, preset=None, vehicle=None):
    from .config import Config, load_config

    if isinstance(config, Config):
        return config
    return load_config(config, preset, vehicle)


# ---- which IMU: one rule for align, solve (and what info says) -------------------------------

def imu_named(log, name: str):
    """``log`` with the IMU stream ``name`` as the one used (the others kept as alternatives);
    an InsprocError when the log has no such stream."""
    from .errors import InsprocError

    imus = [i for i in [log.imu, *log.other_imus] if i is not None]
    chosen = next((i for i in imus if i.name == name), None)
    if chosen is None:
        raise InsprocError(f"{log.source}: no IMU named {name!r} (the alignment file's); this "
                           f"log has {', '.join(i.name for i in imus) or 'none'}: align this log "
                           "again, or pass --imu N")
    if chosen is log.imu:
        return log
    return dataclasses.replace(log, imu=chosen, other_imus=[i for i in imus if i is not chosen])


def choose_imu(log, config, user_chose: bool = False):
    """The log with the IMU that ``solve`` would use, and the choice (scores) or None.

    With several IMUs at the same rate and none named by the user, each gets a forward pass and
    the one whose GNSS updates the gate rejects least is kept
    (:func:`insproc.pipeline.choose_imu`); ``align`` uses the same rule, so that ``align`` and
    ``solve`` work on the same IMU, and the alignment file names it.
    """
    from .pipeline import SolveOptions
    from .pipeline import choose_imu as _choose

    if user_chose or log.imu is None or not log.other_imus or log.gnss is None:
        return log, None
    return _choose(log, config, SolveOptions())


def align(log, *, config=None, preset: str | None = None, vehicle: str | None = None,
          heading_source: str = "auto", initial_yaw_deg: float | None = None,
          initial_yaw_sigma_deg: float | None = None, window=None, choose: bool = True):
    """Stationary detection, levelling, heading and initial sensor errors
    (:class:`insproc.estimation.align.Alignment`); ``log`` is a Log or a path.

    With several IMUs, the one ``solve`` would pick is used (``choose=False``: the log's
    primary IMU); the alignment's ``imu`` attribute and its JSON (``to_json_dict``, with
    :func:`alignment_json`) name it, so that ``solve --align FILE`` uses the same one.
    What ``solve`` takes from the log when the user said nothing (a strong rotation hint, the
    vehicle profile: :func:`insproc.log_hints.take_log_hints`) is taken here too, so that
    align and solve agree on the same log; ``log_hints`` and the warnings say what was taken.
    """
    from .estimation.align import align as _align
    from .log_hints import take_log_hints
    from .pipeline import WHEELED_VEHICLES

    log = _log(log)
    cfg = _config(config, preset, vehicle)
    given = set(log.warnings)
    log, cfg, hints = take_log_hints(log, cfg)
    hint_warnings = [w for w in log.warnings if w not in given]
    log, choice = choose_imu(log, cfg, user_chose=not choose)
    al = _align(log, cfg.imu, heading_source=heading_source,
                initial_yaw=None if initial_yaw_deg is None else math.radians(initial_yaw_deg),
                initial_yaw_sigma=None if initial_yaw_sigma_deg is None
                else math.radians(initial_yaw_sigma_deg),
                window=None if window is None else tuple(float(x) for x in window),
                ground_vehicle=cfg.aiding.nhc or cfg.aiding.vehicle in WHEELED_VEHICLES)
    al.imu = log.imu.name if log.imu is not None else None
    al.imu_choice = choice
    al.log_hints = hints
    al.warnings = list(dict.fromkeys(hint_warnings + list(al.warnings)))
    return al


def alignment_json(al) -> dict:
    """The alignment's JSON dict with the IMU it was computed on (``imu``, ``imu_choice``)."""
    d = al.to_json_dict()
    if getattr(al, "log_hints", None):
        d["log_hints"] = al.log_hints
    if getattr(al, "imu", None):
        d["imu"] = al.imu
        if getattr(al, "imu_choice", None):
            d["imu_choice"] = al.imu_choice
    return d


# ---- solve ----------------------------------------------------------------------------------

@dataclass
class Solution:
    """What :func:`solve` returns.

    ``smoothed`` / ``forward``: the solution tables (the columns of ``solution.csv``: ``time_s``
    on the log's clock, degrees, m, m/s, sigmas, biases, extra states; plus ``utc`` as pandas
    UTC timestamps and ``gps_time_s`` when the log ties its clock to UTC); ``smoothed`` is None
    without the smoother. ``summary``: the content of summary.json. ``innovations``: a table per
    measurement type (time, innovation components, sigma, NIS, accepted). ``result`` and
    ``log``: the in-memory objects (:class:`insproc.solution.RunResult`, :class:`insproc.log.Log`).
    ``files``: what was written when ``output_dir`` was given.
    """

    smoothed: object | None
    forward: object
    summary: dict
    innovations: dict = field(default_factory=dict)
    result: object | None = None
    log: object | None = None
    files: list = field(default_factory=list)

    @property
    def best(self):
        """The smoothed table when there is one, else the forward one."""
        return self.smoothed if self.smoothed is not None else self.forward


def innovation_frames(innovations: dict) -> dict:
    """A DataFrame per measurement type: ``time_s``, each component's innovation and sigma
    (in the measurement's unit), ``nis``, ``accepted``."""
    import numpy as np
    import pandas as pd

    out = {}
    for name, rec in innovations.items():
        inn = np.asarray(rec.innovation, float).reshape(len(rec), rec.dim)
        sig = np.sqrt(np.maximum(np.einsum("nii->ni", np.asarray(rec.innovation_cov, float)
                                           .reshape(len(rec), rec.dim, rec.dim)), 0.0))
        cols = {"time_s": np.asarray(rec.time_s, float)}
        for i, comp in enumerate(rec.components):
            cols[f"{comp}_{rec.unit}"] = inn[:, i]
            cols[f"sigma_{comp}_{rec.unit}"] = sig[:, i]
        cols["nis"] = np.asarray(rec.nis, float)
        cols["accepted"] = np.asarray(rec.accepted, bool)
        out[name] = pd.DataFrame(cols)
    return out


def solve(log, *, config=None, preset: str | None = None, vehicle: str | None = None,
          alignment=None, output_dir=None, force: bool = False, mcap_flavor: str = "foxglove",
          export=(), progress=None, smooth: bool | None = None, rate_hz: float | None = None,
          heading_source: str = "auto", initial_yaw_deg: float | None = None,
          initial_yaw_sigma_deg: float | None = None, window=None, gnss_outages=(),
          choose_imu: bool = True, tune: bool = True) -> Solution:
    """Alignment, forward EKF and RTS smoother on ``log`` (a Log or a path); a
    :class:`Solution`.

    ``config``: a TOML path or :class:`insproc.config.Config`; ``alignment``: an Alignment (or
    the JSON dict ``insproc align -o`` writes) to start from, whose IMU is then used;
    ``output_dir``: also write the run's files there (as ``insproc solve -o``), ``export``: track
    formats to add (``"kml"``, ``"gpx"``, ``"geojson"``, ``"parquet"``); ``progress``:
    callable(stage, fraction). ``choose_imu=False`` keeps the log's primary IMU. ``tune``:
    identify the noise model from the log (kept only if it passes the held-out self-test), as
    ``insproc solve`` does by default; ``tune=False`` is ``--tune off``.
    """
    from .pipeline import SolveOptions
    from .pipeline import solve as _solve
    from .writers.export import solution_frame
    from .writers.run import run_summary_dict
    from .writers.timebase import TimeBase

    log = _log(log)
    cfg = _config(config, preset, vehicle)
    if smooth is not None:
        cfg.filter.smooth = bool(smooth)
    if rate_hz is not None:
        cfg.filter.output_rate_hz = float(rate_hz)
    if isinstance(alignment, dict):
        from .estimation.align import Alignment

        imu = alignment.get("imu")
        alignment = Alignment.from_json_dict(alignment)
        alignment.imu = imu
    if alignment is not None and getattr(alignment, "imu", None):
        log = imu_named(log, alignment.imu)
    prepare = None
    if output_dir is not None:
        from .writers.atomic import prepare_output_dir

        prepare = Path(output_dir)
        prepare_output_dir(prepare, force)  # refuse before a long run, not after it
    options = SolveOptions(
        heading_source=heading_source,
        initial_yaw=None if initial_yaw_deg is None else math.radians(initial_yaw_deg),
        initial_yaw_sigma=None if initial_yaw_sigma_deg is None
        else math.radians(initial_yaw_sigma_deg),
        alignment=alignment, gnss_outages=list(gnss_outages), progress=progress,
        align_window=None if window is None else tuple(float(x) for x in window),
        choose_imu=choose_imu, tune=tune)
    result = _solve(log, cfg, options)
    timebase = TimeBase.from_log(log)
    files = []
    if prepare is not None:
        from .writers.run import load_summary, write_run

        files = write_run(result, log, prepare, force=force, mcap_flavor=mcap_flavor,
                          config_dict=cfg.as_dict(), input_path=log.source, export=export)
        summary = load_summary(prepare)
    else:
        if export:
            from .errors import InsprocError

            raise InsprocError("export needs output_dir: the exports are files beside the run")
        summary = run_summary_dict(result, log, cfg.as_dict(), log.source, None, {})
    return Solution(
        smoothed=None if result.smoothed is None else solution_frame(result.smoothed, timebase),
        forward=solution_frame(result.forward, timebase), summary=summary,
        innovations=innovation_frames(result.innovations), result=result, log=log, files=files)


# ---- diagnose -------------------------------------------------------------------------------

def diagnose_run(run):
    """(diagnosis, RunResult, reference, truth) of a run folder or a :class:`Solution`."""
    from .diagnostics import diagnose as _diagnose

    if isinstance(run, Solution):
        log = run.log
        reference = log.reference if log is not None else None
        truth = log.truth if log is not None else None
        name = Path(log.source).name if log is not None else None
        return _diagnose(run.result, reference, truth, log_name=name), run.result, reference, truth
    from .run_folder import load_run_checked

    # every file of the folder checked: a damaged one is one line naming it
    result, reference, truth = load_run_checked(run)
    source = _summary_source(run)
    name = Path(source).name if source else None
    return _diagnose(result, reference, truth, log_name=name), result, reference, truth


def _summary_source(run) -> str | None:
    """The input path recorded in a (checked) run folder's summary.json, if any."""
    from .writers.run import load_summary

    inp = load_summary(run).get("input")
    return inp.get("path") if isinstance(inp, dict) else None


def diagnose(run) -> dict:
    """Convergence and consistency checks of a run (an output folder of ``solve``, or the
    :class:`Solution` :func:`solve` returned): the dict ``insproc diagnose --json`` prints, with
    ``verdict`` (pass/warn/fail), ``checks`` (failures first, each value with its ``unit``)
    and ``headline`` (RMS position difference against the truth or the onboard estimator)."""
    return diagnose_run(run)[0]
