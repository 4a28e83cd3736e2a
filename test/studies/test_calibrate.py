"""``ptmpc calibrate`` (path_tracking_mpc/calibrate.py): the Fig. 7 criterion on data with a known
answer, the seeded path generator, the points of a run pair, the overlay through the config, and
one tiny end-to-end CLI run."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from path_tracking_mpc.studies import calibrate as cal
from path_tracking_mpc.classifier import PAPER_VARIABLES, VARIABLES
from path_tracking_mpc.config import ConfigError, load_scenario_params, overrides_from_files
from path_tracking_mpc.track import Track
from path_tracking_mpc.track_files import load_clothoid_table

EDGES = [float(x) for x in range(11)]          # 10 segments of width 1 on [0, 10]


def _derive(rates, decided=None, min_points=10, steady=0.7, transient=0.5):
    decided = decided if decided is not None else [100] * len(rates)
    return cal.derive_limits(EDGES, rates, decided, min_points, steady, transient)


# --- the criterion, hand-checked ------------------------------------------------------------------


def test_criterion_paper_example():
    # the paper's yaw-acceleration reading: y2 > 70 % below dv1, y3 the majority beyond 4 dv1
    r = _derive([0.2, 0.4, 0.45, 0.5, 0.6, 0.7, 0.8, 0.8, 0.9, 0.95])
    assert r["status"] == "calibrated"
    assert (r["L1"], r["L2"]) == (1.0, 4.0)     # bin 3 at exactly 50 % is no majority


def test_criterion_steady_run_of_segments():
    r = _derive([0.1, 0.2, 0.3, 0.4, 0.45, 0.6, 0.7, 0.8, 0.9, 0.95])
    assert (r["L1"], r["L2"]) == (3.0, 5.0)     # 0.3 = 1 - 0.7 still steady
    assert r["steady_segments"] == 3 and r["transient_from"] == 5


def test_criterion_other_shares():
    rates = [0.1, 0.2, 0.3, 0.4, 0.45, 0.6, 0.7, 0.8, 0.9, 0.95]
    r = _derive(rates, steady=0.85, transient=0.75)
    assert (r["L1"], r["L2"]) == (1.0, 7.0)


def test_criterion_sparse_segments_are_skipped():
    rates = [0.1, 0.2, 0.3, 0.4, 0.45, 0.6, 0.7, 0.8, 0.9, 0.0]
    sparse = [100] * 9 + [3]
    assert (_derive(rates, sparse)["L1"], _derive(rates, sparse)["L2"]) == (3.0, 5.0)
    # the same top segment with enough points: y3 loses at the top, no transient segment
    r = _derive(rates)
    assert r["status"] == "no trend" and r["L1"] is None and "no transient segment" in r["reason"]
    # a sparse segment inside the steady run does not end it
    r = _derive([0.1, 0.9, 0.2, 0.45, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6], [100, 2] + [100] * 8)
    assert (r["L1"], r["L2"]) == (3.0, 4.0)


def test_criterion_adjacent_segments_keep_a_band():
    r = _derive([0.1, 0.6, 0.7, 0.8, 0.8, 0.8, 0.8, 0.8, 0.8, 0.8])
    assert (r["L1"], r["L2"]) == (1.0, 2.0)     # L2 would equal L1: the upper edge of segment 2


def test_criterion_no_trend_cases():
    r = _derive([0.5, 0.4, 0.6, 0.7, 0.8, 0.8, 0.8, 0.8, 0.8, 0.8])
    assert r["status"] == "no trend" and "no steady segment" in r["reason"]
    r = _derive([0.2, 0.3, 0.4, 0.45, 0.45, 0.4, 0.3, 0.2, 0.2, 0.1])      # y2 everywhere
    assert r["status"] == "no trend" and "no transient segment" in r["reason"]
    r = _derive([None] * 10, [0] * 10)
    assert r["status"] == "no trend" and "no segment" in r["reason"]


def test_segment_win_rates_counts():
    values = np.array([0.05, 0.15, 0.15, 0.95, 1.0, 0.5])
    e_beta = np.array([0.10, 0.10, 0.30, 0.30, 0.30, 0.2])
    e_ss = np.array([0.20, 0.1005, 0.10, 0.10, 0.40, 0.2])   # y2, tie, y3, y3, y2, tie
    seg = cal.segment_win_rates(values, e_beta, e_ss, 10, 0.001)
    assert seg["edges"][-1] == pytest.approx(1.0)
    assert seg["y2_wins"] == [1, 0, 0, 0, 0, 0, 0, 0, 0, 1]
    assert seg["y3_wins"] == [0, 1, 0, 0, 0, 0, 0, 0, 0, 1]
    assert seg["ties"] == [0, 1, 0, 0, 0, 1, 0, 0, 0, 0]
    assert seg["y3_win_rate"][0] == 0.0 and seg["y3_win_rate"][1] == 1.0 and seg["y3_win_rate"][9] == 0.5
    assert seg["y3_win_rate"][2] is None
    # a range quantile below 1: the points above it count in the last segment
    seg = cal.segment_win_rates(np.array([0.1, 0.2, 0.3, 10.0]), np.zeros(4), np.ones(4), 2, 0.0, 0.5)
    assert seg["edges"] == pytest.approx([0.0, 0.125, 0.25]) and seg["y2_wins"] == [1, 3]


# --- paths --------------------------------------------------------------------------------------------


GEN = dict(length=1500.0, kappa_range=(0.004, 0.05), rate_range=(0.0005, 0.005), arc_range=(10.0, 80.0),
           straight_range=(20.0, 100.0), straight_probability=0.4, lead_length=50.0)


def test_path_generator_is_seeded_and_within_bounds(tmp_path):
    a = cal.generate_path_table([3, 0], **GEN)
    assert np.array_equal(a, cal.generate_path_table([3, 0], **GEN))
    assert not np.array_equal(a[:, 3:], cal.generate_path_table([3, 1], **GEN)[:, 3:])
    length, k0, k1 = a[:, 1], a[:, 3], a[:, 4]
    assert np.all(np.abs(a[:, 3:]) <= 0.05 + 1e-12)
    arcs = (k0 == k1) & (k0 != 0.0)
    assert arcs.sum() >= 5 and np.all(np.abs(k0[arcs]) >= 0.004 - 1e-12)
    assert np.any(k0[arcs] > 0) and np.any(k0[arcs] < 0)                # both directions
    assert np.all(np.abs(k1 - k0) / length <= 0.005 + 1e-12)             # clothoid rates
    assert np.array_equal(k1[:-1], k0[1:])                              # curvature continuous
    assert k0[0] == k1[-1] == 0.0 and length.sum() >= 1500.0
    # the CSV goes through the track loader as any shipped table
    f = cal.write_clothoid_table(tmp_path / "p.csv", a)
    assert np.allclose(load_clothoid_table(f), a)
    tr = Track.from_clothoid_table(f)
    assert tr.length == pytest.approx(length.sum())
    assert np.max(np.abs(tr.to_samples()["curvature"])) <= 0.05 + 1e-9


def test_roads_never_run_back_over_themselves(tmp_path):
    """Seed 4's first draws of paths 1 and 4 run back over themselves (Track.doubling_back): they
    are drawn again, reproducibly; seed 1's (the README's run) are all first draws."""
    import argparse

    ap = argparse.ArgumentParser()
    cal.add_arguments(ap)
    opts = cal.options_from_args(ap.parse_args(["--out", str(tmp_path), "--seed", "4", "--paths", "5"]))
    first = [Track.from_clothoid_table(cal.write_clothoid_table(
        tmp_path / f"first_{i}.csv", cal.generate_path_table(
            [4, i], opts.path_length, opts.kappa_range, opts.rate_range, opts.arc_range, opts.straight_range,
            opts.straight_probability, opts.lead_length))).doubling_back() for i in range(5)]
    assert first[1] is not None and first[4] is not None
    roads = cal.draw_roads(opts, tmp_path / "a", 0.5)
    assert len(roads) == 5 and all(t.doubling_back() is None for _, t in roads)
    again = cal.draw_roads(opts, tmp_path / "b", 0.5)
    assert all(np.array_equal(load_clothoid_table(fa), load_clothoid_table(fb))
               for (fa, _), (fb, _) in zip(roads, again))
    # a road that was fine at the first draw is that draw
    assert np.array_equal(load_clothoid_table(roads[0][0]), load_clothoid_table(tmp_path / "first_0.csv"))


def test_levels_above_the_grip_run_at_the_grip():
    lv = cal.run_levels([5.0, 8.0, 9.0, 10.0], 8.46)
    assert [x["run"] for x in lv] == [5.0, 8.0, 8.45, 8.45]
    assert [x["capped"] for x in lv] == [False, False, True, True]
    assert [x["duplicate"] for x in lv] == [False, False, False, True]
    p = load_scenario_params("aggressive")
    g = cal.grip_limit(p)
    # the aggressive lap's a_y = 8 is 96 % of the shipped car's grip (README)
    assert 8.0 < g < p.vehicle.friction_coefficient * p.vehicle.gravity


# --- points of a run pair ----------------------------------------------------------------------------


def _summary(station, e, rms=None, updated=None):
    n = len(station)
    trace = SimpleNamespace(station=np.asarray(station, float), lateral_error=np.asarray(e))
    return SimpleNamespace(trace=trace,
                           switched={"rms": rms if rms is not None else np.zeros((n, len(VARIABLES))),
                                     "updated": updated if updated is not None else np.zeros(n, bool)})


def test_window_points_hand_case():
    n = 60
    rms = np.zeros((n, len(VARIABLES)))
    rms[:, 0] = np.arange(n) * 0.1
    updated = np.arange(n) % 10 == 0
    beta = _summary(np.arange(n) * 2.0, np.full(n, 0.1), rms, updated)
    e_ss = np.where(np.arange(n) < 30, 0.2, 0.05)
    ss = _summary(np.arange(n) * 2.0 + 1.0, e_ss)           # half a sample ahead, same e(s) steps
    pts = cal.window_points(beta, ss, window_steps=10, window_updates=1)
    # updates 10..50 (step 0 has no full window); rows u-9..u
    assert pts["station"].tolist() == [20.0, 40.0, 60.0, 80.0, 100.0]
    assert pts["rms"][:, 0] == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0])
    assert pts["e_beta"] == pytest.approx([0.1] * 5)
    assert pts["e_beta_ss"][0] == pytest.approx(0.2) and pts["e_beta_ss"][-1] == pytest.approx(0.05)
    # two updates per point: the RMS of theirs
    pts2 = cal.window_points(beta, ss, window_steps=10, window_updates=2)
    assert pts2["rms"][:, 0] == pytest.approx([math.sqrt((1 + 4) / 2), math.sqrt((9 + 16) / 2)])
    # beta_ss stopped at station 50: the points after it are dropped
    short = _summary(np.arange(26) * 2.0, e_ss[:26])
    assert cal.window_points(beta, short, 10, 1)["station"].tolist() == [20.0, 40.0]


# --- the overlay through the config ------------------------------------------------------------------


def test_overlay_loads_and_unknown_keys_are_refused(tmp_path):
    limits = {"yaw_acceleration": [0.3, 1.2], "lateral_jerk": [4.0, 11.0],
              "velocity_heading_error": [0.01, 0.05], "velocity_heading_error_rate": [0.02, 0.09]}
    variables = {v: {"status": "calibrated", "reason": ""} for v in PAPER_VARIABLES}
    f = cal.write_overlay(tmp_path / "classifier.yaml", {cal.limit_key(v): x for v, x in limits.items()},
                          variables)
    p = load_scenario_params("normal", overrides_from_files([f]))
    assert tuple(p.classifier.yaw_acceleration_limits) == (0.3, 1.2)
    assert tuple(p.classifier.velocity_heading_error_rate_limits) == (0.02, 0.09)
    bad = tmp_path / "bad.yaml"
    bad.write_text(f.read_text().replace("yaw_acceleration_limits", "yaw_acceleration_limitz"))
    with pytest.raises(ConfigError, match="unknown parameter 'classifier.yaw_acceleration_limitz'"):
        overrides_from_files([bad])
    bad.write_text(f.read_text().replace("- 0.3\n", "- 1.5\n"))    # L1 > L2
    with pytest.raises(ConfigError, match="L1 < L2"):
        load_scenario_params("normal", overrides_from_files([bad]))


# --- the command ------------------------------------------------------------------------------------


def test_cli_rejects_bad_options(tmp_path, capsys):
    from path_tracking_mpc.cli import main

    assert main(["calibrate", "--out", str(tmp_path), "--steady-share", "0.4"]) == 2
    assert "--steady-share" in capsys.readouterr().err
    assert main(["calibrate", "--out", str(tmp_path), "--gate-laws", "and", "and"]) == 2
    assert "--gate-laws" in capsys.readouterr().err
    assert main(["calibrate", "--out", str(tmp_path), "--switch-weight-rates", "0", "-1"]) == 2
    assert "--switch-weight-rates" in capsys.readouterr().err
    # a curvature the car cannot turn (tan(0.55) / 2.6 m = 0.236 1/m)
    assert main(["calibrate", "--out", str(tmp_path), "--paths", "1", "--path-length", "100",
                 "--kappa-range", "0.3", "0.4", "--rate-range", "0.01", "0.02", "--no-table3"]) == 2
    assert "beyond what the car can turn" in capsys.readouterr().err


def test_the_rate_stage_takes_the_best_on_the_training_roads_alone():
    """Step 7: the best RATE_STAGE_CANDIDATES first-stage classifiers by the training roads' mean
    ratio (the held-out roads ranked the other way round here, and ignored), each at every nonzero
    rate, its overlay the first stage's with mpc.switch_weight_rate set."""
    train = [1.0, 0.9, 1.1, 0.95, 0.8]
    rows = [{"train": {"mean_ratio": t}, "held_out": {"mean_ratio": 2.0 - t}} for t in train]
    cands = [(f"c{k}", {"classifier.hysteresis": 0.1 * k, cal.RATE_KEY: 0.0}, None) for k in range(5)]
    got = cal.rate_stage(rows, cands, (0.0, 1.0, 2.5))
    assert [label for label, _, _ in got] == ["c4, w rate 1 1/s", "c4, w rate 2.5 1/s", "c1, w rate 1 1/s",
                                              "c1, w rate 2.5 1/s", "c3, w rate 1 1/s", "c3, w rate 2.5 1/s"]
    assert got[1][1] == {"classifier.hysteresis": 0.4, cal.RATE_KEY: 2.5}
    assert cands[4][1][cal.RATE_KEY] == 0.0          # the first stage's overlay is left as it was
    assert cal.rate_stage(rows, cands, (0.0,)) == []   # rate 0 only: no second stage


