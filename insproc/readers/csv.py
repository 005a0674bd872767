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

import codecs
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import LogFormatError
from ..log import BaroData, GnssData, ImuData, Log, MagData, OdometryData, Trajectory
from .clean import clean_time, kept_rows

RATE_COLS = ["gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s",
             "accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2"]
INC_COLS = ["dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad",
            "dvel_x_m_s", "dvel_y_m_s", "dvel_z_m_s"]
LLA_COLS = ["lat_deg", "lon_deg", "alt_m"]
VEL_COLS = ["vn_m_s", "ve_m_s", "vd_m_s"]
POS_SIGMA_COLS = ["sigma_n_m", "sigma_e_m", "sigma_d_m"]
VEL_SIGMA_COLS = ["sigma_vn_m_s", "sigma_ve_m_s", "sigma_vd_m_s"]
EULER_COLS = ["roll_deg", "pitch_deg", "yaw_deg"]


#: rows parsed at a time: the file is never held whole, as bytes or as text
CHUNK_ROWS = 1 << 20
#: lines that hold no record: blank, or a comment (``#``)
_NO_RECORD = re.compile(r"^[^\S\n]*(?:#.*)?$", re.MULTILINE)
#: line breaks other than ``\n`` that str.splitlines also splits at
_OTHER_BREAKS = re.compile("[\r\x0b\x0c\x1c-\x1e\x85\u2028\u2029]")
#: ASCII bytes that, first on a line, make it hold no record or may (white space, ``#``, an
#: empty line's newline), and the line breaks other than newline
_LINE_START_SUSPECT = np.zeros(256, dtype=bool)
_LINE_START_SUSPECT[[0x09, 0x0A, 0x0B, 0x0C, 0x0D, 0x1C, 0x1D, 0x1E, 0x1F, 0x20, 0x23]] = True
_ASCII_OTHER_BREAKS = (b"\r", b"\x0b", b"\x0c", b"\x1c", b"\x1d", b"\x1e")


def _plain_records(part: bytes) -> int:
    """The number of lines of the ASCII ``part`` when each of them holds a record (none is
    blank, commented or starts with white space, no line break but newline), else -1 (then
    they are counted one by one). Whole-block numpy: a block of a long log is megabytes."""
    a = np.frombuffer(part, dtype=np.uint8)
    newlines = np.flatnonzero(a == 0x0A)
    if not len(a) or a[-1] == 0x0A or _LINE_START_SUSPECT[a[0]] \
            or _LINE_START_SUSPECT[a[newlines + 1]].any() \
            or any(c in part for c in _ASCII_OTHER_BREAKS):
        return -1
    return len(newlines) + 1


class _CsvText:
    """The text of a CSV file for pandas, decoded block by block as pandas reads it: bytes that
    are not UTF-8 become U+FFFD (then a non-numeric cell), NUL bytes are dropped, and the lines
    that hold a record (not blank, not a comment) are counted in :attr:`records`.

    A block of ASCII bytes without NUL (nearly every block of a real file) is handed over as
    bytes: it is its own UTF-8 text, and pandas's parser takes bytes as they are (it encodes
    text to UTF-8 first), so the parser sees the same bytes either way."""

    def __init__(self, fh):
        self._fh = fh
        self._decoder = codecs.getincrementaldecoder("utf-8")("replace")
        self._tail = ""  # the line the last block ended inside
        self.records = 0

    def read(self, size: int = -1) -> str | bytes:
        size = size if size and size > 0 else 1 << 22
        while True:
            raw = self._fh.read(size)
            if raw and raw.isascii() and b"\x00" not in raw and not self._decoder.getstate()[0]:
                self._count_ascii(raw)
                return raw
            text = self._decoder.decode(raw, final=not raw).replace("\x00", "")
            self._count(text, final=not raw)
            if text or not raw:  # a block of NUL bytes alone is not the end of the file
                return text

    def _count_ascii(self, raw: bytes) -> None:
        """:meth:`_count` of a block of ASCII bytes, fast when every line is a record."""
        if not self._tail.isascii():
            self._count(raw.decode("ascii"), final=False)
            return
        data = self._tail.encode("ascii") + raw
        cut = data.rfind(b"\n")
        if cut < 0:
            self._tail = data.decode("ascii")
            return
        part, self._tail = data[:cut], data[cut + 1:].decode("ascii")
        n = _plain_records(part)
        if n >= 0:
            self.records += n
        else:
            self._tail, tail = "", self._tail
            self._count(part.decode("ascii"), final=True)
            self._tail = tail

    def _count(self, text: str, final: bool) -> None:
        text = self._tail + text
        if final:
            part, self._tail = text, ""
            if not part:
                return
        else:
            cut = text.rfind("\n")
            if cut < 0:
                self._tail = text
                return
            part, self._tail = text[:cut], text[cut + 1:]
        if _OTHER_BREAKS.search(part):
            self.records += sum(1 for ln in part.splitlines()
                                if ln.strip() and not ln.lstrip().startswith("#"))
        else:
            self.records += part.count("\n") + 1 - len(_NO_RECORD.findall(part))


