"""Synthetic logs for the sanity-check and `insproc info` tests: in-memory Log objects and
insproc CSV folders written with pandas."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from insproc.log import GnssData, ImuData, Log
from insproc.readers.csv import RATE_COLS

GRAVITY = 9.81
LAT_DEG, LON_DEG, ALT_M = 47.3977, 8.5456, 488.0


def still_imu(rate_hz=400.0, duration_s=30.0, gravity_dir=(0.0, 0.0, -1.0), seed=0,
              gyro_noise=0.003, accel_noise=0.03):
    """Times, gyro (rad/s) and accel (m/s^2) of an IMU at rest with gravity along
    ``gravity_dir`` (the upward specific force, -Z for a level FRD IMU)."""
    rng = np.random.default_rng(seed)
    n = int(round(rate_hz * duration_s))
    t = np.arange(n) / rate_hz
    gyro = rng.normal(0.0, gyro_noise, (n, 3))
    up = np.asarray(gravity_dir, dtype=float)
    accel = rng.normal(0.0, accel_noise, (n, 3)) + GRAVITY * up / np.linalg.norm(up)
    return t, gyro, accel


def gnss_rows(duration_s=30.0, rate_hz=5.0, fix_type=None):
    """A dict of gnss.csv columns for a receiver at rest with a 3D fix (or ``fix_type``)."""
    n = int(round(rate_hz * duration_s))
    t = np.arange(n) / rate_hz
    return {"time_s": t, "lat_deg": np.full(n, LAT_DEG), "lon_deg": np.full(n, LON_DEG),
            "alt_m": np.full(n, ALT_M),
            "fix_type": np.full(n, 3) if fix_type is None else fix_type,
            "num_sats": np.where(np.arange(n) % 2 == 0, 9, 12)}


def memory_log(t, gyro, accel, gnss=None, increments=False) -> Log:
    """A Log holding one IMU (and the GnssData ``gnss``), as a reader would return it."""
    return Log(source="memory", format="test", imu=ImuData(t, gyro, accel, increments=increments),
               gnss=gnss)


def memory_gnss(rows: dict) -> GnssData:
    lla = np.column_stack([np.radians(rows["lat_deg"]), np.radians(rows["lon_deg"]),
                           rows["alt_m"]]).astype(float)
    return GnssData(rows["time_s"], lla, fix_type=np.asarray(rows["fix_type"], dtype=int),
                    num_sats=np.asarray(rows["num_sats"], dtype=float))


def write_csv_folder(folder: Path, t, gyro, accel, gnss: dict | None = None,
                     extra_files: dict[str, dict] | None = None) -> Path:
    """Write an insproc CSV log folder (imu.csv, optional gnss.csv and other files)."""
    folder.mkdir(parents=True, exist_ok=True)
    imu = pd.DataFrame(np.column_stack([gyro, accel]), columns=RATE_COLS)
    imu.insert(0, "time_s", t)
    imu.to_csv(folder / "imu.csv", index=False)
    if gnss is not None:
        pd.DataFrame(gnss).to_csv(folder / "gnss.csv", index=False)
    for name, columns in (extra_files or {}).items():
        pd.DataFrame(columns).to_csv(folder / name, index=False)
    return folder
