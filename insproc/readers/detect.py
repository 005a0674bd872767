"""Format detection by content (magic bytes), not by file extension."""

from __future__ import annotations

from pathlib import Path

from ..errors import LogFormatError

ULOG_MAGIC = b"ULog\x01\x12\x35"
MCAP_MAGIC = b"\x89MCAP0\r\n"
DATAFLASH_HEAD = b"\xa3\x95\x80"  # header bytes, then message id 128: the FMT of FMT


def detect_format(path: Path) -> str:
    """Name of the format of ``path``: one of the keys of :data:`READERS`."""
    if path.is_dir():
        if (path / "imu.csv").exists():
            return "csv-folder"
        raise LogFormatError(
            f"{path}: folder has no imu.csv; a CSV log is a folder with imu.csv and gnss.csv")
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if not head:
        raise LogFormatError(f"{path}: file is empty")
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(DATAFLASH_HEAD):
        return "dataflash"
    if _looks_like_tlog(head):
        return "tlog"
    if _looks_like_text(head):
        first = head.decode("utf-8", "replace").splitlines()[0] if head else ""
        if first.lower().startswith("time_s"):
            return "csv-imu-file"
        if _looks_like_px4_ecl(head):
            return "px4-ecl-csv"
    raise LogFormatError(
        f"{path}: not a log format insproc reads (DataFlash .bin, MAVLink .tlog, PX4 .ulg, "
        ".mcap, or a CSV folder); check the file or convert it")


def _looks_like_text(head: bytes) -> bool:
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return b"\x00" not in head


def _looks_like_px4_ecl(head: bytes) -> bool:
    """PX4-ECL replay rows: ``integer microseconds, sensor name, values`` (no header)."""
    lines = head.decode("utf-8", "replace").splitlines()[:5]
    kinds = {"imu", "mag", "baro", "gps", "airspeed", "landed", "range", "flow", "vio", "ev"}
    fields = [ln.split(",") for ln in lines if ln.strip()]
    hits = sum(1 for f in fields
               if len(f) > 2 and f[0].strip().isdigit() and f[1].strip() in kinds)
    return bool(fields) and hits >= min(2, len(fields))


def _looks_like_tlog(head: bytes) -> bool:
    """A tlog is a sequence of (8-byte big-endian microsecond timestamp, MAVLink packet)."""
    pos, seen = 0, 0
    while pos + 10 < len(head) and seen < 3:
        stx = head[pos + 8]
        if stx == 0xFE:
            length = head[pos + 9] + 8
        elif stx == 0xFD:
            length = head[pos + 9] + 12 + (13 if pos + 10 < len(head) and head[pos + 10] & 1 else 0)
        else:
            return False
        pos += 8 + length
        seen += 1
    return seen >= 2 or (seen == 1 and pos >= len(head) - 10)


def reader_for(fmt: str):
    """The function ``(path, options) -> Log`` for a detected format."""
    import importlib

    module_name, func = READERS[fmt]
    try:
        module = importlib.import_module(f"insproc.readers.{module_name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"insproc.readers.{module_name}":
            raise LogFormatError(f"reading {fmt} logs is not supported yet") from None
        raise
    return getattr(module, func)


#: format name -> (module in insproc.readers, function name)
READERS = {
    "csv-folder": ("csv", "read_csv_folder"),
    "csv-imu-file": ("csv", "read_csv_folder"),
    "px4-ecl-csv": ("px4_ecl_csv", "read_px4_ecl_csv"),
    "dataflash": ("dataflash", "read_dataflash"),
    "tlog": ("tlog", "read_tlog"),
    "ulog": ("ulog", "read_ulog"),
    "mcap": ("mcap", "read_mcap"),
}
