"""Closed circuits (Track.circuit, scenario.closed / laps, --laps): hand-checked closure, laps
laid end to end, refusals that name the gap, and a closed-loop run over a lap boundary."""

import math
from pathlib import Path

import numpy as np
import pytest

from path_tracking_mpc.config import ConfigError, load_scenario_params
from path_tracking_mpc.scenario import Scenario
from path_tracking_mpc.track import Track

ROOT = Path(__file__).resolve().parents[2]
CIRCUIT = ROOT / "config" / "tracks" / "synthetic_circuit.csv"


def _table(tmp_path, rows, name="t.csv"):
    f = tmp_path / name
    lines = ["segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m"]
    s = 0.0
    for i, (length, k0, k1) in enumerate(rows):
        lines.append(f"{i},{length},{s},{k0},{k1}")
        s += length
    f.write_text("\n".join(lines) + "\n")
    return f


def test_a_full_circle_is_a_circuit_and_laps_lie_end_to_end(tmp_path):
    r = 50.0
    one = Track.from_file(_table(tmp_path, [(2 * math.pi * r, 1 / r, 1 / r)]))
    three = one.circuit(3, "circle")
    assert three.length == pytest.approx(3 * one.length)
    assert three.consistency_error() is None
    # the same point of the plane each lap, the heading one turn further, the station counting on
    for lap in range(3):
        s = lap * one.length + 40.0
        assert three.position(s) == pytest.approx(one.position(40.0), abs=1e-9)
        assert three.heading(s) == pytest.approx(one.heading(40.0) + 2 * math.pi * lap, abs=1e-9)
    # the projection, hinted by the previous station, stays on the lap it is on
    x, y = three.position(one.length + 10.0)
    assert three.project(x, y, s_hint=one.length + 9.0).s == pytest.approx(one.length + 10.0, abs=1e-6)


def test_the_closing_gap_is_spread_over_the_lap():
    t = Track.from_file(ROOT / "config" / "tracks" / "thunderhill_race_clothoids.csv")
    d = t.to_samples()
    assert 0.1 < math.hypot(d["x"][-1] - d["x"][0], d["y"][-1] - d["y"][0]) < 0.2  # the table's own gap
    c = t.circuit(2, "thunderhill")
    e = c.to_samples()
    n = len(d["s"])
    assert (e["x"][n - 1], e["y"][n - 1]) == pytest.approx((e["x"][0], e["y"][0]), abs=1e-9)  # closed
    assert e["heading"][n - 1] - e["heading"][0] == pytest.approx(2 * math.pi, abs=1e-12)
    assert c.consistency_error() is None
    # nowhere moved by more than the gap
    assert np.max(np.hypot(e["x"][:n] - d["x"], e["y"][:n] - d["y"])) <= 0.17


def test_an_open_path_is_refused_naming_the_gap(tmp_path):
    straight = Track.from_file(_table(tmp_path, [(300.0, 0.0, 0.0)]))
    with pytest.raises(ConfigError, match=r"not a closed circuit: its end is 300.00 m from its start"):
        straight.circuit(1, "straight.csv")
    # three quarters of a circle: heading 3/2 pi, not a whole turn
    arc = Track.from_file(_table(tmp_path, [(1.5 * math.pi * 50.0, 0.02, 0.02)], "arc.csv"))
    with pytest.raises(ConfigError, match="not a closed circuit"):
        arc.circuit(1, "arc.csv")
    with pytest.raises(ConfigError, match="laps 0"):
        Track.from_file(CIRCUIT).circuit(0, "c")


def test_scenario_closed_and_laps(tmp_path):
    sc = Scenario.from_params(load_scenario_params("normal", {
        "scenario.track_file": str(CIRCUIT), "scenario.window": [0.0, -1.0],
        "scenario.closed": True, "scenario.laps": 2}))
    one = Track.from_file(CIRCUIT)
    assert sc.track.length == pytest.approx(2 * one.length)
    # the profile runs on across the lap boundary (no stop at the joint)
    assert float(sc.profile.speed_at(one.length)) > 10.0
    with pytest.raises(ConfigError, match="window .* must be \\[0, -1\\]"):
        Scenario.from_params(load_scenario_params("normal", {
            "scenario.track_file": str(CIRCUIT), "scenario.closed": True, "scenario.laps": 1}))
    with pytest.raises(ConfigError, match="needs scenario.closed"):
        Scenario.from_params(load_scenario_params("normal", {"scenario.laps": 2}))


