"""Track: clothoid-table integration, exact projection, transport round trip, bad tables."""

import math
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.special import fresnel

from path_tracking_mpc.config import ConfigError
from path_tracking_mpc.track import Projection, Track
from path_tracking_mpc.track_files import load_clothoid_table

TRACKS = Path(__file__).resolve().parents[2] / "config" / "tracks"
THUNDERHILL = TRACKS / "thunderhill_race_clothoids.csv"
CIRCLE = TRACKS / "circle_kappa_0p02.csv"
STRAIGHT = TRACKS / "straight.csv"
HEADER = "segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
R = 50.0  # radius of the shipped circle (kappa 0.02)


def write_table(tmp_path, rows, name="t.csv", header=HEADER):
    p = tmp_path / name
    p.write_text(header + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    return p


@pytest.fixture(scope="module")
def road():
    return Track.from_clothoid_table(THUNDERHILL, window=(1990.0, 3490.0), sample_spacing=0.5)


@pytest.fixture(scope="module")
def circle():
    return Track.from_clothoid_table(CIRCLE)


# --- integration -------------------------------------------------------------------------------


def test_constant_curvature_is_a_circle(circle):
    smp = circle.to_samples()
    assert circle.length == 1200.0
    # CCW circle from the origin heading +x: centre (0, R)
    assert np.max(np.abs(np.hypot(smp["x"], smp["y"] - R) - R)) < 1e-9
    np.testing.assert_allclose(smp["heading"], smp["s"] / R, rtol=0, atol=1e-12)
    assert np.all(smp["curvature"] == 0.02)
    assert np.max(np.diff(smp["s"])) <= 0.5 + 1e-12
    # between samples too, and against the closed form x = R sin(s/R), y = R (1 - cos(s/R))
    s = np.linspace(0.0, 1200.0, 7777)
    p = circle.position(s)
    np.testing.assert_allclose(p[:, 0], R * np.sin(s / R), rtol=0, atol=1e-9)
    np.testing.assert_allclose(p[:, 1], R * (1.0 - np.cos(s / R)), rtol=0, atol=1e-9)


def test_straight_is_a_line():
    t = Track.from_clothoid_table(STRAIGHT, initial_heading=0.3, origin=(5.0, -2.0))
    s = np.linspace(0.0, 2000.0, 1001)
    p = t.position(s)
    np.testing.assert_allclose(p[:, 0], 5.0 + s * math.cos(0.3), rtol=0, atol=1e-9)
    np.testing.assert_allclose(p[:, 1], -2.0 + s * math.sin(0.3), rtol=0, atol=1e-9)
    assert np.all(t.heading(s) == 0.3)
    assert np.all(t.curvature(s) == 0.0)


def test_single_clothoid_matches_fresnel_integrals(tmp_path):
    length, k1 = 300.0, 0.04  # kappa = a s with a = k1 / L; heading a s^2 / 2
    t = Track.from_clothoid_table(write_table(tmp_path, [(0, length, 0.0, 0.0, k1)]),
                                  sample_spacing=0.7)
    a = k1 / length
    scale = math.sqrt(math.pi / a)
    s = np.concatenate((t.s_samples, np.linspace(0.0, length, 3001) + 0.123)).clip(0, length)
    fs, fc = fresnel(s / scale)
    p = t.position(s)
    np.testing.assert_allclose(p[:, 0], scale * fc, rtol=0, atol=1e-9)
    np.testing.assert_allclose(p[:, 1], scale * fs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t.heading(s), 0.5 * a * s**2, rtol=0, atol=1e-13)
    np.testing.assert_allclose(t.curvature(s), a * s, rtol=0, atol=1e-15)


def test_clothoid_in_the_middle_of_a_window_matches_fresnel(tmp_path):
    # straight 100, clothoid 0 -> 0.03 over 150 m; window from 50: heading 0, origin (0, 0)
    rows = [(0, 100.0, 0.0, 0.0, 0.0), (1, 150.0, 100.0, 0.0, 0.03)]
    t = Track.from_clothoid_table(write_table(tmp_path, rows), window=(50.0, -1.0))
    assert t.length == pytest.approx(200.0, abs=1e-12)
    assert 50.0 in set(t.s_samples.tolist())  # the segment boundary is a sample
    a = 0.03 / 150.0
    scale = math.sqrt(math.pi / a)
    u = np.linspace(0.0, 150.0, 501)
    fs, fc = fresnel(u / scale)
    p = t.position(50.0 + u)
    np.testing.assert_allclose(p[:, 0], 50.0 + scale * fc, rtol=0, atol=1e-9)
    np.testing.assert_allclose(p[:, 1], scale * fs, rtol=0, atol=1e-9)


def test_curvature_jump_keeps_the_heading_exact(tmp_path):
    rows = [(0, 100.0, 0.0, 0.0, 0.0), (1, 100.0, 100.0, 0.01, 0.01)]
    t = Track.from_clothoid_table(write_table(tmp_path, rows))
    assert t.heading(200.0) == pytest.approx(1.0, abs=1e-14)
    assert t.curvature(99.0) == 0.0 and t.curvature(101.0) == 0.01
    # arc of radius 100 starting at (100, 0): end at (100 + 100 sin 1, 100 (1 - cos 1))
    np.testing.assert_allclose(t.position(200.0), [100 + 100 * math.sin(1.0), 100 * (1 - math.cos(1.0))],
                               rtol=0, atol=1e-9)


def test_thunderhill_window(road):
    assert road.length == pytest.approx(1500.0, abs=1e-9)
    k = road.to_samples()["curvature"]
    # README: -0.0134 .. 0.0256; the window ends 19.4 m into the clothoid 0 -> -0.019928 of
    # segment 68 (start 3470.624896, 28.506408 m): -0.019928 * 19.3751 / 28.506408 = -0.013545
    assert k.min() == pytest.approx(-0.019928 * (3490.0 - 3470.624896) / 28.506408, abs=1e-12)
    assert k.max() == pytest.approx(0.025581, abs=1e-12)
    assert np.max(np.diff(road.s_samples)) <= 0.5 + 1e-9
    # segment 56 starts at 2802.796712 (0 -> 0.025581): a sample exactly at its boundary
    boundary = 2802.796712 - 1990.0
    i = int(np.argmin(np.abs(road.s_samples - boundary)))
    assert abs(road.s_samples[i] - boundary) < 1e-9 and road.to_samples()["curvature"][i] == 0.0


def test_full_thunderhill_lap_closes():
    t = Track.from_clothoid_table(THUNDERHILL, initial_heading=-0.283556)
    assert t.length == pytest.approx(4543.06, abs=0.01)
    assert t.heading(t.length) - t.heading(0.0) == pytest.approx(2 * math.pi, abs=1e-3)
    assert np.hypot(*(t.position(t.length) - t.position(0.0))) < 0.5


def test_curvature_linear_between_samples_and_clamped(road):
    smp = road.to_samples()
    mid = 0.5 * (smp["s"][:-1] + smp["s"][1:])
    np.testing.assert_allclose(road.curvature(mid), 0.5 * (smp["curvature"][:-1] + smp["curvature"][1:]),
                               rtol=0, atol=1e-15)
    assert road.curvature(-10.0) == smp["curvature"][0]
    assert road.curvature(road.length + 30.0) == smp["curvature"][-1]
    np.testing.assert_array_equal(road.curvature(np.array([-5.0, 1e4])), smp["curvature"][[0, -1]])


def test_curvature_and_slope_is_the_curvature_and_its_derivative(road):
    """The classifier's preview: kappa bit for bit as curvature() gives it, dkappa/ds the slope of
    the sample interval (a central difference inside it), 0 beyond the ends."""
    smp = road.to_samples()
    s = np.random.default_rng(4).uniform(-20.0, road.length + 20.0, 300)
    for si in s:
        kappa, slope = road.curvature_and_slope(float(si))
        assert kappa == road.curvature(float(si))
        j = int(np.searchsorted(smp["s"], si, side="right")) - 1
        if 0 <= j < len(smp["s"]) - 1:
            ds = smp["s"][j + 1] - smp["s"][j]
            expected = (smp["curvature"][j + 1] - smp["curvature"][j]) / ds
            assert slope == pytest.approx(expected, rel=1e-9, abs=1e-15)
        else:
            assert slope == 0.0
    assert road.curvature_and_slope(smp["s"][5]) == (smp["curvature"][5], pytest.approx(
        (smp["curvature"][6] - smp["curvature"][5]) / (smp["s"][6] - smp["s"][5]), rel=1e-9, abs=1e-15))


def test_scalar_and_array_queries_agree(road):
    s = np.random.default_rng(3).uniform(-20.0, road.length + 20.0, 300)
    p = road.position(s)
    for i, si in enumerate(s):
        assert tuple(road.position(float(si))) == tuple(p[i])
        assert road.heading(float(si)) == road.heading(s)[i]
        assert road.curvature(float(si)) == road.curvature(s)[i]


def test_extension_beyond_the_ends(circle):
    line = Track.from_clothoid_table(STRAIGHT)
    np.testing.assert_allclose(line.position(2010.0), [2010.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(line.position(-7.0), [-7.0, 0.0], atol=1e-12)
    # the circle continues as the same circle
    for s in (-40.0, 1200.0 + 33.0):
        np.testing.assert_allclose(circle.position(s), [R * math.sin(s / R), R * (1 - math.cos(s / R))],
                                   atol=1e-9)
        assert circle.heading(s) == pytest.approx(s / R, abs=1e-12)
    pr = line.project(2005.0, 1.5)
    assert pr.s == pytest.approx(2005.0, abs=1e-12) and pr.lateral_error == pytest.approx(1.5, abs=1e-12)
    pr = line.project(-3.0, -2.0)
    assert pr.s == pytest.approx(-3.0, abs=1e-12) and pr.lateral_error == pytest.approx(-2.0, abs=1e-12)
    x, y = (R - 0.7) * math.sin(1250 / R), R - (R - 0.7) * math.cos(1250 / R)
    pr = circle.project(x, y, s_hint=1200.0)
    assert pr.s == pytest.approx(1250.0, abs=1e-9) and pr.lateral_error == pytest.approx(0.7, abs=1e-9)


# --- projection --------------------------------------------------------------------------------


def circle_point(theta, radius):
    """Point at angle theta (arc s = R theta) and distance radius from the circle centre."""
    return radius * math.sin(theta), R - radius * math.cos(theta)


def test_projection_outside_the_circle_is_right(circle):
    # 7.3 rad = 365 m on the first lap; a point 2 m outside a CCW circle is RIGHT: e = -2
    theta = 7.3 - 2 * math.pi
    x, y = circle_point(theta, R + 2.0)
    pr = circle.project(x, y, s_hint=370.0)
    assert isinstance(pr, Projection)
    assert pr.s == pytest.approx(R * 7.3, abs=1e-9)
    assert pr.lateral_error == pytest.approx(-2.0, abs=1e-9)
    assert pr.curvature == 0.02
    assert pr.heading == pytest.approx(7.3, abs=1e-12)
    assert (pr.x, pr.y) == pytest.approx(circle_point(theta, R), abs=1e-9)
    # heading error (10): a vehicle yawed 0.1 rad left of the path tangent
    assert circle.heading_error(7.3 - 2 * math.pi + 0.1, pr.s) == pytest.approx(0.1, abs=1e-12)
    assert circle.heading_error(7.3 - 4 * math.pi - 0.2, pr.s) == pytest.approx(-0.2, abs=1e-12)
    # inside: left, e = +1.5
    pr = circle.project(*circle_point(theta, R - 1.5), s_hint=370.0)
    assert pr.lateral_error == pytest.approx(1.5, abs=1e-9)


def test_projection_between_samples_is_exact(circle):
    rng = np.random.default_rng(7)
    for _ in range(300):
        s_true = rng.uniform(1.0, 1199.0)
        d = rng.uniform(-5.0, 5.0)
        x, y = circle_point(s_true / R, R - d)
        pr = circle.project(x, y, s_hint=s_true + rng.uniform(-20.0, 20.0))
        assert pr.s == pytest.approx(s_true, abs=1e-9)
        assert pr.lateral_error == pytest.approx(d, abs=1e-9)
        assert (pr.x, pr.y) == pytest.approx(circle_point(s_true / R, R), abs=1e-9)


def test_projection_on_the_racing_road(road):
    rng = np.random.default_rng(11)
    s_true = rng.uniform(0.0, road.length, 400)
    d = rng.uniform(-4.0, 4.0, 400)
    h = road.heading(s_true)
    p = road.position(s_true)
    px, py = p[:, 0] - d * np.sin(h), p[:, 1] + d * np.cos(h)
    for i in range(400):
        pr = road.project(px[i], py[i], s_hint=s_true[i] + 3.0)
        assert pr.s == pytest.approx(s_true[i], abs=1e-9)
        assert pr.lateral_error == pytest.approx(d[i], abs=1e-9)
        no_hint = road.project(px[i], py[i])
        assert no_hint.s == pytest.approx(s_true[i], abs=1e-9)


def test_hint_selects_the_lap_where_the_track_meets_itself(circle):
    # the 1200 m circle runs 3.8 times over itself; the hint picks the lap
    x, y = circle_point(0.5, R + 1.0)
    for lap in range(3):
        s = 2 * math.pi * R * lap + 0.5 * R
        pr = circle.project(x, y, s_hint=s + 10.0, search_radius=50.0)
        assert pr.s == pytest.approx(s, abs=1e-9)


def test_projection_is_deterministic(road):
    a = road.project(100.3, 20.1, s_hint=110.0)
    b = road.project(100.3, 20.1, s_hint=95.0)
    assert a == b


def test_project_fast_enough(road):
    rng = np.random.default_rng(5)
    s = rng.uniform(0.0, road.length, 500)
    p = road.position(s)
    t0 = time.perf_counter()
    for i in range(500):
        road.project(p[i, 0] + 0.3, p[i, 1] - 0.2, s_hint=s[i])
    per_call = (time.perf_counter() - t0) / 500
    assert per_call < 200e-6  # target 50 us; loose bound against noisy CI machines


# --- transport ---------------------------------------------------------------------------------


def test_from_samples_round_trip_is_bit_identical(road):
    copies = [Track.from_samples(**road.to_samples()), Track.from_array(road.to_array()),
              Track.from_array(road.to_array().ravel())]
    rng = np.random.default_rng(2)
    s = rng.uniform(-30.0, road.length + 30.0, 500)
    pts = road.position(rng.uniform(0.0, road.length, 200)) + rng.normal(0.0, 2.0, (200, 2))
    for t in copies:
        for k, v in t.to_samples().items():
            np.testing.assert_array_equal(v, road.to_samples()[k])
        np.testing.assert_array_equal(t.position(s), road.position(s))
        np.testing.assert_array_equal(t.curvature(s), road.curvature(s))
        np.testing.assert_array_equal(t.heading(s), road.heading(s))
        for x, y in pts:
            assert t.project(x, y) == road.project(x, y)
            assert t.project(x, y, s_hint=700.0, search_radius=1e4) == road.project(x, y, 700.0, 1e4)


def test_track_is_immutable(road):
    with pytest.raises(AttributeError):
        road.foo = 1
    with pytest.raises(ValueError):
        road.s_samples[0] = 1.0
    smp = road.to_samples()
    smp["x"][0] = 1e6  # a copy
    assert road.position(0.0)[0] != 1e6


def test_bad_samples_are_rejected():
    with pytest.raises(ValueError, match="start at 0"):
        Track.from_samples([0.0, 1.0, 1.0], [0, 1, 2], [0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="equal lengths"):
        Track.from_samples([0.0, 1.0], [0, 1, 2], [0, 0], [0, 0], [0, 0])


# --- tables ------------------------------------------------------------------------------------


def test_shipped_tables_load():
    t = load_clothoid_table(THUNDERHILL)
    assert t.shape == (82, 5)
    assert t[-1, 2] + t[-1, 1] == pytest.approx(4543.06, abs=0.01)
    assert load_clothoid_table(CIRCLE).tolist() == [[0, 1200.0, 0, 0.02, 0.02]]


@pytest.mark.parametrize("header, rows, pattern", [
    ("segment,length_m,start_s_m,kappa_start_per_m\n", [(0, 1, 0, 0)], r"line 1: missing column.*kappa_end"),
    (HEADER, [(0, 10, 0, 0, 0), (1, "abc", 10, 0, 0)], r"line 3: column 'length_m' is not a number"),
    (HEADER, [(0, 10, 0, 0, 0), (1, -5, 10, 0, 0)], r"line 3: length_m must be positive"),
    (HEADER, [(0, 10, 0, 0, 0), (1, 5, 10, 0, "nan")], r"line 3: .*must be finite"),
    (HEADER, [(0, 10, 0, 0, 0), (1, 5, 10.01, 0, 0)], r"line 3: start_s_m 10.01 does not continue"),
    (HEADER, [(0, 10, 0, 0, 0), (1, 5, 10, 0)], r"line 3: expected 5 fields"),
    (HEADER, [], r"empty clothoid table \(header only\)"),
    ("", [], r"empty clothoid table"),
])
def test_bad_tables_raise_config_error(tmp_path, header, rows, pattern):
    p = write_table(tmp_path, rows, name="bad_table.csv", header=header)
    with pytest.raises(ConfigError, match=pattern) as info:
        load_clothoid_table(p)
    assert "bad_table.csv" in str(info.value)
    with pytest.raises(ConfigError):
        Track.from_clothoid_table(p)


def test_contiguity_tolerance(tmp_path):
    p = write_table(tmp_path, [(0, 10, 0, 0, 0), (1, 5, 10.0009, 0, 0)])
    assert load_clothoid_table(p).shape == (2, 5)


def test_bad_window(tmp_path):
    p = write_table(tmp_path, [(0, 10, 0, 0, 0)])
    with pytest.raises(ConfigError, match="window"):
        Track.from_clothoid_table(p, window=(5.0, 20.0))
    with pytest.raises(ConfigError, match="window"):
        Track.from_clothoid_table(p, window=(5.0, 5.0))
    with pytest.raises(ConfigError, match="missing file|cannot read"):
        Track.from_clothoid_table(tmp_path / "nope.csv")


def test_projection_near_the_centre_of_curvature(circle):
    # 0.3 m from the centre: nearest path point 49.7 m away, at the angle of the offset
    for ang in (0.4, 2.0, -1.0):
        x, y = 0.3 * math.cos(ang), R + 0.3 * math.sin(ang)
        pr = circle.project(x, y, s_hint=100.0, search_radius=200.0)
        assert pr.lateral_error == pytest.approx(R - 0.3, abs=1e-7)
        assert math.hypot(pr.x - x, pr.y - y) == pytest.approx(R - 0.3, abs=1e-7)
        assert math.atan2(pr.y - R, pr.x) == pytest.approx(ang, abs=1e-6)


def test_frenet_tracker_follows_the_car_where_the_track_comes_back_near_itself(tmp_path):
    """Two parallel straights 10 m apart joined by a hairpin: 6 m left of the first straight the
    car is nearer the second one. The global foot point jumps there; the tracker, chained from
    the previous foot point, stays on the straight the car drives on."""
    from path_tracking_mpc.track import FrenetTracker

    f = tmp_path / "hairpin.csv"
    f.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                 f"0,200.0,0.0,0.0,0.0\n1,{5 * math.pi!r},200.0,0.2,0.2\n"
                 f"2,200.0,{200 + 5 * math.pi!r},0.0,0.0\n")
    track = Track.from_clothoid_table(f)
    tracker = FrenetTracker(track)
    for s in np.arange(0.0, 101.0, 1.0):  # the car drifts left: 0 m at the start, 6 m from s = 60 m
        x, y = track.position(s)
        h = float(track.heading(s))
        e = 6.0 * min(1.0, s / 60.0)
        proj = tracker.project(float(x) - e * math.sin(h), float(y) + e * math.cos(h))
        assert proj.s == pytest.approx(s, abs=1e-6)
        assert proj.lateral_error == pytest.approx(e, abs=1e-6)
    assert track.project(float(x) - 6.0 * math.sin(h), float(y) + 6.0 * math.cos(h)).s > 300.0
    assert tracker.heading_error(h + 2 * math.pi + 0.1, proj) == pytest.approx(0.1)
    tracker.reset()
    assert tracker.project(float(x) - 6.0 * math.sin(h), float(y) + 6.0 * math.cos(h)).s > 300.0


def _write_points(path, pts):
    path.write_text("x_m,y_m\n" + "".join(f"{float(x)!r},{float(y)!r}\n" for x, y in pts))
    return path


def test_xy_point_track_matches_the_circle_it_samples(tmp_path):
    """A 3/4 circle of radius 60 m given as points every ~2 m with 2 cm noise: the smoothed track
    has the circle's curvature and length, and a run on it completes."""
    rng = np.random.default_rng(3)
    th = np.linspace(-math.pi / 2, math.pi, 142)
    pts = np.column_stack([60 * np.cos(th), 60 + 60 * np.sin(th)]) + rng.normal(0.0, 0.02, (len(th), 2))
    f = _write_points(tmp_path / "circle_points.csv", pts)
    track = Track.from_file(f, sample_spacing=0.5, smoothing=0.02)
    assert track.length == pytest.approx(0.75 * 2 * math.pi * 60, rel=2e-3)
    mid = (track.s_samples > 20) & (track.s_samples < track.length - 20)
    np.testing.assert_allclose(track.curvature(track.s_samples[mid]), 1 / 60, rtol=0.05)
    assert track.project(60.0, 60.0).lateral_error == pytest.approx(60.0 - 60.0, abs=0.1)

    from path_tracking_mpc import load_scenario_params
    from path_tracking_mpc.studies.runner import run_closed_loop

    p = load_scenario_params("normal", {"scenario.track_file": str(f), "scenario.window": [0.0, -1.0],
                                        "scenario.point_track_smoothing": 0.02})
    m = run_closed_loop(p, "switched").table3_metrics()
    assert m["completed"] and m["max_dev_m"] < 0.3, m


@pytest.mark.parametrize("rows, needle", [
    ([(0, 0), (1, 0), ("nan", 0), (3, 0), (4, 0)], "line 4: column 'x_m' must be finite"),
    ([(0, 0), (1, 0), (1, 0), (3, 0), (4, 0)], "line 4: point (1.0, 0.0) repeats"),
    ([(0, 0), (1, 0), (2, 0)], "at least 4 points"),
])
def test_xy_point_track_bad_input_names_the_line(tmp_path, rows, needle):
    f = tmp_path / "bad.csv"
    f.write_text("x_m,y_m\n" + "".join(f"{x},{y}\n" for x, y in rows))
    with pytest.raises(ConfigError) as e:
        Track.from_file(f)
    assert needle in str(e.value) and "bad.csv" in str(e.value)


def test_xy_point_track_refuses_a_kink_naming_the_point(tmp_path):
    """A straight line with a 90 degree corner at point 21: the curvature no car follows."""
    pts = [(float(i), 0.0) for i in range(21)] + [(20.0, float(j)) for j in range(1, 21)]
    f = _write_points(tmp_path / "kink.csv", pts)
    with pytest.raises(ConfigError, match=r"near point (20|21|22) \(20\.000, [01]\.000\)"):
        Track.from_file(f, smoothing=0.0)


def test_a_curvature_the_car_cannot_turn_is_refused_at_load_time(tmp_path):
    from path_tracking_mpc.config import ConfigError, load_scenario_params
    from path_tracking_mpc.scenario import Scenario

    f = tmp_path / "hairpin.csv"
    f.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                 "0,100,0,0,0\n1,20,100,0,5.0\n2,20,120,5.0,0\n3,100,140,0,0\n")
    params = load_scenario_params("normal", {"scenario.track_file": str(f), "scenario.window": [0.0, -1.0]})
    limit = math.tan(params.vehicle.steering_angle_limit) / params.vehicle.wheelbase
    with pytest.raises(ConfigError, match=r"curvature 5 1/m at s = 120\.0 m .* beyond what the car can turn"):
        Scenario.from_params(params)
    # just inside the kinematic limit loads; a longer wheelbase makes the same track impossible
    f.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                 f"0,100,0,0,0\n1,20,100,0,{0.99 * limit}\n2,20,120,{0.99 * limit},0\n3,100,140,0,0\n")
    Scenario.from_params(params)
    with pytest.raises(ConfigError, match="wheelbase"):
        longer = params["vehicle.cg_to_rear_axle"] + 0.1 * params.vehicle.wheelbase
        Scenario.from_params(params.with_overrides({"vehicle.cg_to_rear_axle": longer}))


def test_a_point_track_survives_the_planning_topic_and_junk_does_not(tmp_path):
    """/planning/track refuses samples that are not one curve (Track.consistency_error), but a
    track from a noisy x-y CSV (spline samples, not clothoid pieces) goes through unchanged."""
    import numpy as np
    import pytest

    from path_tracking_mpc.ros import codecs
    from path_tracking_mpc.track import Track

    rng = np.random.default_rng(3)
    s = np.arange(0.0, 1500.0, 0.1)
    k = 0.02 * np.sin(s / 60.0) + 0.01 * np.sin(s / 17.0)
    h = np.cumsum(k) * 0.1
    x, y = np.cumsum(np.cos(h)) * 0.1, np.cumsum(np.sin(h)) * 0.1
    idx = np.arange(0, len(s), 30)
    f = tmp_path / "noisy.csv"
    f.write_text("x_m,y_m\n" + "\n".join(f"{a},{b}" for a, b in
                                         zip(x[idx] + rng.normal(0, 0.02, idx.size),
                                             y[idx] + rng.normal(0, 0.02, idx.size))))
    track = Track.from_file(f)
    back = codecs.track_from_msg(codecs.track_to_msg(track))
    assert all(np.array_equal(a, b) for a, b in zip(back.to_samples().values(), track.to_samples().values()))
    d = track.to_samples()
    d["y"] = d["y"].copy()
    d["y"][200] += 0.5  # one point moved half a metre
    with pytest.raises(ValueError, match="track sample 200: position"):
        codecs.track_from_msg(codecs.track_to_msg(Track.from_samples(**d)))


def test_samples_are_refused_where_they_are_built_naming_the_column():
    """One check for a track's and a speed profile's columns (track.frozen_columns): finite,
    one length >= 2, read-only afterwards."""
    from path_tracking_mpc.speed_profile import SpeedProfile
    from path_tracking_mpc.track import frozen_columns

    cols = frozen_columns({"s": [0, 1, 2], "v": (3, 4, 5)}, "demo")
    assert [c.tolist() for c in cols] == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]
    assert not cols[0].flags.writeable
    with pytest.raises(ValueError, match="demo 'v' must be finite"):
        frozen_columns({"s": [0, 1], "v": [1, float("nan")]}, "demo")
    with pytest.raises(ValueError, match=r"demo need >= 2 entries and equal lengths, got s=2, v=3"):
        frozen_columns({"s": [0, 1], "v": [1, 2, 3]}, "demo")
    with pytest.raises(ValueError, match="speed profile 'speed' must be finite"):
        SpeedProfile(np.array([0.0, 1.0]), np.array([1.0, np.inf]), np.zeros(2))
    with pytest.raises(ValueError, match="speed profile need >= 2 entries"):
        SpeedProfile(np.array([0.0]), np.array([1.0]), np.zeros(1))
