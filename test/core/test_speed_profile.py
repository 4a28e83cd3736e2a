"""Speed profile of section V: a_c of (34), acceleration, jerk and speed limits, near minimum time."""

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from path_tracking_mpc.config import ConfigError, ScenarioParams, load_scenario_params
from path_tracking_mpc.speed_profile import (
    SpeedProfile, compute_speed_profile, constant_speed_profile, speed_profile_from_scenario,
)
from path_tracking_mpc.track import Track

TRACKS = Path(__file__).resolve().parents[2] / "config" / "tracks"
HEADER = "segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
TOL = 1e-6  # LP feasibility tolerance, relative


def write_table(path, rows):
    start = 0.0
    lines = []
    for i, (length, k0, k1) in enumerate(rows):
        lines.append(f"{i},{length!r},{start!r},{k0!r},{k1!r}\n")
        start += length
    path.write_text(HEADER + "".join(lines))
    return path


def assert_within_limits(p, track, a_c, a_acc, a_dec, jerk, v_max):
    """Check every limit from the profile's own arrays (independent of the solver)."""
    s, v = p.s, p.speed
    ds = np.diff(s)
    b = v * v
    a_iv = np.diff(b) / (2.0 * ds)  # constant acceleration of each grid interval
    # lateral acceleration with the track curvature at the grid points and at every track sample
    kappa = np.abs(track.curvature(s))
    assert np.all(b * kappa <= a_c * (1 + TOL))
    ts = track.s_samples
    assert np.all(p.speed_at(ts) ** 2 * np.abs(track.curvature(ts)) <= a_c * (1 + TOL))
    assert np.all(v <= v_max * (1 + TOL))
    assert np.all(a_iv <= a_acc * (1 + TOL)) and np.all(a_iv >= -a_dec * (1 + TOL))
    assert np.all(p.acceleration <= a_acc * (1 + TOL)) and np.all(p.acceleration >= -a_dec * (1 + TOL))
    # combined (34) at both ends of every interval, and at the grid points with the stored a_x
    for y in (b[:-1] * kappa[:-1], b[1:] * kappa[1:]):
        assert np.all(np.hypot(a_iv, y) <= a_c * (1 + TOL))
    assert np.all(np.hypot(p.acceleration, b * kappa) <= a_c * (1 + TOL))
    # jerk v da/ds: between intervals, and of the stored (interpolated) acceleration
    j_iv = v[1:-1] * np.abs(np.diff(a_iv)) / (0.5 * (ds[:-1] + ds[1:]))
    assert np.all(j_iv <= jerk * (1 + TOL))
    j_pts = 0.5 * (v[:-1] + v[1:]) * np.abs(np.diff(p.acceleration)) / ds
    assert np.all(j_pts <= jerk * 1.01)
    # the stored acceleration is v dv/ds of the stored speed
    np.testing.assert_allclose(p.acceleration[1:-1], 0.5 * (a_iv[:-1] + a_iv[1:]), atol=1e-12)


def jerk_free_lap_time(track, s, a_c, a_acc, a_dec, v_max):
    """Reference: minimum time without a jerk limit (forward/backward passes on the grid)."""
    k = np.abs(track.curvature(s))
    ds = np.diff(s)
    b = np.minimum(v_max**2, np.where(k > 0, a_c / np.maximum(k, 1e-300), np.inf))
    for i in range(len(s) - 1):
        avail = min(a_acc, math.sqrt(max(a_c**2 - (k[i] * b[i]) ** 2, 0.0)))
        b[i + 1] = min(b[i + 1], b[i] + 2 * ds[i] * avail)
    for i in range(len(s) - 1, 0, -1):
        avail = min(a_dec, math.sqrt(max(a_c**2 - (k[i] * b[i]) ** 2, 0.0)))
        b[i - 1] = min(b[i - 1], b[i] + 2 * ds[i - 1] * avail)
    v = np.sqrt(b)
    return float(np.sum(2 * ds / (v[:-1] + v[1:])))


