"""The whole classifier from calibrate's points (studies/classifier_fit.py): directions, both
readings of Fig. 7, the open-loop score, the search; a planted rule is recovered, too few decided
points give no term."""

from dataclasses import replace

import numpy as np
import pytest

from path_tracking_mpc.classifier import VARIABLES, condition_indicator
from path_tracking_mpc.config import ClassifierParams, load_scenario_params
from path_tracking_mpc.studies import classifier_fit as fit
from path_tracking_mpc.studies.calibrate import LOST_LAP_RATIO, choose, lap_ratio

GRIP = VARIABLES.index("grip_utilization")
JERK = VARIABLES.index("lateral_jerk")


def planted(n_laps=6, per_lap=400, threshold=0.5, seed=3):
    """Points where y3 tracks better exactly when grip_utilization < threshold (direction -1),
    lateral jerk random noise; 4 mm against 6 mm RMS e."""
    rng = np.random.default_rng(seed)
    n = n_laps * per_lap
    rms = np.abs(rng.normal(0.0, 1.0, (n, len(VARIABLES))))
    rms[:, GRIP] = rng.uniform(0.0, 1.0, n)
    y3 = rms[:, GRIP] < threshold
    e_beta = np.where(y3, 0.006, 0.004) + rng.uniform(0, 1e-4, n)
    e_beta_ss = np.where(y3, 0.004, 0.006) + rng.uniform(0, 1e-4, n)
    laps = np.repeat(np.arange(n_laps), per_lap)
    return rms, laps, e_beta, e_beta_ss


def derive(rms, e_b, e_s, min_points=20, variables=VARIABLES):
    return fit.derive_terms(rms, e_b, e_s, segments=10, tie_tolerance=1e-3, range_quantile=1.0,
                            min_points=min_points, variables=variables)


def test_a_planted_rule_is_recovered_with_its_direction_and_threshold():
    rms, laps, e_b, e_s = planted()
    terms, table = derive(rms, e_b, e_s)
    grip = [t for t in terms if t.variable == "grip_utilization"]
    assert grip and all(t.direction == -1 for t in grip)           # low grip use -> y3
    for t in grip:
        # 1 - mu is 1 below L1, 0 above L2: alpha crosses 0.5 within a segment of the planted 0.5
        assert abs(0.5 * (t.limits[0] + t.limits[1]) - 0.5) <= 0.1 and t.limits[1] - t.limits[0] <= 0.21
    assert table["grip_utilization"]["+@paper_70"]["limits"] is None   # no rising trend
    assert not [t for t in terms if t.variable == "lateral_jerk"]      # noise: no trend
    best = fit.search(terms, rms, laps, e_b, e_s, top=3)
    assert best[0].terms[0][0].variable == "grip_utilization"
    # the stitched lap beats both fixed modes (each wins half the points)
    assert best[0].score < 0.9
    ov = best[0].overlay({v: (0.0, 1.0) for v in VARIABLES})
    assert ov["classifier.grip_utilization_direction"] == -1
    assert ov["classifier.grip_utilization_weight"] == 1.0
    assert ov["classifier.weights"] == [0.0, 0.0, 0.0, 0.0]
    # and the overlay is a valid classifier that decides as planted
    p = load_scenario_params("normal", ov)
    cp = p.classifier
    low, high = np.zeros(len(VARIABLES)), np.zeros(len(VARIABLES))
    low[GRIP], high[GRIP] = 0.2, 0.8
    assert condition_indicator(low, cp)[0] >= 0.5 > condition_indicator(high, cp)[0]


def test_too_few_decided_points_give_no_term():
    rms, laps, e_b, e_s = planted(n_laps=1, per_lap=60)
    terms, table = derive(rms, e_b, e_s, min_points=50, variables=("grip_utilization",))
    assert terms == []
    assert "decided points" in table["grip_utilization"]["-@paper_70"]["reason"]
    assert fit.search(terms, rms, laps, e_b, e_s) == []
    # ties are not decided: the same points with 0.5 mm differences give nothing at 1 mm tolerance
    rms, laps, e_b, e_s = planted()
    close = e_b - 0.25 * (e_b - e_s)        # |e_b - close| = 0.5 mm
    terms, _ = derive(rms, e_b, close, variables=("grip_utilization",))
    assert terms == []


