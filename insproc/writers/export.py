"""Track and table exports of a solution: KML, GPX, GeoJSON (for maps) and Parquet (for pandas,
Arrow and DuckDB users).

* ``track.kml``: KML 2.2, one Placemark per solution (smoothed, then forward, hidden) with a
  LineString of longitude, latitude, height and, when the log knows UTC, its TimeSpan;
* ``track.gpx``: GPX 1.1, one track of the best solution, a ``<time>`` (UTC) per point when
  the log knows UTC;
* ``track.geojson``: RFC 7946 FeatureCollection, a LineString Feature per solution
  (coordinates longitude, latitude, height), times in its properties;
* ``solution.parquet`` (and ``solution_forward.parquet`` when smoothed exists): the
  solution.csv columns, ``utc`` as a UTC timestamp column when the log knows UTC.

Heights are the solution's (ellipsoidal, unless the reader said the log's GNSS heights are
MSL); KML ``absolute`` and GPX ``ele`` mean above mean sea level, so a map may draw the track
some tens of metres (the local geoid undulation) above or below the ground.

The XML and JSON are plain templates filled by the compiled number formatter of
:mod:`.textfmt` (no per-point Python); Parquet is written by pyarrow (through pandas).
"""

from __future__ import annotations

import json
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from .. import __version__
from ..errors import InsprocError
from ..fileio import atomic_file
from ..solution import NavSolution
from .timebase import TimeBase

# the table and number-formatting modules (pandas, numba) are imported where used: `solve`
# checks --export with parse_formats before reading the log, while insproc.preload loads them

FORMATS = ("kml", "gpx", "geojson", "parquet")
#: decimals: 1e-9 deg is 0.1 mm; heights to the millimetre
_LATLON_DECIMALS, _HEIGHT_DECIMALS = 9, 3


def parse_formats(text: str | list | tuple | None) -> list[str]:
    """``"kml,gpx"`` (or a list) -> the formats, checked; an InsprocError names a bad one."""
    if not text:
        return []
    items = text.split(",") if isinstance(text, str) else list(text)
    out = []
    for item in (i.strip().lower() for i in items):
        if item not in FORMATS:
            raise InsprocError(f"export format '{item}': choose from {', '.join(FORMATS)} "
                               "(comma-separated, e.g. kml,gpx)")
        if item not in out:
            out.append(item)
    if "parquet" in out:  # before a long solve, not after it
        from ..extras import require

        require("pyarrow", "parquet export")
    return out


def solution_frame(sol: NavSolution, timebase: TimeBase | None = None):
    """A solution as a DataFrame in the solution.csv layout, with ``gps_time_s`` and ``utc``
    (pandas Timestamps, UTC) when ``timebase`` knows UTC."""
    import pandas as pd

    from .csv import solution_table, time_columns

    df = solution_table(sol)
    numeric, _ = time_columns(df["time_s"].to_numpy(float), timebase)
    for name, values in numeric.items():
        df[name] = values
    if numeric:
        df["utc"] = pd.to_datetime(timebase.unix_ns(df["time_s"].to_numpy(float)), utc=True)
    return df


def _finite(sol: NavSolution) -> np.ndarray:
    return np.all(np.isfinite(sol.lla), axis=1)


def _lon_lat_h(sol: NavSolution) -> tuple[np.ndarray, np.ndarray]:
    ok = _finite(sol)
    return np.column_stack([np.degrees(sol.lla[ok, 1]), np.degrees(sol.lla[ok, 0]),
                            sol.lla[ok, 2]]), sol.time_s[ok]


def _fill(values: np.ndarray, literals: list[bytes], decimals: list[int]) -> bytes:
    if not len(values):
        return b""
    from .textfmt import FIXED, render

    data, _ = render(values, literals, [FIXED] * values.shape[1], decimals)
    return data.tobytes()


def _iso(timebase: TimeBase, t: np.ndarray) -> np.ndarray:
    """ISO 8601 UTC to the millisecond (plenty for a track point)."""
    return timebase.utc_iso(t, unit="ms")


def kml_text(sols: list[NavSolution], timebase: TimeBase, name: str) -> bytes:
    parts = [b'<?xml version="1.0" encoding="UTF-8"?>\n'
             b'<kml xmlns="http://www.opengis.net/kml/2.2">\n<Document>\n',
             f"<name>{escape(name)}</name>\n".encode(),
             b'<Style id="smoothed"><LineStyle><color>ff0000ff</color><width>3</width>'
             b'</LineStyle></Style>\n'
             b'<Style id="forward"><LineStyle><color>ffff7f00</color><width>2</width>'
             b'</LineStyle></Style>\n']
    for k, sol in enumerate(sols):
        coords, t = _lon_lat_h(sol)
        span = ""
        if timebase.has_utc and len(t):
            begin, end = _iso(timebase, t[[0, -1]])
            span = f"<TimeSpan><begin>{begin}</begin><end>{end}</end></TimeSpan>"
        parts.append(f"<Placemark><name>{escape(name)} ({sol.label})</name>"
                     f"<visibility>{1 if k == 0 else 0}</visibility>{span}"
                     f"<styleUrl>#{'smoothed' if sol.label == 'smoothed' else 'forward'}"
                     "</styleUrl>\n<LineString><tessellate>1</tessellate>"
                     "<altitudeMode>absolute</altitudeMode><coordinates>\n".encode())
        parts.append(_fill(coords, [b"", b",", b",", b"\n"],
                           [_LATLON_DECIMALS, _LATLON_DECIMALS, _HEIGHT_DECIMALS]))
        parts.append(b"</coordinates></LineString></Placemark>\n")
    parts.append(b"</Document>\n</kml>\n")
    return b"".join(parts)


