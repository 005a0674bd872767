"""solution.csv: one row per output epoch, degrees at this edge, everything else SI.

Columns, in order: time and state (``time_s, lat_deg, lon_deg, alt_m, vn_m_s, ve_m_s, vd_m_s,
roll_deg, pitch_deg, yaw_deg``), their 1-sigma (``sigma_n_m ... sigma_yaw_deg``), the estimated
biases and their sigmas, then any extra states with their sigmas, named with their SI unit
(``baro_bias_m``, ``gnss_delay_s``, ``gnss_lever_x_m``, ``odometry_scale``, ``accel_scale_x``
...). ``alt_m`` is the height the log's GNSS gives
(ellipsoidal unless the reader said otherwise); yaw is in [0, 360). ``time_s`` is the log's
own clock; when the log ties it to UTC (see :mod:`insproc.writers.timebase`) the last two
columns are ``gps_time_s`` (seconds since 1980-01-06, GPS time) and ``utc`` (ISO 8601).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..solution import NavSolution
from .csv_log import write_table
from .timebase import TimeBase

SIGMA_COLS = ["sigma_n_m", "sigma_e_m", "sigma_d_m", "sigma_vn_m_s", "sigma_ve_m_s",
              "sigma_vd_m_s", "sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg"]
BIAS_COLS = ["accel_bias_x_m_s2", "accel_bias_y_m_s2", "accel_bias_z_m_s2",
             "gyro_bias_x_rad_s", "gyro_bias_y_rad_s", "gyro_bias_z_rad_s"]
BIAS_SIGMA_COLS = ["sigma_" + c for c in BIAS_COLS]


def solution_table(sol: NavSolution) -> pd.DataFrame:
    """The solution as a table in the solution.csv layout."""
    yaw = np.degrees(sol.euler[:, 2]) % 360.0
    cols = {
        "time_s": sol.time_s,
        "lat_deg": np.degrees(sol.lla[:, 0]),
        "lon_deg": np.degrees(sol.lla[:, 1]),
        "alt_m": sol.lla[:, 2],
        "vn_m_s": sol.vel_ned[:, 0], "ve_m_s": sol.vel_ned[:, 1], "vd_m_s": sol.vel_ned[:, 2],
        "roll_deg": np.degrees(sol.euler[:, 0]), "pitch_deg": np.degrees(sol.euler[:, 1]),
        "yaw_deg": yaw,
    }
    sig = np.hstack([sol.pos_sigma_ned, sol.vel_sigma_ned, np.degrees(sol.euler_sigma)])
    cols.update(dict(zip(SIGMA_COLS, sig.T)))
    cols.update(dict(zip(BIAS_COLS, np.hstack([sol.accel_bias, sol.gyro_bias]).T)))
    cols.update(dict(zip(BIAS_SIGMA_COLS,
                         np.hstack([sol.accel_bias_sigma, sol.gyro_bias_sigma]).T)))
    for name, values in sol.extra.items():
        values = values.reshape(len(sol), -1)
        sigmas = sol.extra_sigma[name].reshape(len(sol), -1)
        unit = sol.extra_units.get(name, "")
        for i in range(values.shape[1]):
            # one column per axis (x, y, z) or just the name, then the SI unit if any
            col = name + (f"_{'xyz'[i]}" if values.shape[1] == 3 else
                          f"_{i}" if values.shape[1] > 1 else "") + (f"_{unit}" if unit else "")
            cols[col] = values[:, i]
            cols[f"sigma_{col}"] = sigmas[:, i]
    return pd.DataFrame(cols)


#: printed precision: nanoseconds and 1e-10 deg (10 um) for time and position, ten significant
#: digits for everything else (as "%.10g" would, in the compiled formatter's notation)
_COLUMN_FORMATS = {"time_s": "%.9f", "lat_deg": "%.10f", "lon_deg": "%.10f",
                   "gps_time_s": "%.6f"}


def write_solution_csv(sol: NavSolution, path: str | Path, timebase: TimeBase | None = None) -> None:
    """Write ``sol`` to ``path`` (the caller makes the write atomic); with a ``timebase`` that
    knows UTC, ``gps_time_s`` and ``utc`` columns follow the others (:func:`time_columns`).

    Formatting runs in the compiled row formatter of :mod:`.csv_log`: pandas' float formatting
    took several seconds for an hour at 10 Hz.
    """
    table = solution_table(sol)
    write_timed_table(Path(path), table, timebase)


def time_columns(time_s: np.ndarray, timebase: TimeBase | None) -> tuple[dict, dict]:
    """The UTC columns of a table at log times ``time_s``: ``({"gps_time_s": (N,)},
    {"utc": (N,) ISO strings})``, both empty when the log's clock is not tied to UTC."""
    if timebase is None or not timebase.has_utc:
        return {}, {}
    return {"gps_time_s": timebase.gps_time_s(time_s)}, {"utc": timebase.utc_iso(time_s)}


def write_timed_table(path: Path, table: pd.DataFrame, timebase: TimeBase | None) -> None:
    """``table`` (numeric, with ``time_s``) and its UTC columns as a CSV file."""
    numeric, text = time_columns(table["time_s"].to_numpy(float), timebase)
    names = [*table.columns, *numeric]
    data = np.column_stack([table.to_numpy(dtype=float), *numeric.values()])
    formats = [_COLUMN_FORMATS.get(c, "%.9e") for c in names]
    write_table(path, names, data, formats, text=text)


def read_solution_csv(path: str | Path, label: str = "smoothed") -> NavSolution:
    """Read a solution.csv back (extra states and the full position covariance are not kept;
    the covariance is rebuilt diagonal from the sigmas)."""
    df = pd.read_csv(path)
    deg = np.radians
    pos_sigma = df[SIGMA_COLS[0:3]].to_numpy(float)
    return NavSolution(
        label=label,
        time_s=df["time_s"].to_numpy(float),
        lla=np.column_stack([deg(df["lat_deg"]), deg(df["lon_deg"]), df["alt_m"]]),
        vel_ned=df[["vn_m_s", "ve_m_s", "vd_m_s"]].to_numpy(float),
        euler=deg(df[["roll_deg", "pitch_deg", "yaw_deg"]].to_numpy(float)),
        pos_sigma_ned=pos_sigma,
        vel_sigma_ned=df[SIGMA_COLS[3:6]].to_numpy(float),
        euler_sigma=deg(df[SIGMA_COLS[6:9]].to_numpy(float)),
        accel_bias=df[BIAS_COLS[0:3]].to_numpy(float),
        gyro_bias=df[BIAS_COLS[3:6]].to_numpy(float),
        accel_bias_sigma=df[BIAS_SIGMA_COLS[0:3]].to_numpy(float),
        gyro_bias_sigma=df[BIAS_SIGMA_COLS[3:6]].to_numpy(float),
        pos_cov_ned=np.einsum("ni,ij->nij", pos_sigma**2, np.eye(3)),
    )