def test_the_two_readings_differ_where_the_trend_is_soft():
    """y3's share rises linearly with the value: the 70 % reading ends the steady run earlier
    than the 50 % one, and the 90 % transient share starts later than the majority."""
    rng = np.random.default_rng(5)
    n = 20000
    rms = np.zeros((n, len(VARIABLES)))
    rms[:, JERK] = rng.uniform(0.0, 10.0, n)
    y3 = rng.uniform(0.0, 10.0, n) < rms[:, JERK]
    e_b = np.where(y3, 0.006, 0.004)
    e_s = np.where(y3, 0.004, 0.006)
    _, table = derive(rms, e_b, e_s, variables=("lateral_jerk",))
    paper = table["lateral_jerk"]["+@paper_70"]["limits"]
    even = table["lateral_jerk"]["+@even_90"]["limits"]
    assert paper is not None and even is not None
    assert paper[0] < even[0] and paper[1] < even[1]
    assert paper == pytest.approx([3.0, 5.0], rel=1e-3) and even == pytest.approx([5.0, 9.0], rel=1e-3)


def test_vectorised_alpha_equals_the_classifier(params):
    rng = np.random.default_rng(1)
    rms = np.abs(rng.normal(0, 1, (200, len(VARIABLES))))
    t1 = fit.Term("grip_utilization", -1, (0.3, 0.6), "paper_70")
    t2 = fit.Term("velocity_heading_error", 1, (0.5, 1.5), "even_90")
    cand = fit.Candidate(((t1, 1.0), (t2, 2.0)))
    cp = ClassifierParams.from_params(params.with_overrides(cand.overlay(
        {v: (0.0, 1.0) for v in VARIABLES})))
    got = fit.alphas(rms, cand)
    want = [condition_indicator(row, cp)[0] for row in rms]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    # gated by the plan's grip use: the same product as the classifier's
    gated = replace(cand, gate=fit.Term("planned_grip_utilization", -1, (0.4, 1.2), "split"))
    unit = {v: (0.0, 1.0) for v in VARIABLES}
    cp = ClassifierParams.from_params(params.with_overrides(gated.overlay(unit)))
    assert cp.gate_variable == "planned_grip_utilization" and cp.planned_grip_utilization_direction == -1
    got = fit.alphas(rms, gated)
    np.testing.assert_allclose(got, [condition_indicator(row, cp)[0] for row in rms], rtol=0, atol=1e-15)
    assert np.any(got < fit.alphas(rms, cand) - 0.1) and np.any(got == fit.alphas(rms, cand))
    # ... by the or law: the same probabilistic sum as the classifier's, never below the ungated alpha
    opened = replace(gated, gate_law="or")
    cp = ClassifierParams.from_params(params.with_overrides(opened.overlay(unit)))
    assert cp.gate_law == "or" and opened.overlay(unit)["classifier.gate_law"] == "or"
    got = fit.alphas(rms, opened)
    np.testing.assert_allclose(got, [condition_indicator(row, cp)[0] for row in rms], rtol=0, atol=1e-15)
    assert np.any(got > fit.alphas(rms, cand) + 0.1) and np.all(got >= fit.alphas(rms, cand))


def test_gate_terms_are_the_falling_terms_of_the_variable_once_per_limits():
    v = "planned_grip_utilization"
    terms = [fit.Term(v, 1, (0.5, 0.8), "paper_70"), fit.Term(v, -1, (0.6, 0.8), "paper_70"),
             fit.Term("speed", -1, (1.0, 2.0), "split"), fit.Term(v, -1, (0.6, 0.8), "split"),
             fit.Term(v, -1, (0.7, 0.9), "even_90")]
    assert fit.gate_terms(terms, v, 5) == [terms[1], terms[4]]
    assert fit.gate_terms(terms, v, 1) == [terms[1]] and fit.gate_terms(terms, v, 0) == []
    label = replace(fit.Candidate(((terms[2], 1.0),)), gate=terms[1]).label
    assert label.endswith(f"gate {terms[1].key}")
    assert ", gate " in label and "or gate" not in label  # and: the label it had before the law
    assert replace(fit.Candidate(((terms[2], 1.0),)), gate=terms[1], gate_law="or").label.endswith(
        f", or gate {terms[1].key}")