@pytest.mark.slow
def test_two_laps_of_the_circuit_in_closed_loop():
    """switched drives two laps of the shipped circuit at the normal lap's a_c: completed, and the
    second lap is tracked as well as the first (no transient at the lap boundary)."""
    from path_tracking_mpc.scenario import track_overrides
    from path_tracking_mpc.studies.runner import run_closed_loop

    params = load_scenario_params("normal", track_overrides(str(CIRCUIT), None, laps=2))
    res = run_closed_loop(params, mode="switched")
    tr = res.trace
    assert tr.end_reason == "completed", tr.end_reason
    length = Track.from_file(CIRCUIT).length
    assert tr.station[-1] > 2 * length - 5.0
    e = np.abs(np.asarray(tr.lateral_error))
    first, second = e[tr.station < length], e[(tr.station > length + 50.0)]
    assert first.max() < 0.5 and second.max() < 0.5
    near_joint = e[(tr.station > length - 20.0) & (tr.station < length + 20.0)]
    assert near_joint.max() < 0.2


def test_a_path_that_runs_back_over_itself_is_refused_in_every_format(tmp_path):
    """A balloon loop (out along a stem, round a 20 m loop, back along the stem) runs back over
    its own centre line: refused, naming both places. An X crossing and the Fig. 4 circle's
    repeated laps (same direction) are kept."""
    k = 1 / 20.0
    deg = math.pi / 180.0
    rows = [(200.0, 0.0, 0.0), (60 * deg * 20, -k, -k), (300 * deg * 20, k, k), (60 * deg * 20, -k, -k),
            (200.0, 0.0, 0.0)]
    table = _table(tmp_path, rows, "balloon.csv")
    with pytest.raises(ConfigError, match=r"balloon.csv: the path runs back over itself: s = .* m "
                                          r"\(.*\) is \d\.\d\d m from s = .* going the other way"):
        Scenario.from_params(load_scenario_params("normal", {"scenario.track_file": str(table),
                                                             "scenario.window": [0.0, -1.0]}))
    # the same line as x-y points (a GPS trace): refused as it is read, naming the nearest point
    d = Track.from_file(table).to_samples()
    xs, ys = d["x"], d["y"]
    csv = tmp_path / "trace.csv"
    csv.write_text("x_m,y_m\n" + "\n".join(f"{a:.4f},{b:.4f}" for a, b in zip(xs[::4], ys[::4])) + "\n")
    with pytest.raises(ConfigError, match=r"trace.csv: the path runs back over itself: near point \d+"):
        Track.from_file(csv)
    # an X: straight, a 270 deg left turn of 30 m, straight across the first leg at right angles
    x_rows = [(100.0, 0.0, 0.0), (1.5 * math.pi * 30.0, 1 / 30.0, 1 / 30.0), (100.0, 0.0, 0.0)]
    assert Track.from_file(_table(tmp_path, x_rows, "x.csv")).doubling_back() is None
    assert Track.from_file(ROOT / "config" / "tracks" / "circle_kappa_0p02.csv").doubling_back() is None


def _oval_points(n=200, noise=0.2, seed=0):
    """A 96 m x 60 m oval of n noisy points (a GPS loop), anticlockwise, the first not repeated."""
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    rng = np.random.default_rng(seed)
    return np.c_[96.0 * np.cos(th), 60.0 * np.sin(th)] + rng.normal(0.0, noise, (n, 2))


