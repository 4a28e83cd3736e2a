"""Track files: clothoid tables (``segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m``,
see ``config/tracks/README.md``), x-y point CSVs (``x_m,y_m``, also the TUM racetrack-database's
``#``-commented header) and GPX/KML centre lines (WGS84 to local east/north). Each loader
names the file and line or point of the first problem (:class:`~path_tracking_mpc.config.ConfigError`);
a file is read only if it is a regular file under :data:`MAX_TRACK_FILE_BYTES` (``os.stat`` first:
never a FIFO or a device, :mod:`path_tracking_mpc.file_guard`) and holds at most
:data:`MAX_TRACK_ROWS` rows or points. :class:`~path_tracking_mpc.track.Track` builds from them.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .file_guard import read_bytes, read_text

TABLE_COLUMNS = ("segment", "length_m", "start_s_m", "kappa_start_per_m", "kappa_end_per_m")


CONTIGUITY_TOLERANCE = 1e-3  # m; start_s_m of a row vs start + length of the previous row


#: a track file larger than this is refused before it is read (a 5 km clothoid table is ~10 kB,
#: an x-y CSV at 0.1 m spacing ~2 MB)
MAX_TRACK_FILE_BYTES = 16 * 1024 * 1024


#: a track file with more rows (table segments, x-y points, GPX/KML points) is refused before they
#: are parsed: a point track is fitted on 40 samples per point (8 float64 arrays of them, ~2.6 kB a
#: point: 50 000 points ~130 MB), and 50 000 points are a 50 km line at 1 m
MAX_TRACK_ROWS = 50_000


#: 1/m; a clothoid table row curving tighter than this (a 0.1 m radius) is refused as it is read:
#: no road bends so (what the car cannot turn is refused later, naming its limit), and the
#: integration's quadrature pieces grow with it (1e6 1/m took minutes)
MAX_TABLE_CURVATURE = 10.0


def _check_rows(path: Path, n: int, what: str) -> None:
    if n > MAX_TRACK_ROWS:
        raise ConfigError(f"{what} {path}: {n} rows, more than the {MAX_TRACK_ROWS} a {what} may have")


def _numeric_rows(path: Path, columns: tuple[str, ...], what: str) -> list[tuple[int, list[float]]]:
    """``(line number, values of columns)`` of every data row of a CSV file with a header naming
    ``columns`` (more columns allowed; blank and ``#`` lines skipped). Raises :class:`ConfigError`
    naming the file and line for a missing column, a wrong field count, a non-numeric or a
    non-finite value."""
    text = read_text(path, what, MAX_TRACK_FILE_BYTES)
    if text.count("\n") > 2 * MAX_TRACK_ROWS:  # before the lines are split (blank and # lines allowed)
        raise ConfigError(f"{what} {path}: {text.count(chr(10))} lines, more than the {MAX_TRACK_ROWS} "
                          f"rows a {what} may have")
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    lines = _with_commented_header(lines, columns)
    if not lines:
        raise ConfigError(f"{path}: empty {what} (no header)")
    _check_rows(path, len(lines) - 1, what)
    header_line, header_text = lines[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    missing = [c for c in columns if c not in header]
    if missing:
        raise ConfigError(f"{path} line {header_line}: missing column(s) {', '.join(missing)} "
                          f"(expected {','.join(columns)})")
    col = [header.index(c) for c in columns]
    rows = []
    for lineno, ln in lines[1:]:
        fields = next(csv.reader([ln]))
        if len(fields) != len(header):
            raise ConfigError(f"{path} line {lineno}: expected {len(header)} fields, got {len(fields)}")
        vals = []
        for name, c in zip(columns, col):
            try:
                v = float(fields[c])
            except ValueError:
                raise ConfigError(f"{path} line {lineno}: column '{name}' is not a number: "
                                  f"{fields[c].strip()!r}") from None
            if not math.isfinite(v):
                raise ConfigError(f"{path} line {lineno}: column '{name}' must be finite, got {v!r}")
            vals.append(v)
        rows.append((lineno, vals))
    return rows


def _with_commented_header(lines: list[tuple[int, str]], columns: tuple[str, ...]) -> list[tuple[int, str]]:
    """The non-comment lines of a CSV, its header first. A comment line before the first data line
    that names every one of ``columns`` is the header with its ``#`` taken off: the TUM
    racetrack-database writes ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (TUMFTM/racetrack-database),
    and so do tools that follow it. Other ``#`` lines are comments, skipped."""
    out: list[tuple[int, str]] = []
    for n, ln in lines:
        if not ln.lstrip().startswith("#"):
            out.append((n, ln))
        elif not out and _names_columns(ln, columns):
            out.append((n, ln.lstrip().lstrip("#")))
    return out


def _names_columns(line: str, columns: tuple[str, ...]) -> bool:
    """Whether a CSV line, with any leading ``#`` taken off, names every one of ``columns``."""
    cells = [c.strip() for c in line.lstrip().lstrip("#").split(",")]
    return all(c in cells for c in columns)


def load_clothoid_table(path: str | Path) -> np.ndarray:
    """Read a clothoid segment table; returns an ``(n, 5)`` float64 array in :data:`TABLE_COLUMNS`
    order. Raises :class:`ConfigError` naming the file and line for a missing column, a
    non-numeric or non-finite value, a non-positive length, a ``start_s_m`` that does not continue
    the previous row (tolerance :data:`CONTIGUITY_TOLERANCE`), a curvature beyond
    :data:`MAX_TABLE_CURVATURE` or an empty table. Blank lines and
    lines starting with ``#`` are skipped."""
    path = Path(path)
    rows: list[list[float]] = []
    prev_end = None
    for lineno, vals in _numeric_rows(path, TABLE_COLUMNS, "clothoid table"):
        if vals[1] <= 0.0:
            raise ConfigError(f"{path} line {lineno}: length_m must be positive, got {vals[1]!r}")
        for name, k in zip(TABLE_COLUMNS[3:], vals[3:]):
            if abs(k) > MAX_TABLE_CURVATURE:
                raise ConfigError(f"{path} line {lineno}: {name} {k!r} is beyond +-{MAX_TABLE_CURVATURE} 1/m "
                                  f"(a {1 / MAX_TABLE_CURVATURE:g} m radius)")
        if prev_end is not None and abs(vals[2] - prev_end) > CONTIGUITY_TOLERANCE:
            raise ConfigError(f"{path} line {lineno}: start_s_m {vals[2]!r} does not continue the "
                              f"previous segment, which ends at {prev_end!r} (tolerance "
                              f"{CONTIGUITY_TOLERANCE} m)")
        prev_end = vals[2] + vals[1]
        rows.append(vals)
    if not rows:
        raise ConfigError(f"{path}: empty clothoid table (header only)")
    return np.array(rows, dtype=np.float64)


XY_COLUMNS = ("x_m", "y_m")


#: file name suffixes of geographic centre lines (:func:`load_geo_points`)
GEO_SUFFIXES = (".gpx", ".kml")


#: WGS84 ellipsoid: semi-major axis (m) and flattening
WGS84_A = 6378137.0


WGS84_F = 1.0 / 298.257223563


def track_file_format(path: str | Path) -> str:
    """``'geo'`` for a GPX or KML centre line (by suffix), ``'points'`` for an x-y CSV (header
    with ``x_m,y_m``, also as a ``#`` comment before the data, as the TUM racetrack-database
    writes it), else ``'clothoid'``."""
    if Path(path).suffix.lower() in GEO_SUFFIXES:
        return "geo"
    for ln in read_text(path, "track file", MAX_TRACK_FILE_BYTES).splitlines():
        if not ln.strip():
            continue
        if _names_columns(ln, XY_COLUMNS):
            return "points"   # a header, also a commented one (TUM racetrack-database)
        if not ln.lstrip().startswith("#"):
            return "clothoid"
    return "clothoid"


def load_track_file(path: str | Path) -> None:
    """Check a track file of any format (clothoid table, x-y points, GPX/KML), naming the line or
    point of the first problem (:class:`ConfigError`)."""
    fmt = track_file_format(path)
    if fmt == "points":
        load_xy_points(path)
    elif fmt == "geo":
        load_geo_points(path)
    else:
        load_clothoid_table(path)


def geodetic_to_enu(lat_deg, lon_deg, lat0_deg: float, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) of WGS84 points in the local tangent plane at (lat0, lon0), height 0:
    geodetic -> ECEF -> ENU, exact (no flat-earth approximation; pyproj gives the same within
    rounding). Heights are ignored: a road's centre line is drawn in the plane."""
    e2 = WGS84_F * (2.0 - WGS84_F)

    def ecef(lat, lon):
        lat, lon = np.radians(lat), np.radians(lon)
        n = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
        return n * np.cos(lat) * np.cos(lon), n * np.cos(lat) * np.sin(lon), n * (1.0 - e2) * np.sin(lat)

    x, y, z = ecef(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
    x0, y0, z0 = ecef(np.array(lat0_deg, dtype=float), np.array(lon0_deg, dtype=float))
    la, lo = math.radians(lat0_deg), math.radians(lon0_deg)
    dx, dy, dz = x - x0, y - y0, z - z0
    east = -math.sin(lo) * dx + math.cos(lo) * dy
    north = -math.sin(la) * math.cos(lo) * dx - math.sin(la) * math.sin(lo) * dy + math.cos(la) * dz
    return east, north


def load_geo_points(path: str | Path) -> np.ndarray:
    """A GPX (``trkpt`` or ``rtept`` lat/lon) or KML (``LineString`` ``coordinates`` lon,lat[,alt])
    centre line as ``(n, 2)`` local east/north metres about its first point
    (:func:`geodetic_to_enu`). Consecutive repeats (< 1 mm apart, common in GPS logs) are
    dropped. Raises :class:`ConfigError` naming the point for a missing, non-numeric or
    out-of-range coordinate, and for fewer than 4 points."""
    import xml.etree.ElementTree as ET  # on use: only GPX/KML tracks need the XML parser

    path = Path(path)
    data = read_bytes(path, "track file", MAX_TRACK_FILE_BYTES)
    if data.count(b"<") > 8 * MAX_TRACK_ROWS:  # before the tree is built (a point has a few elements)
        raise ConfigError(f"track file {path}: {data.count(b'<')} XML tags, more than the "
                          f"{8 * MAX_TRACK_ROWS} of {MAX_TRACK_ROWS} points")
    try:
        # expat refuses entity expansion bombs itself (billion laughs, Python >= 3.7.1 with
        # expat >= 2.4)
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ConfigError(f"{path}: not valid XML ({exc})") from exc

    def local(tag: str) -> str:
        return tag.rsplit("}", 1)[-1]

    raw: list[tuple[str, str]] = []  # (lat, lon) text
    if path.suffix.lower() == ".gpx":
        pts = [e for e in root.iter() if local(e.tag) == "trkpt"] or \
              [e for e in root.iter() if local(e.tag) == "rtept"]
        raw = [(e.get("lat", ""), e.get("lon", "")) for e in pts]
    else:
        lines = [e for e in root.iter() if local(e.tag) == "LineString"]
        if lines:
            coords = next((c for c in lines[0].iter() if local(c.tag) == "coordinates"), None)
            for item in (coords.text or "").split() if coords is not None else []:
                parts = item.split(",")
                raw.append((parts[1] if len(parts) > 1 else "", parts[0]))
    _check_rows(path, len(raw), "track file")
    lat, lon = [], []
    for i, (a, b) in enumerate(raw, start=1):
        try:
            la, lo = float(a), float(b)
        except ValueError:
            raise ConfigError(f"{path}: point {i}: lat/lon {a!r}, {b!r} are not numbers") from None
        if not (math.isfinite(la) and math.isfinite(lo) and -90.0 <= la <= 90.0 and -180.0 <= lo <= 180.0):
            raise ConfigError(f"{path}: point {i}: lat/lon ({la}, {lo}) out of range")
        lat.append(la)
        lon.append(lo)
    if len(lat) < 4:
        raise ConfigError(f"{path}: a {path.suffix[1:].upper()} centre line needs at least 4 points "
                          f"(trkpt/rtept or a LineString), got {len(lat)}")
    east, north = geodetic_to_enu(lat, lon, lat[0], lon[0])
    pts = np.column_stack([east, north])
    keep = np.concatenate(([True], np.hypot(*np.diff(pts, axis=0).T) >= 1e-3))
    pts = pts[keep]
    if len(pts) < 4:
        raise ConfigError(f"{path}: fewer than 4 distinct points")
    return pts


def load_xy_points(path: str | Path) -> np.ndarray:
    """Read an x-y centre line CSV (header ``x_m,y_m``, more columns allowed): ``(n, 2)`` float64.
    Raises :class:`ConfigError` naming the file and line for a non-numeric or non-finite value, a
    point repeating the previous one, or fewer than 4 points."""
    path = Path(path)
    pts: list[tuple[float, float]] = []
    for lineno, (x, y) in _numeric_rows(path, XY_COLUMNS, "track file"):
        if pts and math.hypot(x - pts[-1][0], y - pts[-1][1]) < 1e-6:
            raise ConfigError(f"{path} line {lineno}: point ({x}, {y}) repeats the previous one")
        pts.append((x, y))
    if len(pts) < 4:
        raise ConfigError(f"{path}: a point track needs at least 4 points, got {len(pts)}")
    return np.array(pts, dtype=np.float64)