@pytest.mark.slow  # runs closed-loop laps (~30 s): not in make test-fast
def test_cli_tiny_run_writes_everything(tmp_path, capsys):
    from path_tracking_mpc.cli import main

    out = tmp_path / "cal"
    rc = main(["calibrate", "--out", str(out), "--paths", "1", "--path-length", "250", "--lead-length", "30",
               "--ay", "5", "8", "--min-points", "1", "--workers", "2", "--seed", "7",
               "--validation-paths", "1", "--candidates", "1", "--switch-weight-rates", "0", "2"])
    assert rc == 0
    printed = capsys.readouterr().out
    for name in ("classifier.yaml", "table1_limits.yaml", "calibrate.md", "calibrate.json", "points.csv",
                 "fig7.png", "paths/path_00.csv", "validation_paths/path_00.csv"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    # the held-out road is another road
    assert (out / "paths/path_00.csv").read_text() != (out / "validation_paths/path_00.csv").read_text()
    s = json.loads((out / "calibrate.json").read_text())
    assert [lv["run"] for lv in s["levels"]] == [5.0, 8.0]
    assert len(s["runs"]) == 8 and {r["mode"] for r in s["runs"]} == {"beta", "beta_ss"}
    assert sum(r["roads"] == "held_out" for r in s["runs"]) == 4
    rows = (out / "points.csv").read_text().strip().splitlines()
    assert len(rows) - 1 == s["points"] > 0
    assert rows[0].split(",")[4:-2] == [f"rms_{v}" for v in VARIABLES]  # every variable's RMS, candidates too
    assert list(s["variables"]) == list(PAPER_VARIABLES)                # Table 1's limits derived
    for v in PAPER_VARIABLES:
        seg = s["variables"][v]["segments"]
        assert sum(seg["y2_wins"]) + sum(seg["y3_wins"]) == s["decided_points"]
        assert sum(seg["y2_wins"]) + sum(seg["y3_wins"]) + sum(seg["ties"]) == s["points"]
    # table1_limits.yaml: step 5's four limits, loadable as a --params file
    p = load_scenario_params("normal", overrides_from_files([out / "table1_limits.yaml"]))
    for v in PAPER_VARIABLES:
        assert list(p[cal.limit_key(v)]) == pytest.approx(s["variables"][v]["limits"])
        if s["variables"][v]["status"] != "calibrated":
            assert s["variables"][v]["limits"] == s["variables"][v]["shipped"]
    # every term of every variable was tried in both directions and readings
    assert set(s["terms"]) == set(VARIABLES)
    assert all({"+@paper_70", "-@paper_70", "+@even_90", "-@even_90"} <= set(t) for t in s["terms"].values())
    # the candidates: Table 1 and Table 1 with the derived limits first, each run on every lap
    labels = [c["label"] for c in s["candidates"]]
    assert labels[:2] == ["paper Table 1", "Table 1, derived limits"] and s["chosen"] in labels
    for c in s["candidates"]:
        assert c["train"]["laps"] + c["held_out"]["laps"] <= 4 and len(c["laps"]) == 4
    # the first stage at rate 0 (the paper's step), then the best three again at 2 1/s
    rated = [c for c in s["candidates"] if c["overlay"][cal.RATE_KEY] == 2.0]
    assert len(rated) == cal.RATE_STAGE_CANDIDATES
    assert all(c["label"].endswith(", w rate 2 1/s") for c in rated)
    first = s["candidates"][:len(s["candidates"]) - len(rated)]
    assert all(c["overlay"][cal.RATE_KEY] == 0.0 for c in first)
    best = sorted(first, key=lambda c: c["train"]["mean_ratio"])[:cal.RATE_STAGE_CANDIDATES]
    assert [c["label"] + ", w rate 2 1/s" for c in best] == [c["label"] for c in rated]
    chosen = next(c for c in s["candidates"] if c["label"] == s["chosen"])
    assert chosen["train"]["mean_ratio"] == min(c["train"]["mean_ratio"] for c in s["candidates"])
    # classifier.yaml: the chosen classifier, whole
    p = load_scenario_params("normal", overrides_from_files([out / "classifier.yaml"]))
    for k, v in chosen["overlay"].items():
        got = p[k]
        assert (list(got) if isinstance(got, tuple) else got) == pytest.approx(v), k
    # Table 3: four controllers as shipped and the switched one with the derived classifier
    t3 = s["table3"]
    assert [(r["scenario"], r["controller"], r["limits"]) for r in t3[:5]] == [
        ("normal", "original", "-"), ("normal", "beta", "-"), ("normal", "beta_ss", "-"),
        ("normal", "switched", "shipped"), ("normal", "switched", "calibrated")]
    assert len(t3) == 10 and all(r["completed"] for r in t3)
    md = (out / "calibrate.md").read_text()
    assert "## Table 3 with the shipped and the derived classifier" in md
    assert "| aggressive | switched | calibrated |" in md
    assert "**(chosen)**" in md
    assert "Table 1 L1 / L2" in printed and "chosen: " in printed



def test_the_lap_level_gate_reads_the_whole_plan_of_a_lap_the_run_does_not_finish(tmp_path, capsys):
    """A lap's planned peak grip use is the profile's, as the classifier reads it under
    ``plan_window: lap`` (classifier.planned_lap_peak), not the peak of what the run drove: runs
    cut off after 5 s on the lead straight still give each lap the plan of its corners."""
    from path_tracking_mpc.classifier import ConditionClassifier, planned_lap_peak
    from path_tracking_mpc.cli import main
    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.scenario import Scenario

    overlay = tmp_path / "short.yaml"
    overlay.write_text("/**:\n  ros__parameters:\n    scenario:\n      duration: 5.0\n")
    out = tmp_path / "cal"
    rc = main(["calibrate", "--out", str(out), "--paths", "1", "--path-length", "250", "--lead-length", "150",
               "--ay", "5", "8", "--min-points", "1", "--workers", "2", "--seed", "7",
               "--validation-paths", "1", "--candidates", "1", "--gates", "1", "--switch-weight-rates", "0",
               "--no-table3",
               "--params", str(overlay)])
    capsys.readouterr()
    assert rc == 0
    s = json.loads((out / "calibrate.json").read_text())
    assert s["runs"] and all(r["end_reason"] == "completed" and r["length_m"] > 250 for r in s["runs"])
    plans = s["lap_plans"]
    assert [p["level"] for p in plans] == [5.0, 8.0]
    for p in plans:
        base = overrides_from_files([overlay])
        params = load_scenario_params("aggressive",
                                      cal._job_overrides(base, out / "paths/path_00.csv", p["level"]))
        sc = Scenario.from_params(params)
        mu_g = params.vehicle.friction_coefficient * params.vehicle.gravity
        assert p["peak"] == planned_lap_peak(sc.track, sc.profile, mu_g)
        # the classifier's own lap reading is the same number
        clf = ConditionClassifier.from_params(params.with_overrides({"classifier.plan_window": "lap"}),
                                              sc.track, sc.profile)
        x, y = sc.track.position(0.0)
        m = Measurement(0, float(x), float(y), float(sc.track.heading(0.0)), 20.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        assert clf.variables(m)[VARIABLES.index("planned_grip_utilization")] == p["peak"]
        # the corners' plan (the level's a_y, or the car's limit), far above the 5 s of lead straight
        assert p["peak"] > 0.9 * min(p["level"], s["grip_limit_mps2"]) / mu_g