def test_a_point_circuit_is_fitted_periodic_with_or_without_its_first_point_repeated(tmp_path):
    """scenario.closed on a point CSV: a periodic spline, so position, heading and curvature meet at
    the joint exactly, whether the file repeats its first point or not; the open fit of the same
    points leaves a joint the circuit check refuses."""
    pts = _oval_points()
    csv = tmp_path / "oval.csv"
    csv.write_text("x_m,y_m\n" + "\n".join(f"{float(x)!r},{float(y)!r}" for x, y in pts) + "\n")
    sc = Scenario.from_params(load_scenario_params("normal", {
        "scenario.track_file": str(csv), "scenario.window": [0.0, -1.0],
        "scenario.closed": True, "scenario.laps": 2, "scenario.point_track_smoothing": 0.2}))
    one = Track.from_point_array(pts, "oval", smoothing=0.2, closed=True)
    d = one.to_samples()
    assert math.hypot(d["x"][-1] - d["x"][0], d["y"][-1] - d["y"][0]) < 1e-9
    assert d["heading"][-1] - d["heading"][0] == pytest.approx(2.0 * math.pi, abs=1e-9)
    assert d["curvature"][-1] == pytest.approx(d["curvature"][0], abs=1e-9)
    assert sc.track.length == pytest.approx(2.0 * one.length)
    assert 2.0 * math.pi * 60.0 < one.length < 2.0 * math.pi * 96.0  # round the oval, once
    repeated = Track.from_point_array(np.vstack([pts, pts[:1]]), "oval", smoothing=0.2,
                                      closed=True).to_samples()
    assert all(np.array_equal(repeated[k], d[k]) for k in d)
    # the open fit of the same points, the first repeated: its free end slopes miss at the joint
    with pytest.raises(ConfigError, match=r"not a closed circuit.*[+-]0\.0[2-9]\d* rad from 1 whole turns"):
        Track.from_point_array(np.vstack([pts, pts[:1]]), "oval", smoothing=0.2).circuit(1, "oval")


def test_points_that_do_not_go_round_are_refused_as_a_circuit():
    half = _oval_points()[:100]
    with pytest.raises(ConfigError, match=r"last point is 19\d\.\d\d m from its first.*do not go round"):
        Track.from_point_array(half, "half", closed=True)


def test_a_tum_racetrack_database_file_drives_as_a_circuit(tmp_path):
    """The TUM racetrack-database format (TUMFTM/racetrack-database: a ``#``-commented header
    ``x_m,y_m,w_tr_right_m,w_tr_left_m``, a closed centre line whose first point is not repeated)
    loads as a point track, the same as with a plain header, and drives as a circuit."""
    from path_tracking_mpc.track_files import track_file_format

    pts = _oval_points(n=120, noise=0.02)
    rows = "\n".join(f"{float(x):.6f},{float(y):.6f},5.500,5.400" for x, y in pts)
    tum = tmp_path / "Oval.csv"
    tum.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + rows + "\n")
    plain = tmp_path / "plain.csv"
    plain.write_text("# a comment first\nx_m,y_m,w_tr_right_m,w_tr_left_m\n" + rows + "\n")
    assert track_file_format(tum) == track_file_format(plain) == "points"
    a, b = (Track.from_file(f, closed=True).to_samples() for f in (tum, plain))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    sc = Scenario.from_params(load_scenario_params("normal", {
        "scenario.track_file": str(tum), "scenario.window": [0.0, -1.0],
        "scenario.closed": True, "scenario.laps": 3}))
    assert sc.track.length == pytest.approx(3.0 * float(a["s"][-1]))
    # a comment that does not name the columns is no header
    bad = tmp_path / "bad.csv"
    bad.write_text("# x and y of the centre line\n" + rows + "\n")
    assert track_file_format(bad) == "clothoid"


def test_a_figure_of_eight_is_a_circuit_and_the_car_stays_on_its_leg_at_the_crossover(tmp_path):
    """A circuit may turn as much left as right (zero whole turns: Suzuka's crossover). A figure of
    eight of 828 m builds as one, and at the crossover the projection stays on the leg the car
    is on: the station only grows and the car stays on the line."""
    from path_tracking_mpc.studies.runner import run_closed_loop

    t = np.linspace(0.0, 2.0 * math.pi, 240, endpoint=False)
    pts = np.c_[150.0 * np.sin(t), 120.0 * np.sin(t) * np.cos(t)]
    eight = Track.from_point_array(pts, "eight", closed=True)
    d = eight.to_samples()
    assert d["heading"][-1] - d["heading"][0] == pytest.approx(0.0, abs=1e-9)
    assert eight.circuit(2, "eight").length == pytest.approx(2.0 * eight.length)
    csv = tmp_path / "eight.csv"
    csv.write_text("x_m,y_m\n" + "\n".join(f"{float(x)!r},{float(y)!r}" for x, y in pts) + "\n")
    params = load_scenario_params("aggressive", {"scenario.track_file": str(csv),
                                                 "scenario.window": [0.0, -1.0],
                                                 "scenario.closed": True, "scenario.laps": 1})
    r = run_closed_loop(params, mode="switched")
    m = r.table3_metrics()
    assert m["completed"] and m["max_dev_m"] < 0.5, m
    assert np.all(np.diff(r.trace.station) > 0.0)  # never jumped onto the other leg
    assert r.trace.station[-1] >= eight.length - 1.0
