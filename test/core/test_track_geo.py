"""GPX and KML centre lines: WGS84 -> local ENU, then the point-track spline."""

from __future__ import annotations

import math

import numpy as np
import pytest


def _enu_to_geodetic(east, north, lat0, lon0):
    """The inverse, for building test files: ENU (height 0 in the tangent plane) -> ECEF ->
    geodetic by Bowring's iteration."""
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2 - f)
    la, lo = math.radians(lat0), math.radians(lon0)
    n0 = a / math.sqrt(1 - e2 * math.sin(la) ** 2)
    x0, y0 = n0 * math.cos(la) * math.cos(lo), n0 * math.cos(la) * math.sin(lo)
    z0 = n0 * (1 - e2) * math.sin(la)
    east, north = np.asarray(east), np.asarray(north)
    x = x0 - math.sin(lo) * east - math.sin(la) * math.cos(lo) * north
    y = y0 + math.cos(lo) * east - math.sin(la) * math.sin(lo) * north
    z = z0 + math.cos(la) * north
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1 - e2))
    for _ in range(10):
        n = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1 - e2 * n / (n + h)))
    return np.degrees(lat), np.degrees(lon)


def _arc(radius=120.0, n=80):
    t = np.linspace(0.0, 2.0, n)
    return radius * np.sin(t), radius * (1 - np.cos(t))   # east, north: a left arc from heading east


def _gpx(path, lat, lon, tag="trkpt"):
    pts = "\n".join(f'<{tag} lat="{a:.10f}" lon="{b:.10f}"><ele>100</ele></{tag}>' for a, b in zip(lat, lon))
    inner = f"<trk><trkseg>{pts}</trkseg></trk>" if tag == "trkpt" else f"<rte>{pts}</rte>"
    path.write_text(f'<?xml version="1.0"?><gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1">{inner}</gpx>')


def test_enu_of_a_known_offset_is_metres_on_the_ellipsoid():
    from path_tracking_mpc.track_files import geodetic_to_enu

    # 1e-3 degree of latitude at 39.5 N is 111.0 m of meridian arc (WGS84: M = 6,359,...)
    e, n = geodetic_to_enu([39.501], [-122.0], 39.5, -122.0)
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    m = a * (1 - e2) / (1 - e2 * math.sin(math.radians(39.5005)) ** 2) ** 1.5
    assert n[0] == pytest.approx(m * math.radians(1e-3), rel=1e-6) and abs(e[0]) < 1e-3


@pytest.mark.parametrize("fmt", ["gpx_trk", "gpx_rte", "kml"])
def test_a_geographic_arc_becomes_the_same_track_as_its_xy_points(tmp_path, fmt):
    from path_tracking_mpc.track import Track
    from path_tracking_mpc.track_files import load_geo_points

    east, north = _arc()
    lat, lon = _enu_to_geodetic(east, north, 39.54, -122.33)
    if fmt == "kml":
        f = tmp_path / "line.kml"
        coords = " ".join(f"{b:.10f},{a:.10f},0" for a, b in zip(lat, lon))
        f.write_text('<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark>'
                     f"<LineString><coordinates>{coords}</coordinates></LineString></Placemark></Document></kml>")
    else:
        f = tmp_path / "line.gpx"
        _gpx(f, lat, lon, "trkpt" if fmt == "gpx_trk" else "rtept")
    pts = load_geo_points(f)
    assert np.max(np.hypot(pts[:, 0] - east, pts[:, 1] - north)) < 1e-3  # mm round trip
    track = Track.from_file(f)
    xy = tmp_path / "line.csv"
    xy.write_text("x_m,y_m\n" + "\n".join(f"{a!r},{b!r}" for a, b in zip(east.tolist(), north.tolist())))
    ref = Track.from_file(xy)  # the same points as an x-y CSV: the same spline, within the mm above
    assert track.length == pytest.approx(ref.length, abs=1e-2)
    s = np.linspace(0.0, ref.length, 60)
    assert np.max(np.abs(track.curvature(s) - ref.curvature(s))) < 1e-5
    assert np.max(np.hypot(*(track.position(s) - ref.position(s)).T)) < 5e-3
    assert track.length == pytest.approx(240.0, rel=2e-3)
    assert np.all(np.abs(track.curvature(s[5:-5]) - 1 / 120.0) < 0.1 / 120.0)  # a left arc, 120 m


def test_bad_geographic_files_are_refused_naming_the_point(tmp_path):
    from path_tracking_mpc.config import ConfigError
    from path_tracking_mpc.track_files import load_track_file

    f = tmp_path / "bad.gpx"
    _gpx(f, [39.5, 39.5001, 95.0, 39.5003], [-122.0] * 4)
    with pytest.raises(ConfigError, match="point 3: lat/lon .* out of range"):
        load_track_file(f)
    _gpx(f, [39.5, 39.5001], [-122.0] * 2)
    with pytest.raises(ConfigError, match="at least 4 points"):
        load_track_file(f)
    f.write_text("<gpx><trk>")
    with pytest.raises(ConfigError, match="not valid XML"):
        load_track_file(f)
    k = tmp_path / "bad.kml"
    k.write_text("<kml><Placemark><LineString><coordinates>-122,39.5 -122,x -122,39.6 -122,39.7"
                 "</coordinates></LineString></Placemark></kml>")
    with pytest.raises(ConfigError, match="point 2: lat/lon 'x'"):
        load_track_file(k)
