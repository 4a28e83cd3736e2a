"""ptmpc compare's pieces without a bag: the paper-road test, labels, parameter differences."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.analysis.paper import on_paper_road
from path_tracking_mpc.analysis.report import differing_params, run_label, unique_labels
from path_tracking_mpc.track import Track


def _track(scenario="normal", window=None):
    sc = load_scenario_params(scenario).scenario
    return Track.from_file(sc.track_file, window=window or sc.window, sample_spacing=sc.track_sample_spacing)


def test_the_paper_road_is_its_curvature_not_its_file_or_placement():
    paper = _track("normal")
    assert on_paper_road(paper)
    assert on_paper_road(_track("aggressive"))
    # the same road moved and turned in the plane: still the paper's road
    t = paper.to_samples()
    c, s_ = np.cos(0.7), np.sin(0.7)
    x, y = t["x"] * c - t["y"] * s_ + 100.0, t["x"] * s_ + t["y"] * c - 50.0
    moved = Track.from_samples(t["s"], x, y, t["heading"] + 0.7, t["curvature"])
    assert on_paper_road(moved)
    sc = load_scenario_params("normal").scenario
    assert not on_paper_road(_track("normal", (sc.window[0] + 20.0, sc.window[1] + 20.0)))  # 20 m later
    assert not on_paper_road(_track("circle"))


def test_labels_and_differences():
    assert run_label(Path("/x/runs/tuned/bag")) == "tuned"
    assert run_label(Path("/x/my_bag")) == "my_bag"
    assert unique_labels(["a", "a", "b", "a"]) == ["a", "a (2)", "b", "a (3)"]
    runs = [SimpleNamespace(params={"mpc.mode": "beta", "mpc.weight_lateral": 5.0,
                                    "scenario.track_file": "/home/u/tracks/road.csv"}),
            SimpleNamespace(params={"mpc.mode": "beta", "mpc.weight_lateral": 10.0,
                                    "scenario.track_file": "/other/machine/road.csv"})]
    # the track file by name: a path differs from machine to machine
    assert differing_params(runs) == {"mpc.weight_lateral": [5.0, 10.0]}
    runs[1].params["plant.noise_enabled"] = True
    assert differing_params(runs)["plant.noise_enabled"] == [None, True]


def test_a_part_of_the_paper_road_is_not_the_paper_road():
    sc = load_scenario_params("normal").scenario
    assert not on_paper_road(_track("normal", (sc.window[0], sc.window[0] + 1000.0)))  # its first 1000 m


def test_close_pairs_is_the_brute_force_answer():
    from path_tracking_mpc.track import _close_pairs

    rng = np.random.default_rng(1)
    x, y = rng.uniform(-20, 20, 600), rng.uniform(-20, 20, 600)
    i, j = _close_pairs(x, y, 2.0)
    got = sorted(zip(i.tolist(), j.tolist()))
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
    want = sorted((a, b) for a in range(600) for b in range(a + 1, 600) if d[a, b] < 2.0)
    assert got == want and len(got) > 100
