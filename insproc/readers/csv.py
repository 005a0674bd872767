"""insproc's own CSV log: a folder with ``imu.csv`` and ``gnss.csv`` (optional ``baro.csv``,
``mag.csv``, ``odometry.csv``, ``truth.csv``, ``reference.csv``), all times on one clock.

``imu.csv``: ``time_s`` and either rates ``gyro_{x,y,z}_rad_s, accel_{x,y,z}_m_s2`` or increments
``dtheta_{x,y,z}_rad, dvel_{x,y,z}_m_s``, body FRD.
``gnss.csv``: ``time_s, lat_deg, lon_deg, alt_m`` (ellipsoidal), optional ``vn_m_s, ve_m_s,
vd_m_s``, ``sigma_{n,e,d}_m``, ``sigma_{vn,ve,vd}_m_s``, ``fix_type``, ``num_sats``, ``hdop``,
``vdop`` (dilutions of precision, dimensionless; empty where unknown).
``truth.csv`` / ``reference.csv``: ``time_s, lat_deg, lon_deg, alt_m, vn_m_s, ve_m_s, vd_m_s,
roll_deg, pitch_deg, yaw_deg`` (any subset of the groups).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData, OdometryData, Trajectory
from .clean import clean_time

RATE_COLS = ["gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s",
             "accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2"]
INC_COLS = ["dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad",
            "dvel_x_m_s", "dvel_y_m_s", "dvel_z_m_s"]
LLA_COLS = ["lat_deg", "lon_deg", "alt_m"]
VEL_COLS = ["vn_m_s", "ve_m_s", "vd_m_s"]
POS_SIGMA_COLS = ["sigma_n_m", "sigma_e_m", "sigma_d_m"]
VEL_SIGMA_COLS = ["sigma_vn_m_s", "sigma_ve_m_s", "sigma_vd_m_s"]
EULER_COLS = ["roll_deg", "pitch_deg", "yaw_deg"]


def _load(path: Path, required: list[str]) -> pd.DataFrame:
    try:
        df = pd.read_csv(path, skipinitialspace=True, comment="#")
    except pd.errors.EmptyDataError:
        raise LogFormatError(f"{path}: file is empty; it needs a header row and data") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise LogFormatError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    df.columns = [c.strip() for c in df.columns]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise LogFormatError(f"{path}: missing column(s) {', '.join(missing)}; "
                             f"found {', '.join(df.columns[:12])}")
    if len(df) == 0:
        raise LogFormatError(f"{path}: no data rows")
    for c in df.columns:
        if df[c].dtype == object:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    return df


def _cols(df: pd.DataFrame, cols: list[str]) -> np.ndarray | None:
    if all(c in df.columns for c in cols):
        return df[cols].to_numpy(dtype=float)
    return None


def _column(df: pd.DataFrame, name: str) -> np.ndarray | None:
    return df[name].to_numpy(dtype=float, copy=True) if name in df.columns else None


def read_csv_folder(path: Path, options=None) -> Log:
    """Read an insproc CSV log folder (or a bare ``imu.csv`` file)."""
    folder = path if path.is_dir() else path.parent
    imu_path = path if not path.is_dir() else folder / "imu.csv"
    log = Log(source=str(path), format="insproc CSV")
    log.assumptions.append("CSV columns are in the units their names state, body FRD, NED, "
                           "WGS84 ellipsoidal height, one clock")

    df = _load(imu_path, ["time_s"])
    if all(c in df.columns for c in RATE_COLS):
        cols, inc = RATE_COLS, False
    elif all(c in df.columns for c in INC_COLS):
        cols, inc = INC_COLS, True
    else:
        raise LogFormatError(
            f"{imu_path}: needs columns {', '.join(RATE_COLS)} (rates) or "
            f"{', '.join(INC_COLS)} (increments)")
    data = df[["time_s", *cols]].to_numpy(dtype=float)
    data = clean_time(data, log, str(imu_path))
    log.imu = ImuData(data[:, 0], data[:, 1:4].copy(), data[:, 4:7].copy(), increments=inc)

    gnss_path = folder / "gnss.csv"
    if gnss_path.exists():
        g = _load(gnss_path, ["time_s", *LLA_COLS])
        arr = g.to_numpy(dtype=float)
        arr = clean_time(arr, log, str(gnss_path))
        g = pd.DataFrame(arr, columns=g.columns)
        lla = g[LLA_COLS].to_numpy(dtype=float, copy=True)  # writable: radians in place
        lla[:, :2] = np.radians(lla[:, :2])
        fix = g["fix_type"].to_numpy(dtype=float) if "fix_type" in g.columns else None
        log.gnss = GnssData(
            time_s=g["time_s"].to_numpy(dtype=float), lla=lla,
            vel_ned=_cols(g, VEL_COLS), pos_sigma_ned=_cols(g, POS_SIGMA_COLS),
            vel_sigma_ned=_cols(g, VEL_SIGMA_COLS),
            fix_type=None if fix is None else np.nan_to_num(fix).astype(int),
            num_sats=_column(g, "num_sats"), hdop=_column(g, "hdop"), vdop=_column(g, "vdop"))
        # rows without a usable fix are counted by insproc.sanity.check_log for every format

    baro_path = folder / "baro.csv"
    if baro_path.exists():
        b = _load(baro_path, ["time_s", "alt_m"])
        log.baro = BaroData(b["time_s"].to_numpy(float), b["alt_m"].to_numpy(float),
                            b["pressure_pa"].to_numpy(float) if "pressure_pa" in b else None)
    mag_path = folder / "mag.csv"
    if mag_path.exists():
        m = _load(mag_path, ["time_s", "mag_x_t", "mag_y_t", "mag_z_t"])
        log.mag = MagData(m["time_s"].to_numpy(float),
                          m[["mag_x_t", "mag_y_t", "mag_z_t"]].to_numpy(float), calibrated=True)
    odo_path = folder / "odometry.csv"
    if odo_path.exists():
        o = _load(odo_path, ["time_s", "v_forward_m_s"])
        vb = np.zeros((len(o), 3))
        vb[:, 0] = o["v_forward_m_s"].to_numpy(float)
        log.odometry = OdometryData(o["time_s"].to_numpy(float), vb)
    for name in ("truth", "reference"):
        p = folder / f"{name}.csv"
        if p.exists():
            setattr(log, name, read_trajectory_csv(p, name))
    return log


def read_trajectory_csv(path: Path, name: str) -> Trajectory:
    """A trajectory file in the solution.csv column layout (any subset of the column groups)."""
    t = _load(path, ["time_s"])
    lla = _cols(t, LLA_COLS)
    lla = None if lla is None else lla.copy()  # pandas 3 returns read-only views
    if lla is not None:
        lla[:, :2] = np.radians(lla[:, :2])
    euler = _cols(t, EULER_COLS)
    return Trajectory(t["time_s"].to_numpy(float), lla=lla, vel_ned=_cols(t, VEL_COLS),
                      euler=None if euler is None else np.radians(euler), name=name)