@pytest.fixture(scope="module")
def road():
    return Track.from_clothoid_table(TRACKS / "thunderhill_race_clothoids.csv", window=(1990.0, 3490.0))


def scenario(name):
    return ScenarioParams.from_params(load_scenario_params(name))


@pytest.mark.parametrize("name", ["normal", "aggressive"])
def test_racing_road_profiles_meet_all_limits(road, name):
    sc = scenario(name)
    t0 = time.perf_counter()
    p = speed_profile_from_scenario(road, sc)
    elapsed = time.perf_counter() - t0
    assert elapsed < 10.0  # target 2 s; loose against slow CI machines
    assert p.s[-1] == road.length and np.max(np.diff(p.s)) <= 0.5 + 1e-9
    limits = (sc.combined_acceleration_limit, sc.longitudinal_acceleration_limit,
              sc.longitudinal_deceleration_limit, sc.jerk_limit, sc.max_speed)
    assert_within_limits(p, road, *limits)
    # the limits are reached (the profile is not trivially slow) ...
    a_c = sc.combined_acceleration_limit
    ay = p.speed**2 * np.abs(road.curvature(p.s))
    assert np.max(np.hypot(p.acceleration, ay)) > 0.99 * a_c
    assert np.min(p.acceleration) < -0.9 * sc.longitudinal_deceleration_limit
    # ... and the lap is within 2 % of the jerk-free minimum time (a lower bound)
    lower = jerk_free_lap_time(road, p.s, a_c, *limits[1:3], sc.max_speed)
    assert lower <= p.travel_time() <= 1.02 * lower


def test_circle_is_constant_at_the_lateral_limit():
    circle = Track.from_clothoid_table(TRACKS / "circle_kappa_0p02.csv")
    # uncapped: sqrt(a_c / kappa) = sqrt(6 / 0.02) = 17.3205 m/s, a_x = 0
    p = compute_speed_profile(circle, 6.0, 3.0, 6.0, 5.0, 40.0)
    np.testing.assert_allclose(p.speed, math.sqrt(300.0), rtol=1e-9)
    np.testing.assert_allclose(p.acceleration, 0.0, atol=1e-9)
    # capped by max_speed below the lateral limit
    p = compute_speed_profile(circle, 6.0, 3.0, 6.0, 5.0, 12.5, spacing=1.0)
    np.testing.assert_allclose(p.speed, 12.5, rtol=1e-12)
    assert np.max(np.diff(p.s)) == pytest.approx(1.0)


def test_circle_scenario_holds_the_constant_speed():
    circle = Track.from_clothoid_table(TRACKS / "circle_kappa_0p02.csv")
    sc = scenario("circle")
    p = speed_profile_from_scenario(circle, sc)
    assert np.all(p.speed == sc.initial_speed) and np.all(p.acceleration == 0.0)
    with pytest.raises(ConfigError, match="constant_speed"):
        speed_profile_from_scenario(circle, replace(sc, initial_speed=-1.0))
    # not constant: the profile from the limits (a_c = 6, v_max = 17.32 = sqrt(6 / 0.02))
    p = speed_profile_from_scenario(circle, replace(sc, constant_speed=False, initial_speed=-1.0))
    np.testing.assert_allclose(p.speed, sc.max_speed, rtol=1e-9)


def test_straight_accelerates_to_max_speed():
    line = Track.from_clothoid_table(TRACKS / "straight.csv")
    # free start: the whole straight at max speed
    p = compute_speed_profile(line, 5.0, 3.0, 5.0, 5.0, 30.0)
    np.testing.assert_allclose(p.speed, 30.0, rtol=1e-12)
    # from standstill: a = 3 m/s^2 with jerk-limited ramps; reaches 30 m/s after ~ 30^2/6 = 150 m
    p = compute_speed_profile(line, 5.0, 3.0, 5.0, 5.0, 30.0, initial_speed=0.0)
    assert p.speed[0] == 0.0
    assert np.all(np.diff(p.speed) >= -1e-9)
    assert p.speed_at(200.0) == pytest.approx(30.0, rel=1e-9)
    assert 150.0 < p.s[np.argmax(p.speed >= 30.0 - 1e-6)] < 200.0
    assert np.max(p.acceleration) == pytest.approx(3.0, rel=1e-6)
    assert_within_limits(p, line, 5.0, 3.0, 5.0, 5.0, 30.0)