def test_flags_follow_the_hysteresis_and_restart_each_lap():
    alpha = np.array([0.55, 0.65, 0.45, 0.35, 0.45, 0.45])
    laps = np.array([0, 0, 0, 0, 1, 1])
    assert fit.flags_in_order(alpha, laps, 0.5, 0.0).tolist() == [True, True, False, False, False, False]
    assert fit.flags_in_order(alpha, laps, 0.5, 0.2).tolist() == [False, True, True, False, False, False]


def test_lap_ratios_stitch_the_better_mode_per_window():
    e_b = np.array([1.0, 1.0, 3.0, 3.0])
    e_s = np.array([3.0, 3.0, 1.0, 1.0])
    laps = np.zeros(4, dtype=int)
    best = fit.lap_ratios(np.array([False, False, True, True]), laps, e_b, e_s)[0]
    assert best["ratio"] == pytest.approx(1.0 / np.sqrt(5.0)) and best["switches"] == 1
    worst = fit.lap_ratios(np.array([True, True, False, False]), laps, e_b, e_s)[0]
    assert worst["ratio"] == pytest.approx(3.0 / np.sqrt(5.0))


def test_lap_ratio_of_a_closed_loop_lap():
    ok = {"completed": True, "rms": 0.04, "max": 0.2}
    assert lap_ratio({"completed": True, "rms": 0.03, "max": 0.1}, ok,
                     {"completed": True, "rms": 0.05, "max": 0.3})["ratio"] == pytest.approx(0.75)
    off = {"completed": False, "rms": 1.0, "max": 8.0}
    lost = lap_ratio(off, ok, off)
    assert lost["lost"] and lost["ratio"] == LOST_LAP_RATIO
    none = lap_ratio(off, replace_completed(ok), replace_completed(ok))
    assert none["ratio"] is None and not none["lost"]


def replace_completed(run):
    return {**run, "completed": False}


def test_candidate_overlay_keeps_unused_limits_and_sets_every_key():
    t = fit.Term("speed", -1, (10.0, 20.0), "paper_70")
    ov = fit.Candidate(((t, 1.0),), hysteresis=0.2).overlay({v: (1.0, 2.0) for v in VARIABLES})
    assert ov["classifier.speed_limits"] == [10.0, 20.0] and ov["classifier.speed_direction"] == -1
    assert ov["classifier.lateral_acceleration_limits"] == [1.0, 2.0]
    assert ov["classifier.hysteresis"] == 0.2 and ov["classifier.directions"] == [1, 1, 1, 1]
    assert ov["classifier.gate_variable"] == "none"  # no gate: an old shipped gate never leaks in
    keys = {k for k in ov}
    assert {f"classifier.{v}_limits" for v in VARIABLES} <= keys


def test_dataclass_replace_of_a_candidate_is_a_candidate():
    t = fit.Term("speed", 1, (10.0, 20.0), "paper_70")
    c = replace(fit.Candidate(((t, 1.0),)), hysteresis=0.2)
    assert "h 0.2" in c.label


def _laps(level, peak, wins_y3, n=3):
    return [{"level": level, "peak": peak + 0.001 * k, "beta": 1.0, "beta_ss": 0.9 if k < wins_y3 else 1.1}
            for k in range(n)]