def _load_chunks(path: Path, required: list[str], log: Log | None = None, pick=None):
    """The column names of the table in ``path`` and its rows as float64 arrays, one per block
    of :data:`CHUNK_ROWS` lines (columns ``pick(names)`` when given, else all), every column
    numeric. Damaged lines (too many fields, undecodable bytes, text in a numeric column) are
    not fatal: the line is skipped or the cell becomes NaN, and each is counted in
    ``log.dropped``; the checks after reading drop rows that lack a needed value."""
    from .files import require_regular_file

    require_regular_file(path, "CSV file")
    chunks: list[np.ndarray] = []
    n_rows = coerced = 0
    names = None
    with open(path, "rb") as fh:
        text = _CsvText(fh)
        try:
            reader = pd.read_csv(text, skipinitialspace=True, comment="#", on_bad_lines="skip",
                                 chunksize=CHUNK_ROWS)
            for df in reader:
                if names is None:
                    names = [str(c).strip() for c in df.columns]
                    missing = [c for c in required if c not in names]
                    if missing:
                        raise LogFormatError(f"{path}: missing column(s) {', '.join(missing)}; "
                                             f"found {', '.join(names[:12])}")
                    chosen = pick(names) if pick is not None else names
                    index = [names.index(c) for c in chosen]
                df.columns = names
                n_rows += len(df)
                block = np.empty((len(df), len(index)))
                for j, i in enumerate(index):
                    col = df.iloc[:, i]
                    # pandas 3 reads text columns as the "str" dtype, not object: test for
                    # numbers instead
                    if not pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
                        was_empty = col.isna()
                        col = pd.to_numeric(col, errors="coerce")
                        coerced += int((col.isna() & ~was_empty).sum())
                    block[:, j] = col.to_numpy(dtype=float)
                chunks.append(block)
                del df
        except pd.errors.EmptyDataError:
            raise LogFormatError(f"{path}: file is empty; it needs a header row and data") from None
        except pd.errors.ParserError as exc:
            raise LogFormatError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") \
                from None
    if names is None:  # a header and no rows: pandas yields no chunk
        raise LogFormatError(f"{path}: no data rows")
    if n_rows == 0:
        raise LogFormatError(f"{path}: no data rows")
    if log is not None:
        log.note_dropped(f"{path.name}: malformed lines skipped (wrong number of fields)",
                         max(text.records - 1 - n_rows, 0))
        log.note_dropped(f"{path.name}: cells that are not numbers (read as missing)", coerced)
    return [names[i] for i in index], chunks


def _load(path: Path, required: list[str], log: Log | None = None) -> pd.DataFrame:
    """The table in ``path`` with every column numeric (see :func:`_load_chunks`)."""
    names, chunks = _load_chunks(path, required, log)
    return pd.DataFrame(np.concatenate(chunks) if len(chunks) > 1 else chunks[0],
                        columns=names)


def _gather(chunks: list[np.ndarray], groups: list[int]) -> list[np.ndarray]:
    """The columns of the row blocks ``chunks`` as contiguous arrays, ``groups`` columns each
    (1: shape (N,), k: (N, k)); every block is freed once copied, so the rows are held about
    once, not twice."""
    n = sum(len(c) for c in chunks)
    out = [np.empty(n) if k == 1 else np.empty((n, k)) for k in groups]
    row = 0
    while chunks:
        block = chunks.pop(0)
        col = 0
        for arr, k in zip(out, groups):
            arr[row:row + len(block)] = block[:, col] if k == 1 else block[:, col:col + k]
            col += k
        row += len(block)
        del block
    return out


def _timed(df: pd.DataFrame, log: Log, path: Path) -> pd.DataFrame:
    """``df`` with the rows :func:`clean_time` keeps (finite, increasing times)."""
    return pd.DataFrame(clean_time(df.to_numpy(dtype=float), log, str(path),
                                   time_col=list(df.columns).index("time_s")),
                        columns=df.columns)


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

    def imu_columns(names):
        for cols in (RATE_COLS, INC_COLS):
            if all(c in names for c in cols):
                return ["time_s", *cols]
        raise LogFormatError(
            f"{imu_path}: needs columns {', '.join(RATE_COLS)} (rates) or "
            f"{', '.join(INC_COLS)} (increments)")

    names, chunks = _load_chunks(imu_path, ["time_s"], log, pick=imu_columns)
    inc = names[1] == INC_COLS[0]
    t, gyro, accel = _gather(chunks, [1, 3, 3])
    keep = kept_rows(t, log, str(imu_path))
    if keep is not None:  # damaged or out of order: the kept rows, one array at a time
        t, gyro, accel = t[keep], gyro[keep], accel[keep]
    log.imu = ImuData(t, gyro, accel, increments=inc)

    gnss_path = folder / "gnss.csv"
    if gnss_path.exists():
        g = _load(gnss_path, ["time_s", *LLA_COLS], log)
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
        b = _load(baro_path, ["time_s", "alt_m"], log)
        b = _timed(b, log, baro_path)
        log.baro = BaroData(b["time_s"].to_numpy(float), b["alt_m"].to_numpy(float),
                            b["pressure_pa"].to_numpy(float) if "pressure_pa" in b else None)
    mag_path = folder / "mag.csv"
    if mag_path.exists():
        m = _load(mag_path, ["time_s", "mag_x_t", "mag_y_t", "mag_z_t"], log)
        m = _timed(m, log, mag_path)
        log.mag = MagData(m["time_s"].to_numpy(float),
                          m[["mag_x_t", "mag_y_t", "mag_z_t"]].to_numpy(float), calibrated=True)
    odo_path = folder / "odometry.csv"
    if odo_path.exists():
        o = _load(odo_path, ["time_s", "v_forward_m_s"], log)
        o = _timed(o, log, odo_path)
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
