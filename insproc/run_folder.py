"""A solve output folder read back for ``insproc diagnose``, file by file, so that a damaged run
(a truncated, emptied or overwritten file) is a one-line error naming the file, never a
traceback from deep inside the diagnostics."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from .errors import InsprocError
from .readers.files import require_regular_file

#: reading back a damaged file fails with any of these, depending on where the damage is
_DAMAGE = (ValueError, KeyError, TypeError, IndexError, AttributeError, zipfile.BadZipFile,
           EOFError, OSError, UnicodeDecodeError)


def _damaged(path: Path, why: str) -> InsprocError:
    return InsprocError(f"{path}: damaged ({why}); run 'insproc solve' again to rewrite the "
                        "output folder")


def _reason(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}"[:160] if text else type(exc).__name__


def _check_times(path: Path, t: np.ndarray, what: str) -> None:
    if len(t) < 2:
        raise _damaged(path, f"{len(t)} {what} row(s), at least 2 needed")
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise _damaged(path, "time_s is not finite and increasing")


def load_run_checked(run: str | Path):
    """``(result, reference, truth)`` of a solve output folder, or a one-line error naming the
    damaged file."""
    from .writers.csv import read_solution_csv
    from .writers.run import SUMMARY, is_run_dir, load_reference, load_run, read_innovations

    run = Path(run)
    if not is_run_dir(run):
        raise InsprocError(
            f"{run}: not an output folder of 'insproc solve' (no {SUMMARY}); run "
            f"'insproc solve' on the log first and give its output folder")
    for member in run.iterdir():
        require_regular_file(member, "run file", folder_ok=True)
    summary_path = run / SUMMARY
    try:
        summary = json.loads(summary_path.read_bytes().decode("utf-8"))
    except _DAMAGE as exc:
        raise _damaged(summary_path, _reason(exc)) from None
    if not isinstance(summary, dict) or not isinstance(summary.get("solution"), dict) \
            or "smoothed" not in summary["solution"]:
        raise _damaged(summary_path, "not the JSON object 'insproc solve' writes")
    for key in ("stats", "alignment"):
        if not isinstance(summary.get(key) or {}, dict):
            raise _damaged(summary_path, f"'{key}' is not an object")
    if not isinstance(summary.get("warnings") or [], list):
        raise _damaged(summary_path, "'warnings' is not a list")
    names = ["solution.csv"] + (["solution_forward.csv"] if summary["solution"]["smoothed"]
                                else [])
    for name in names:
        path = run / name
        if not path.is_file():
            continue  # load_run names the missing file
        try:
            sol = read_solution_csv(path)
        except _DAMAGE as exc:
            raise _damaged(path, _reason(exc)) from None
        _check_times(path, sol.time_s, "solution")
        if not np.all(np.isfinite(sol.lla)) or not np.all(np.isfinite(sol.pos_sigma_ned)):
            raise _damaged(path, "positions or sigmas are not finite numbers")
    path = run / "innovations.npz"
    if path.is_file():
        try:
            records = read_innovations(path)
        except _DAMAGE as exc:
            raise _damaged(path, _reason(exc)) from None
        for rec in records.values():
            n = len(rec.time_s)
            if (rec.innovation.ndim != 2 or rec.innovation.shape[0] != n
                    or rec.innovation_cov.shape != (n, rec.dim, rec.dim)
                    or rec.nis.shape != (n,) or rec.accepted.shape != (n,)):
                raise _damaged(path, f"the arrays of '{rec.name}' do not fit together")
    try:
        result = load_run(run)
    except _DAMAGE as exc:
        raise _damaged(run, _reason(exc)) from None
    trajectories = []
    for which in ("reference", "truth"):
        path = run / f"{which}.csv"
        try:
            traj = load_reference(run, which)
        except _DAMAGE as exc:
            raise _damaged(path, _reason(exc)) from None
        if traj is not None:
            _check_times(path, traj.time_s, which)
        trajectories.append(traj)
    return result, trajectories[0], trajectories[1]