def test_the_lap_level_gate_closes_above_the_levels_y2_wins():
    v = "planned_grip_utilization"
    laps = _laps(5.0, 0.54, 3) + _laps(6.5, 0.70, 2) + _laps(8.0, 0.86, 0)
    gate = fit.lap_level_gate(laps, v)
    assert gate == fit.Term(v, -1, (0.701, 0.861), "lap_level")  # the medians of the level's peaks
    # y2 from 6.5 up: the ramp moves down a level
    assert fit.lap_level_gate(_laps(5.0, 0.54, 3) + _laps(6.5, 0.70, 1) + _laps(8.0, 0.86, 0), v).limits == \
        (0.541, 0.701)
    # a level below the top that y3 wins does not reopen the top: the ramp is read from the top down
    odd = _laps(5.0, 0.54, 0) + _laps(6.5, 0.70, 3) + _laps(8.0, 0.86, 0)
    assert fit.lap_level_gate(odd, v).limits == (0.701, 0.861)
    # y2 at every level: closed from the lowest level's plan down to a straight's
    assert fit.lap_level_gate(_laps(5.0, 0.54, 0) + _laps(8.0, 0.86, 1), v).limits == (0.0, 0.541)
    # y3 at the top: no gate to read
    assert fit.lap_level_gate(_laps(5.0, 0.54, 3) + _laps(8.0, 0.86, 2), v) is None
    # a lap y3 completes and y2 loses is y3's; one y3 loses is y2's
    lost = [{"level": 5.0, "peak": 0.5, "beta": None, "beta_ss": 1.0},
            {"level": 8.0, "peak": 0.9, "beta": 1.0, "beta_ss": None}]
    assert fit.lap_level_gate(lost, v).limits == (0.5, 0.9)


def test_a_lap_level_gate_reads_the_laps_plan_and_a_term_gate_the_preview():
    """The lap-level gate's limits are lap peaks, so its candidate reads the plan over the lap
    (classifier.plan_window lap); a gate from the window points reads the preview, as does a
    lap-level gate whose variable is also a term (read over the preview by that term)."""
    v, unit = "planned_grip_utilization", {u: (0.0, 1.0) for u in VARIABLES}
    grip = fit.Term("grip_utilization", -1, (0.2, 0.8), "span_0.1_0.9")
    lap_gate = fit.lap_level_gate(_laps(5.0, 0.54, 3) + _laps(8.0, 0.86, 0), v)
    assert fit.Candidate(((grip, 1.0),), gate=lap_gate).overlay(unit)["classifier.plan_window"] == "lap"
    split = fit.Term(v, -1, (0.5, 0.7), "split")
    assert fit.Candidate(((grip, 1.0),), gate=split).overlay(unit)["classifier.plan_window"] == "preview"
    both = fit.Candidate(((grip, 1.0), (split, 0.5)), gate=lap_gate)
    assert both.overlay(unit)["classifier.plan_window"] == "preview"
    assert fit.Candidate(((grip, 1.0),)).overlay(unit)["classifier.plan_window"] == "preview"


PLAN = VARIABLES.index("planned_grip_utilization")


def _plan_points(top_y2: bool, n_laps=8, per_lap=300, seed=5):
    """Half the laps planned low (0.4 of the grip), half high (0.9); grip_utilization uniform. Low
    plan: y3 wins every point (``top_y2`` False) or where grip < 0.5 (True: the blend's rule is
    right there). High plan: y3 wins where grip < 0.5 (False) or nowhere (True). Where y3 loses it
    loses by more, so that y2 wins the high laps as a whole."""
    rng = np.random.default_rng(seed)
    n = n_laps * per_lap
    laps = np.repeat(np.arange(n_laps), per_lap)
    low = laps < n_laps // 2
    rms = np.abs(rng.normal(0.0, 1.0, (n, len(VARIABLES))))
    rms[:, GRIP] = rng.uniform(0.0, 1.0, n)
    rms[:, PLAN] = np.where(low, 0.4, 0.9)
    if top_y2:
        y3 = low & (rms[:, GRIP] < 0.5)
    else:
        y3 = low | (rms[:, GRIP] < 0.5)
    e_beta = np.where(y3, 0.006, 0.004)
    e_beta_ss = np.where(y3, 0.004, np.where(low, 0.005, 0.008))
    lap_rows = [{"level": 5.0 if low[laps == k][0] else 8.0, "peak": float(rms[laps == k, PLAN][0]),
                 "beta": float(np.sqrt(np.mean(e_beta[laps == k] ** 2))),
                 "beta_ss": float(np.sqrt(np.mean(e_beta_ss[laps == k] ** 2)))} for k in range(n_laps)]
    return rms, laps, e_beta, e_beta_ss, lap_rows


