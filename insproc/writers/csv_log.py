"""Write a :class:`insproc.log.Log` as an insproc CSV log folder (the layout
:mod:`insproc.readers.csv` reads): ``imu.csv``, ``gnss.csv``, optional ``baro.csv``,
``mag.csv``, ``odometry.csv``, ``reference.csv`` and ``truth.csv`` (the truth with, when the
log's metadata holds them, the true sensor biases as ``accel_bias_{x,y,z}_m_s2`` and
``gyro_bias_{x,y,z}_rad_s`` columns, the same names ``solution.csv`` uses).

Numbers are formatted by a compiled kernel (:mod:`insproc.writers.textfmt`; a 1-hour 400 Hz
IMU file is ten million numbers; ``numpy.savetxt`` needs tens of seconds for that on a small
machine). IMU values keep 16 significant digits, so increments read back to about 1e-16
relative.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InsprocError
from ..log import Log, Trajectory
from ..readers.csv import (
    EULER_COLS,
    INC_COLS,
    LLA_COLS,
    POS_SIGMA_COLS,
    RATE_COLS,
    VEL_COLS,
    VEL_SIGMA_COLS,
)
from .textfmt import format_rows

TIME_FMT = "%.9f"
IMU_FMT = "%.15e"
ACCEL_BIAS_COLS = ["accel_bias_x_m_s2", "accel_bias_y_m_s2", "accel_bias_z_m_s2"]
GYRO_BIAS_COLS = ["gyro_bias_x_rad_s", "gyro_bias_y_rad_s", "gyro_bias_z_rad_s"]
_ROWS_PER_CHUNK = 100_000


def write_table(path: Path, columns: list[str], data: np.ndarray, formats: list[str],
                preamble: str = "", text: dict[str, np.ndarray] | None = None) -> None:
    """Write ``data`` (N, len(columns)) as a CSV file with a header row (after ``preamble``,
    e.g. a ``# comment`` line); ``text``: further columns, each (N,) strings of one width
    (ISO times, say), appended after the numeric ones."""
    data = np.asarray(data, dtype=float)
    text = text or {}
    with open(path, "wb") as fh:
        fh.write((preamble + ",".join([*columns, *text]) + "\n").encode())
        for k in range(0, len(data), _ROWS_PER_CHUNK):
            rows = format_rows(data[k:k + _ROWS_PER_CHUNK], formats)
            for values in text.values():
                rows = append_text_column(rows, values[k:k + _ROWS_PER_CHUNK])
            fh.write(rows.tobytes())


def append_text_column(rows: np.ndarray, values: np.ndarray, sep: str = ",") -> np.ndarray:
    """``rows`` (uint8 text, lines ending in a newline) with ``sep`` and a value before each
    newline; the values (ASCII) are padded with spaces to one width and placed with numpy
    indexing (no per-row Python)."""
    values = np.asarray(values)
    width = max(int(np.char.str_len(values).max()), 1) if len(values) else 1
    lead = len(sep)
    cells = np.full((len(values), width + lead), ord(" "), dtype=np.uint8)
    cells[:, :lead] = np.frombuffer(sep.encode(), dtype=np.uint8)
    raw = np.frombuffer(values.astype(f"S{width}").tobytes(), dtype=np.uint8)
    body = raw.reshape(len(values), width)
    cells[:, lead:] = np.where(body == 0, ord(" "), body)  # shorter strings: padded
    newlines = np.flatnonzero(rows == ord("\n"))
    if len(newlines) != len(values):
        raise ValueError(f"{len(values)} text values for {len(newlines)} rows")
    step = width + lead
    row_of = np.searchsorted(newlines, np.arange(len(rows)), side="left")
    out = np.empty(len(rows) + len(values) * step, dtype=np.uint8)
    is_newline = np.zeros(len(rows), dtype=bool)
    is_newline[newlines] = True
    out[np.arange(len(rows)) + step * (row_of + is_newline)] = rows
    slots = (newlines + step * np.arange(len(values)))[:, None] + np.arange(step)
    out[slots] = cells
    return out


# ----------------------------------------------------------------------------------------------
# Streams to files
# ----------------------------------------------------------------------------------------------

class _Table:
    """Columns collected for one file: names, (N,) arrays, formats."""

    def __init__(self, time_s):
        self.names, self.arrays, self.formats = ["time_s"], [np.asarray(time_s)], [TIME_FMT]

    def add(self, names, values, fmt):
        if values is None:
            return
        values = np.asarray(values, dtype=float).reshape(len(self.arrays[0]), -1)
        self.names += names
        self.arrays += list(values.T)
        self.formats += [fmt] * len(names)

    def write(self, path: Path):
        write_table(path, self.names, np.column_stack(self.arrays), self.formats)


def _trajectory_table(traj: Trajectory, stride: int) -> _Table:
    sl = slice(None, None, stride)
    tab = _Table(traj.time_s[sl])
    if traj.lla is not None:
        tab.add(LLA_COLS[:2], np.degrees(traj.lla[sl, :2]), "%.12f")
        tab.add(LLA_COLS[2:], traj.lla[sl, 2], "%.6f")
    tab.add(VEL_COLS, None if traj.vel_ned is None else traj.vel_ned[sl], "%.9f")
    tab.add(EULER_COLS, None if traj.euler is None else np.degrees(traj.euler[sl]), "%.10f")
    return tab


def write_csv_folder(log: Log, folder: str | Path, truth_stride: int = 1) -> list[Path]:
    """Write every stream of ``log`` into the existing ``folder``; returns the files written.

    ``truth_stride`` keeps every n-th truth row (the truth is at the IMU rate in simulated logs).
    """
    folder = Path(folder)
    written = []
    if log.imu is None:
        raise InsprocError(f"{log.source}: no IMU stream to write")
    imu = log.imu
    tab = _Table(imu.time_s)
    cols = INC_COLS if imu.increments else RATE_COLS
    tab.add(cols[:3], imu.gyro, IMU_FMT)
    tab.add(cols[3:], imu.accel, IMU_FMT)
    tab.write(folder / "imu.csv")
    written.append(folder / "imu.csv")
    if log.gnss is not None:
        g = log.gnss
        tab = _Table(g.time_s)
        tab.add(LLA_COLS[:2], np.degrees(g.lla[:, :2]), "%.12f")
        tab.add(LLA_COLS[2:], g.lla[:, 2], "%.6f")
        tab.add(VEL_COLS, g.vel_ned, "%.6f")
        tab.add(POS_SIGMA_COLS, g.pos_sigma_ned, "%.6f")
        tab.add(VEL_SIGMA_COLS, g.vel_sigma_ned, "%.6f")
        tab.add(["fix_type"], g.fix_type, "%.0f")
        tab.add(["num_sats"], g.num_sats, "%.0f")
        tab.add(["hdop"], g.hdop, "%.2f")
        tab.add(["vdop"], g.vdop, "%.2f")
        tab.write(folder / "gnss.csv")
        written.append(folder / "gnss.csv")
    if log.baro is not None:
        tab = _Table(log.baro.time_s)
        tab.add(["alt_m"], log.baro.alt_m, "%.6f")
        tab.add(["pressure_pa"], log.baro.pressure_pa, "%.4f")
        tab.write(folder / "baro.csv")
        written.append(folder / "baro.csv")
    if log.mag is not None:
        tab = _Table(log.mag.time_s)
        tab.add(["mag_x_t", "mag_y_t", "mag_z_t"], log.mag.field_t, "%.10e")
        tab.write(folder / "mag.csv")
        written.append(folder / "mag.csv")
    if log.odometry is not None:
        tab = _Table(log.odometry.time_s)
        tab.add(["v_forward_m_s"], log.odometry.vel_body[:, 0], "%.9f")
        tab.write(folder / "odometry.csv")
        written.append(folder / "odometry.csv")
    if log.reference is not None:
        _trajectory_table(log.reference, 1).write(folder / "reference.csv")
        written.append(folder / "reference.csv")
    if log.truth is not None:
        tab = _trajectory_table(log.truth, truth_stride)
        n = len(log.truth)
        for key, names in (("true_accel_bias", ACCEL_BIAS_COLS),
                           ("true_gyro_bias", GYRO_BIAS_COLS)):
            bias = log.metadata.get(key)
            if bias is not None and np.shape(bias) == (n, 3):
                tab.add(names, np.asarray(bias)[::truth_stride], "%.12e")
        tab.write(folder / "truth.csv")
        written.append(folder / "truth.csv")
    return written


def write_csv_log(log: Log, outdir: str | Path, force: bool = False,
                  readme: str | None = None, truth_stride: int = 1) -> list[Path]:
    """Write ``log`` as a CSV log folder ``outdir``, atomically.

    Everything is written into a temporary folder beside ``outdir`` and renamed into place at
    the end, so an interrupted run leaves no half-written log. An existing ``outdir`` is
    replaced only with ``force``. ``readme`` (text) goes to ``README.txt`` in the folder.
    """
    outdir = Path(outdir)
    if outdir.exists() and not force:
        raise InsprocError(f"{outdir}: already exists; choose another folder or use --force "
                           "to replace it")
    if outdir.exists() and not outdir.is_dir():
        raise InsprocError(f"{outdir}: exists and is not a folder; remove it or choose another")
    parent = outdir.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", suffix=".partial", dir=parent))
        tmp.chmod(0o755)  # mkdtemp makes it private; the log is an ordinary folder
    except OSError as exc:
        raise InsprocError(f"{outdir}: cannot create the output folder ({exc.strerror})") from None
    try:
        written = write_csv_folder(log, tmp, truth_stride)
        if readme is not None:
            (tmp / "README.txt").write_text(readme)
            written.append(tmp / "README.txt")
        old = None
        if outdir.exists():
            old = parent / f"{tmp.name}.old"
            outdir.rename(old)
        tmp.rename(outdir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [outdir / p.name for p in written]


def folder_readme(log: Log, command: str = "", truth_stride: int = 1) -> str:
    """Plain-text description of the CSV folder written for ``log`` (for README.txt)."""
    sim = log.metadata.get("simulation")
    lines = [f"insproc CSV log: {log.source}", ""]
    if command:
        lines += ["Generated by:", f"    {command}", ""]
    if sim:
        lat, lon, h = sim["start_lla"]
        lines += [
            f"Simulated scenario '{sim['scenario']}', {sim['duration_s']:g} s, starting at "
            f"lat {np.degrees(lat):.6f} deg, lon {np.degrees(lon):.6f} deg, "
            f"h {h:.1f} m (WGS84 ellipsoidal).",
            "The truth is exact (analytic trajectory, sensor outputs from the physics, "
            "Gauss-Legendre quadrature); only the sensor errors are random.", ""]
        m = sim.get("imu_model")
        if m:
            lines += [
                "IMU errors (1-sigma): gyro white noise "
                f"{np.degrees(m['gyro_arw']) * 60:.3g} deg/sqrt(h), accel white noise "
                f"{m['accel_vrw'] * 60:.3g} m/s/sqrt(h); biases Gauss-Markov with sigma "
                f"{np.degrees(m['gyro_bias_sigma']) * 3600:.3g} deg/h, tau "
                f"{m['gyro_bias_tau_s']:g} s (gyro) and {m['accel_bias_sigma'] * 1e3 / 9.80665:.3g}"
                f" mg, tau {m['accel_bias_tau_s']:g} s (accel)"
                + (", random scale factors" if sim.get("scale_factors") else "") + ".", ""]
        else:
            lines += ["IMU: perfect (no errors).", ""]
        g = sim.get("gnss_model")
        if g:
            lines += [
                f"GNSS: {sim['gnss_rate_hz']:g} Hz, antenna at {tuple(g['lever_arm_m'])} m "
                f"(body FRD), white position noise {tuple(g['pos_sigma_m'])} m and velocity "
                f"noise {tuple(g['vel_sigma_m_s'])} m/s (N, E, D)"
                + (f", outages {[tuple(o) for o in g['outages']]} (start, duration s)"
                   if g["outages"] else "") + ".", ""]
    inc = log.imu is not None and log.imu.increments
    lines += [
        "Files (all times on one clock, seconds; body frame FRD, navigation frame NED):",
        "  imu.csv    time_s, " + (", ".join(INC_COLS) + "  (delta-angle rad and delta-velocity"
                                   " m/s over the interval ending at time_s)" if inc else
                                   ", ".join(RATE_COLS) + "  (rates at time_s)"),
    ]
    if log.gnss is not None:
        lines.append("  gnss.csv   time_s, lat_deg, lon_deg, alt_m (ellipsoidal), vn/ve/vd_m_s, "
                     "sigma_n/e/d_m, sigma_vn/ve/vd_m_s, fix_type, num_sats"
                     + (", hdop" if log.gnss.hdop is not None else "")
                     + (", vdop" if log.gnss.vdop is not None else ""))
    if log.baro is not None:
        lines.append("  baro.csv   time_s, alt_m")
    if log.mag is not None:
        lines.append("  mag.csv    time_s, mag_x_t, mag_y_t, mag_z_t (tesla, body FRD)")
    if log.truth is not None:
        rate = log.imu.rate_hz / truth_stride if log.imu is not None else 0.0
        lines.append(f"  truth.csv  time_s, lat_deg, lon_deg, alt_m, vn/ve/vd_m_s, roll/pitch/"
                     f"yaw_deg of the IMU at {rate:g} Hz"
                     + (", and the true biases accel_bias_*_m_s2, gyro_bias_*_rad_s"
                        if "true_gyro_bias" in log.metadata else ""))
    lines += ["", "Read it with: insproc solve <this folder> -o OUTDIR", ""]
    return "\n".join(lines)