def random_clothoid_rows(rng, n=40):
    rows, k = [], 0.0
    for _ in range(n):
        kind = rng.integers(4)
        length = float(rng.uniform(5.0, 120.0))
        if kind == 0:  # straight
            k1 = 0.0
        elif kind == 1:  # hairpin
            k1 = float(rng.choice([-1, 1]) * rng.uniform(0.08, 0.2))
            length = float(rng.uniform(5.0, 30.0))
        else:
            k1 = float(rng.uniform(-0.04, 0.04))
        k0 = k if rng.random() < 0.8 else float(rng.uniform(-0.05, 0.05))  # some jumps
        rows.append((length, k0, k1))
        k = k1
    return rows


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_clothoid_track(tmp_path, seed):
    rng = np.random.default_rng(seed)
    track = Track.from_clothoid_table(write_table(tmp_path / f"rnd{seed}.csv", random_clothoid_rows(rng)),
                                      sample_spacing=0.8)
    limits = (7.0, 3.5, 6.0, 4.0, 40.0)
    p = compute_speed_profile(track, *limits)  # default grid: the track's sample spacing
    assert_within_limits(p, track, *limits)
    lower = jerk_free_lap_time(track, p.s, *limits[:3], limits[4])
    assert lower <= p.travel_time() <= 1.05 * lower


def test_tight_hairpin_drops_to_its_lateral_limit(tmp_path):
    # 100 m straight, 10 m radius hairpin (pi * 10 m), 100 m straight: v = sqrt(5 * 10) = 7.07
    rows = [(100.0, 0.0, 0.0), (math.pi * 10.0, 0.1, 0.1), (100.0, 0.0, 0.0)]
    track = Track.from_clothoid_table(write_table(tmp_path / "hairpin.csv", rows), sample_spacing=0.25)
    limits = (5.0, 3.0, 5.0, 5.0, 30.0)
    p = compute_speed_profile(track, *limits)
    assert_within_limits(p, track, *limits)
    assert p.speed_at(100.0 + 5 * math.pi) == pytest.approx(math.sqrt(50.0), rel=1e-6)
    assert p.speed[0] > 20.0 and p.speed[-1] > 20.0


def test_round_trip_and_interpolation(road):
    p = speed_profile_from_scenario(road, scenario("normal"))
    q = SpeedProfile.from_arrays(**p.to_arrays())
    assert q == p and SpeedProfile.from_array(p.to_array()) == p
    for k, v in q.to_arrays().items():
        np.testing.assert_array_equal(v, getattr(p, k))
    assert p.speed_at(-5.0) == p.speed[0] and p.speed_at(1e5) == p.speed[-1]
    assert p.acceleration_at(-5.0) == p.acceleration[0]
    mid = 0.5 * (p.s[10] + p.s[11])
    assert p.speed_at(mid) == pytest.approx(0.5 * (p.speed[10] + p.speed[11]), rel=1e-15)
    assert isinstance(p.speed_at(3.0), float)
    with pytest.raises(AttributeError):
        p.speed = p.speed
    with pytest.raises(ValueError):
        p.speed[0] = 3.0


def test_constant_speed_profile_and_bad_input(road):
    p = constant_speed_profile(road, 12.0, spacing=2.0)
    assert np.all(p.speed == 12.0) and p.s[-1] == road.length
    assert p.travel_time() == pytest.approx(road.length / 12.0)
    assert p.lap_time() == p.travel_time()
    with pytest.raises(ValueError):
        compute_speed_profile(road, 5.0, 3.0, 5.0, 0.0, 30.0)
    with pytest.raises(ValueError):
        SpeedProfile([0.0, 0.0], [1.0, 1.0], [0.0, 0.0])