@pytest.mark.parametrize("top_y2, law", [(False, "or"), (True, "and")])
def test_calibrate_picks_the_gate_law_the_laps_call_for(top_y2, law):
    """calibrate's gated blends (each gate with both laws) and its choice (the lowest training mean
    ratio, here the open-loop one): y3 winning every lap planned low wants the or gate (y3 whole
    there, the blend's rule on the high laps); y2 winning every point at the top the and gate."""
    rms, laps, e_b, e_s, lap_rows = _plan_points(top_y2)
    gate = fit.lap_level_gate(lap_rows, "planned_grip_utilization")
    assert gate == fit.Term("planned_grip_utilization", -1, (0.4, 0.9), "lap_level")
    blend = fit.Candidate(((fit.Term("grip_utilization", -1, (0.3, 0.7), "span"), 1.0),), switch_law="blend")
    cands = fit.gated_blends([blend], [gate], ("and", "or"))
    assert [(c.gate, c.gate_law) for c in cands] == [(None, "and"), (gate, "and"), (gate, "or")]
    rows = [{"label": c.label, "train": {"mean_ratio": fit.proxy_score(rms, laps, e_b, e_s, c)["mean_ratio"]}}
            for c in cands]
    best = cands[choose(rows)]
    assert best.gate == gate and best.gate_law == law
    oracle = np.mean([p["ratio"] for p in fit.lap_ratios(e_s < e_b, laps, e_b, e_s).values()])
    assert rows[choose(rows)]["train"]["mean_ratio"] == pytest.approx(oracle, abs=0.01)  # the planted rule
    others = [r["train"]["mean_ratio"] for c, r in zip(cands, rows) if c is not best]
    assert min(others) > oracle + 0.05


def test_choose_goes_by_the_training_laps_alone_and_keeps_the_earlier_on_a_tie():
    rows = [{"train": {"mean_ratio": 1.03}, "held_out": {"mean_ratio": 0.9}},
            {"train": {"mean_ratio": 1.01}, "held_out": {"mean_ratio": 1.2}},
            {"train": {"mean_ratio": 1.01}, "held_out": {"mean_ratio": 1.0}}]
    assert choose(rows) == 1


def test_each_blend_gets_a_twin_that_raises_y3_in_curvature_transitions():
    """with_transition: each blend again with a rising curvature-rate ramp of equal weight, from
    the least value to the 0.9 quantile of its RMS; on points where y3 wins in transitions (a high
    curvature rate) the twin scores better than the grip blend alone. No span, no twin."""
    rng = np.random.default_rng(3)
    n, n_laps = 4000, 8
    rate = fit.VARIABLES.index("curvature_rate")
    rms = np.zeros((n, len(VARIABLES)))
    rms[:, GRIP] = rng.uniform(0.0, 1.0, n)
    moving = rng.uniform(size=n) < 0.3                     # 30 % of the windows in a transition
    rms[:, rate] = np.where(moving, rng.uniform(0.0, 0.03, n), 0.0)
    laps = np.repeat(np.arange(n_laps), n // n_laps)
    y3 = (rms[:, rate] > 0.01) | (rms[:, GRIP] < 0.2)
    e_b, e_s = np.where(y3, 0.006, 0.004), np.where(y3, 0.004, 0.006)
    grip = fit.span_term(rms, "grip_utilization", -1, (0.1, 0.9))
    blend = fit.Candidate(((grip, 1.0),), switch_law="blend")
    plain, twin = fit.with_transition([blend], rms)
    assert plain == blend
    assert twin.terms[0] == blend.terms[0] and twin.switch_law == "blend"
    term, weight = twin.terms[1]
    assert weight == 1.0 and term.variable == "curvature_rate" and term.direction == 1
    assert term.limits == pytest.approx((0.0, np.quantile(rms[:, rate], 0.9)))
    ov = twin.overlay({v: (0.0, 1.0) for v in VARIABLES})
    assert ov["classifier.curvature_rate_weight"] == 1.0 and ov["classifier.grip_utilization_weight"] == 1.0
    alone = fit.proxy_score(rms, laps, e_b, e_s, blend)["mean_ratio"]
    both = fit.proxy_score(rms, laps, e_b, e_s, twin)["mean_ratio"]
    assert both < alone - 0.05
    rms[:, rate] = 0.0
    assert fit.with_transition([blend], rms) == [blend]