def gpx_text(sol: NavSolution, timebase: TimeBase, name: str) -> bytes:
    coords, t = _lon_lat_h(sol)
    latlon_ele = coords[:, [1, 0, 2]]
    head = [b'<?xml version="1.0" encoding="UTF-8"?>\n',
            f'<gpx version="1.1" creator={quoteattr("insproc " + __version__)} '
            'xmlns="http://www.topografix.com/GPX/1/1">\n'.encode(),
            f"<metadata><name>{escape(name)}</name>".encode()]
    if timebase.has_utc and len(t):
        head.append(f"<time>{_iso(timebase, t[:1])[0]}</time>".encode())
    head.append(f"</metadata>\n<trk><name>{escape(name)} ({sol.label})</name><trkseg>\n"
                .encode())
    rows = b""
    if len(t):
        from .csv_log import append_text_column
        from .textfmt import FIXED, render

        rows_arr, _ = render(latlon_ele, [b'<trkpt lat="', b'" lon="', b'"><ele>', b"</ele>\n"],
                             [FIXED] * 3, [_LATLON_DECIMALS, _LATLON_DECIMALS, _HEIGHT_DECIMALS])
        tail = (np.char.add(np.char.add("<time>", _iso(timebase, t)), "</time></trkpt>")
                if timebase.has_utc else np.full(len(t), "</trkpt>"))
        rows = append_text_column(rows_arr, tail, sep="").tobytes()
    return b"".join(head) + rows + b"</trkseg></trk>\n</gpx>\n"


def geojson_text(sols: list[NavSolution], timebase: TimeBase, name: str) -> bytes:
    features = []
    for sol in sols:
        coords, t = _lon_lat_h(sol)
        props = {"name": f"{name} ({sol.label})", "solution": sol.label,
                 "height": "m, as solution.csv alt_m",
                 "start_time_s": float(t[0]) if len(t) else None,
                 "end_time_s": float(t[-1]) if len(t) else None}
        if timebase.has_utc and len(t):
            props["start_utc"], props["end_utc"] = (str(x) for x in _iso(timebase, t[[0, -1]]))
        text = _fill(coords, [b"[", b",", b",", b"],"],
                     [_LATLON_DECIMALS, _LATLON_DECIMALS, _HEIGHT_DECIMALS]).rstrip(b",")
        head = json.dumps({"type": "Feature", "properties": props,
                           "geometry": {"type": "LineString", "coordinates": "@"}})
        before, after = head.split('"@"')
        features.append(before.encode() + b"[" + text + b"]" + after.encode())
    return (b'{"type": "FeatureCollection", "features": [\n' + b",\n".join(features)
            + b"\n]}\n")


def write_exports(sols: list[NavSolution], timebase: TimeBase, folder: str | Path,
                  formats, name: str) -> list[Path]:
    """Write the exports ``formats`` of ``sols`` (best first) into ``folder``; their paths.

    Each file is written to a temporary name and renamed, so a failed export leaves nothing
    half-written.
    """
    folder = Path(folder)
    formats = parse_formats(formats)
    written = []
    for fmt in formats:
        if fmt == "parquet":
            for sol in sols:
                stem = "solution" if sol is sols[0] else f"solution_{sol.label}"
                path = folder / f"{stem}.parquet"
                frame = solution_frame(sol, timebase)
                with atomic_file(path) as tmp:
                    frame.to_parquet(tmp, engine="pyarrow", index=False)
                written.append(path)
            continue
        path = folder / f"track.{fmt}"
        text = {"kml": lambda: kml_text(sols, timebase, name),
                "gpx": lambda: gpx_text(sols[0], timebase, name),
                "geojson": lambda: geojson_text(sols, timebase, name)}[fmt]()
        with atomic_file(path) as tmp:
            tmp.write_bytes(text)
        written.append(path)
    return written


def export_run(run_dir: str | Path, formats) -> list[Path]:
    """``insproc export RUN``: the exports of a solve output folder, written into it."""
    from .run import load_run, load_summary

    formats = parse_formats(formats)
    if not formats:
        raise InsprocError(f"give --format, one or more of {', '.join(FORMATS)}")
    summary = load_summary(run_dir)
    result = load_run(run_dir)
    sols = [s for s in (result.smoothed, result.forward) if s is not None]
    source = (summary.get("input") or {}).get("path") or str(run_dir)
    return write_exports(sols, TimeBase.from_dict(summary.get("time")), run_dir, formats,
                         Path(source).name)
