"""Condition classifier of section IV-A: memberships (Fig. 8), alpha (Fig. 9), buffer time; the
candidate variables beside Table 1's (hand-checked values, the direction flag, weight 0 exact)."""

import math
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from path_tracking_mpc.classifier import (
    CANDIDATE_VARIABLES,
    PAPER_VARIABLES,
    VARIABLES,
    ConditionClassifier,
    condition_indicator,
    gated_alpha,
    membership,
    shown_variables,
    trapezoid_membership,
    variable_weights,
)
from path_tracking_mpc.config import (
    ADDED,
    SCHEMA,
    ClassifierParams,
    ConfigError,
    load_scenario_params,
    overrides_from_files,
)
from path_tracking_mpc.measurement import Measurement
from path_tracking_mpc.speed_profile import SpeedProfile
from path_tracking_mpc.track import Track

ROOT = Path(__file__).resolve().parents[2]
PAPER_VARIANT = ROOT / "config" / "variants" / "paper_table1_classifier.yaml"


def straight_track(length=2000.0):
    """The x axis: heading 0, e = y."""
    s = np.linspace(0.0, length, 201)
    return Track.from_samples(s=s, x=s.copy(), y=np.zeros_like(s), heading=np.zeros_like(s),
                              curvature=np.zeros_like(s))


def classifier(params, track=None, friction_coefficient=0.95, gravity=9.81):
    return ConditionClassifier(params, 0.02, track if track is not None else straight_track(),
                               friction_coefficient=friction_coefficient, gravity=gravity)


def rms_of(**values):
    """An RMS vector in VARIABLES order: the named values, 0 elsewhere."""
    return tuple(float(values.get(v, 0.0)) for v in VARIABLES)


@pytest.fixture()
def cp(params):
    """The paper's classifier (Table 1, config/variants/paper_table1_classifier.yaml), which these
    tests are about; the shipped one is the calibrated blend (test below)."""
    return ClassifierParams.from_params(params.with_overrides(overrides_from_files([PAPER_VARIANT])))


@pytest.fixture()
def shipped_cp(params):
    return ClassifierParams.from_params(params)


def test_table1_values_loaded(cp):
    assert cp.yaw_acceleration_limits == (0.25, 1.0)
    assert cp.lateral_jerk_limits == (3.33, 10.0)
    assert cp.velocity_heading_error_limits == (0.013, 0.04)
    assert cp.velocity_heading_error_rate_limits == (0.03, 0.08)
    assert cp.weights == (0.2, 0.2, 0.3, 0.3)


def test_trapezoid_membership_at_limits():
    assert trapezoid_membership(0.25, 0.25, 1.0) == 0.0
    assert trapezoid_membership(1.0, 0.25, 1.0) == 1.0
    assert trapezoid_membership(0.625, 0.25, 1.0) == pytest.approx(0.5)
    assert trapezoid_membership(0.1, 0.25, 1.0) == 0.0
    assert trapezoid_membership(5.0, 0.25, 1.0) == 1.0


def test_condition_indicator_weighted_mean(cp):
    # yaw acc at L2 (1), jerk at L1 (0), dphi midway (0.5), dphi rate beyond L2 (1)
    alpha, mem = condition_indicator(rms_of(yaw_acceleration=1.0, lateral_jerk=3.33,
                                            velocity_heading_error=0.0265,
                                            velocity_heading_error_rate=0.2), cp)
    assert mem[:4] == pytest.approx((1.0, 0.0, 0.5, 1.0))
    assert alpha == pytest.approx(0.2 * 1 + 0.2 * 0 + 0.3 * 0.5 + 0.3 * 1)
    assert condition_indicator(rms_of(), cp)[0] == 0.0
    assert condition_indicator(rms_of(yaw_acceleration=9, lateral_jerk=99, velocity_heading_error=9,
                                      velocity_heading_error_rate=9), cp)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError):  # every variable, not Table 1's four alone
        condition_indicator((0.0, 0.0, 0.0, 0.0), cp)


def meas(k, yaw_rate=0.0, ay=0.0, vy=0.0, yaw=0.0):
    return Measurement(k * 20_000_000, 20.0 * k * 0.02, 0.0, yaw, 20.0, vy, yaw_rate, 0.0, ay, 0.0)


def test_variables_are_finite_differences(cp):
    c = classifier(cp)
    c.update(meas(0, yaw_rate=0.1, ay=1.0, vy=0.2, yaw=0.01))
    cond = c.update(meas(1, yaw_rate=0.12, ay=1.5, vy=0.2, yaw=0.02))
    beta = math.atan2(0.2, 20.0)
    assert cond.raw[0] == pytest.approx(0.02 / 0.02)
    assert cond.raw[1] == pytest.approx(0.5 / 0.02)
    assert cond.raw[2] == pytest.approx(0.02 + beta)  # (11) dphi = dpsi + beta
    assert cond.raw[3] == pytest.approx(0.01 / 0.02)


def test_alpha_updates_every_buffer_time_and_holds(cp):
    c = classifier(cp)
    assert c.update_steps == 10 and c.window_steps == 10
    conds = [c.update(meas(k)) for k in range(10)]  # steady: alpha 0
    assert all(x.alpha == 0.0 for x in conds)
    # A strong yaw-rate ramp starts at step 10: yaw acc 2 rad/s^2 > L2
    conds = [c.update(meas(k, yaw_rate=2.0 * (k - 9) * 0.02, ay=0.0)) for k in range(10, 31)]
    updated = [x.updated for x in conds]
    assert updated == [True] + [False] * 9 + [True] + [False] * 9 + [True]
    # At step 10 the window holds one ramp sample out of 10: RMS = 2 / sqrt(10) = 0.632
    assert conds[0].rms[0] == pytest.approx(2.0 / math.sqrt(10))
    assert all(x.alpha == conds[0].alpha for x in conds[:10])  # held between updates
    assert conds[10].rms[0] == pytest.approx(2.0)  # full window of the ramp
    assert conds[10].memberships[0] == 1.0


def test_transient_threshold(cp):
    c = classifier(replace(cp, weights=(1.0, 0.0, 0.0, 0.0)))
    c.update(meas(0))
    for k in range(1, 10):
        c.update(meas(k, yaw_rate=2.0 * k * 0.02))
    cond = c.update(meas(10, yaw_rate=2.0 * 10 * 0.02))
    assert cond.alpha == 1.0 and cond.transient and cond.switch_flag == 1


def test_measurement_filter_reduces_noise_driven_alpha(cp):
    rng = np.random.default_rng(3)
    noise = [(0.005 * rng.standard_normal(), 0.1 * rng.standard_normal(), 0.002 * rng.standard_normal())
             for _ in range(200)]

    def run(params):
        c = classifier(params)
        out = []
        for k, (nr, nay, nyaw) in enumerate(noise):
            out.append(c.update(meas(k, yaw_rate=nr, ay=nay, yaw=nyaw)))
        return out

    raw = run(cp)
    assert cp.measurement_filter_time_constant == 0.0
    filtered = run(replace(cp, measurement_filter_time_constant=0.1))
    # Straight driving with sensor noise: raw differencing reads well above L1, the filter does not.
    assert np.mean([c.alpha for c in raw[20:]]) > 0.3
    assert np.mean([c.alpha for c in filtered[20:]]) < 0.5 * np.mean([c.alpha for c in raw[20:]])
    # A real ramp still registers through the filter (yaw acceleration 2 rad/s^2 > L2).
    c = classifier(replace(cp, measurement_filter_time_constant=0.1))
    conds = [c.update(meas(k, yaw_rate=2.0 * k * 0.02)) for k in range(60)]
    assert conds[-1].rms[0] > 1.0


# --- the candidate variables (not in the paper) ------------------------------------------------


def test_the_shipped_classifier_is_the_calibrated_grip_and_transition_ramp(shipped_cp):
    """The shipped classifier is ptmpc calibrate's choice for the shipped car: the mean of grip
    use, falling (a high value means y2), and the curvature rate, rising (y3 in transitions),
    Table 1's weights 0, gated by the plan's grip use (falling: a lap planned near the limit closes
    it); the paper's is the variant file."""
    cp = shipped_cp
    weights = dict(zip(VARIABLES, variable_weights(cp)))
    assert {v for v, w in weights.items() if w > 0} == {"grip_utilization", "curvature_rate"}
    assert weights["grip_utilization"] == weights["curvature_rate"]
    assert cp.grip_utilization_direction == -1 and cp.curvature_rate_direction == 1
    assert cp.gate_variable == "planned_grip_utilization" and cp.planned_grip_utilization_direction == -1
    assert all(getattr(cp, f"{v}_direction") == 1 for v in CANDIDATE_VARIABLES
               if v not in ("grip_utilization", "planned_grip_utilization"))
    assert shown_variables(cp) == PAPER_VARIABLES + ("grip_utilization", "curvature_rate",
                                                     "planned_grip_utilization")
    assert VARIABLES[:4] == ("yaw_acceleration", "lateral_jerk", "velocity_heading_error",
                             "velocity_heading_error_rate")


@pytest.fixture()
def clothoid_track(tmp_path):
    """100 m straight, a 100 m clothoid from kappa 0 to 0.02 1/m (dkappa/ds = 2e-4 1/m^2), then
    200 m of the 50 m radius."""
    f = tmp_path / "clothoid.csv"
    f.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                 "0,100,0,0,0\n1,100,100,0,0.02\n2,200,200,0.02,0.02\n")
    return Track.from_clothoid_table(f, sample_spacing=0.5)


def on_path(track, s, k=0, vx=20.0, ax=3.0, ay=-6.0):
    x, y = track.position(s)
    return Measurement(k * 20_000_000, float(x), float(y), float(track.heading(s)), vx, 0.0, 0.0, ax, ay, 0.0)


def candidates(cond):
    return dict(zip(VARIABLES, cond.raw))


def test_each_candidate_variable_against_a_hand_checked_value(cp, clothoid_track):
    # mu g = 1.0 x 10.0 = 10 m/s^2; the car on the path at s = 140 m, vx 20 m/s, a_x 3, a_y -6 m/s^2
    c = classifier(replace(cp, preview_time=0.5), clothoid_track, friction_coefficient=1.0, gravity=10.0)
    got = candidates(c.update(on_path(clothoid_track, 140.0)))
    assert got["lateral_acceleration"] == 6.0                                  # |a_y|
    assert got["grip_utilization"] == pytest.approx(math.sqrt(45.0) / 10.0, rel=1e-15)  # |(3, -6)| / 10
    # previewed 0.5 s x 20 m/s = 10 m ahead, s = 150 m: kappa = 0.02 x 50 / 100
    assert got["preview_curvature"] == pytest.approx(0.01, rel=1e-9)
    assert got["curvature_rate"] == pytest.approx(2e-4 * 20.0, rel=1e-9)        # |dkappa/ds| vx
    assert got["speed"] == 20.0
    # no preview: the foot point, s = 140 m
    got = candidates(classifier(replace(cp, preview_time=0.0), clothoid_track).update(
        on_path(clothoid_track, 140.0)))
    assert got["preview_curvature"] == pytest.approx(0.008, rel=1e-9)
    assert got["curvature_rate"] == pytest.approx(4e-3, rel=1e-9)
    # at s = 195 m the preview (205 m) is in the arc: the curvature stops changing there
    got = candidates(classifier(replace(cp, preview_time=0.5), clothoid_track).update(
        on_path(clothoid_track, 195.0)))
    assert got["preview_curvature"] == pytest.approx(0.02, rel=1e-12) and got["curvature_rate"] == 0.0
    # past the end of the path: its end curvature, held
    got = candidates(classifier(replace(cp, preview_time=0.5), clothoid_track).update(
        on_path(clothoid_track, 395.0)))
    assert got["preview_curvature"] == 0.02 and got["curvature_rate"] == 0.0
    # reversing: no preview behind the car, the rate by the speed's magnitude
    got = candidates(classifier(replace(cp, preview_time=0.5), clothoid_track).update(
        on_path(clothoid_track, 140.0, vx=-2.0)))
    assert got["preview_curvature"] == pytest.approx(0.008, rel=1e-9)
    assert got["curvature_rate"] == pytest.approx(2e-4 * 2.0, rel=1e-9) and got["speed"] == -2.0


def test_candidates_rms_and_membership_over_the_window(cp, clothoid_track):
    """Held for a window, a candidate's RMS is its value and its membership Fig. 8's at its own limits."""
    at = replace(cp, preview_time=0.5, grip_utilization_limits=(0.5, 0.9), grip_utilization_direction=1,
                 curvature_rate_limits=(0.003, 0.012))
    c = classifier(at, clothoid_track, friction_coefficient=1.0, gravity=10.0)
    conds = [c.update(on_path(clothoid_track, 140.0, k)) for k in range(11)]
    assert conds[10].updated
    rms, mem = dict(zip(VARIABLES, conds[10].rms)), dict(zip(VARIABLES, conds[10].memberships))
    assert rms["lateral_acceleration"] == pytest.approx(6.0) and rms["speed"] == pytest.approx(20.0)
    assert mem["lateral_acceleration"] == pytest.approx(0.5)                    # (6 - 4) / (8 - 4)
    assert mem["grip_utilization"] == pytest.approx((math.sqrt(45.0) / 10.0 - 0.5) / 0.4)
    assert mem["preview_curvature"] == pytest.approx((0.01 - 0.005) / 0.015)
    assert mem["curvature_rate"] == pytest.approx((0.004 - 0.003) / 0.009)
    assert mem["speed"] == pytest.approx(5.0 / 15.0)
    assert conds[10].alpha == 0.0  # weights 0: none of it reaches alpha


def constant_profile(track, speed):
    s = np.linspace(0.0, track.length, 801)
    return SpeedProfile.from_arrays(s, np.full_like(s, speed), np.zeros_like(s))


def test_planned_grip_utilization_is_the_plans_peak_ahead(cp, clothoid_track):
    """max U_xd^2 |kappa| / (mu g) over s .. s + vx T of the profile, not of the measured speed."""
    at = replace(cp, plan_preview_time=0.5, plan_window="preview")

    def planned(profile, s, vx=20.0, cparams=at):
        c = ConditionClassifier(cparams, 0.02, clothoid_track, profile, friction_coefficient=1.0,
                                gravity=10.0)
        return candidates(c.update(on_path(clothoid_track, s, vx=vx)))["planned_grip_utilization"]

    fast = constant_profile(clothoid_track, 20.0)
    # [140, 150] m in the clothoid: kappa 0.008 .. 0.01, the peak at the far end: 400 x 0.01 / 10
    assert planned(fast, 140.0) == pytest.approx(0.4, rel=1e-9)
    assert planned(fast, 40.0) == 0.0                                       # [40, 50]: straight
    assert planned(fast, 195.0) == pytest.approx(0.8, rel=1e-9)             # into the arc, 0.02
    # the plan's speed, not the car's: the same car at 30 m/s on a 10 m/s plan reads 100 x kappa / 10,
    # over the window its own speed spans (0.5 s x 30 m/s = 15 m: [140, 155], kappa up to 0.011)
    slow = constant_profile(clothoid_track, 10.0)
    assert planned(slow, 140.0, vx=30.0) == pytest.approx(100.0 * 0.011 / 10.0, rel=1e-9)
    # a plan that slows into the arc: the peak is where speed^2 kappa is largest, inside the window
    s = np.linspace(0.0, clothoid_track.length, 801)
    braking = SpeedProfile.from_arrays(s, np.where(s < 150.0, 30.0, 15.0), np.zeros_like(s))
    got = planned(braking, 140.0, cparams=replace(at, plan_preview_time=2.0))  # [140, 180]
    assert got == pytest.approx(900.0 * 0.02 * (149.5 - 100.0) / 100.0 / 10.0, rel=1e-9)  # 30 m/s at 149.5 m
    # no profile: NaN, and refused where it would take part
    c = classifier(at, clothoid_track)
    assert math.isnan(candidates(c.update(on_path(clothoid_track, 140.0)))["planned_grip_utilization"])
    for reads in (replace(at, planned_grip_utilization_weight=1.0),
                  replace(at, gate_variable="planned_grip_utilization")):
        with pytest.raises(ValueError, match="no speed profile"):
            classifier(reads, clothoid_track)


def test_plan_window_lap_reads_the_whole_profiles_peak_everywhere(cp, clothoid_track):
    """plan_window lap: one value per lap, the profile's peak U_xd^2 |kappa| / (mu g), on the
    straight as in the arc; preview reads the stretch ahead (0 on the straight)."""
    fast = constant_profile(clothoid_track, 20.0)
    peak = 400.0 * 0.02 / 10.0  # the arc's kappa 0.02 at 20 m/s, mu g 10

    def planned(window, s):
        c = ConditionClassifier(replace(cp, plan_preview_time=0.5, plan_window=window), 0.02, clothoid_track,
                                fast, friction_coefficient=1.0, gravity=10.0)
        return candidates(c.update(on_path(clothoid_track, s)))["planned_grip_utilization"]

    assert planned("preview", 40.0) == 0.0
    for s in (40.0, 140.0, 195.0):
        assert planned("lap", s) == pytest.approx(peak, rel=1e-9)


def test_the_gate_multiplies_alpha_by_its_membership(cp):
    """gate_variable: alpha of Fig. 9 times the gate's membership (its own limits and direction);
    none is Fig. 9 alone, bit for bit."""
    rms = rms_of(yaw_acceleration=0.8, lateral_jerk=12.0, velocity_heading_error=0.03,
                 planned_grip_utilization=0.8)
    paper = condition_indicator(rms, cp)[0]
    assert _bits(condition_indicator(rms, replace(cp, gate_variable="none"))[0]) == _bits(paper)
    gated = replace(cp, gate_variable="planned_grip_utilization", planned_grip_utilization_limits=(0.7, 0.9))
    assert condition_indicator(rms, gated)[0] == pytest.approx(paper * 0.5)           # mu = 0.5
    closed = replace(gated, planned_grip_utilization_direction=-1, planned_grip_utilization_limits=(0.5, 0.6))
    assert condition_indicator(rms, closed)[0] == 0.0                                # 1 - 1
    opened = replace(closed, planned_grip_utilization_limits=(0.9, 1.0))
    assert condition_indicator(rms, opened)[0] == paper                              # 1 - 0
    assert paper > 0.3


def test_the_gate_laws_by_hand():
    """gate_law: and is alpha g (the product t-norm), or alpha + g - alpha g (the probabilistic
    sum): 0 and 1 of the gate are the identities / absorbing elements of each."""
    assert gated_alpha(0.2, 0.5, "or") == pytest.approx(0.6)        # 0.2 + 0.5 - 0.1
    assert gated_alpha(0.5, 0.5, "or") == pytest.approx(0.75)
    assert gated_alpha(0.3, 0.25, "or") == pytest.approx(0.475)     # 0.3 + 0.25 - 0.075
    assert gated_alpha(0.4, 0.0, "or") == 0.4 and gated_alpha(0.4, 1.0, "or") == 1.0
    assert gated_alpha(0.0, 0.7, "or") == 0.7 and gated_alpha(1.0, 0.7, "or") == 1.0
    assert gated_alpha(0.2, 0.5, "and") == pytest.approx(0.1)
    assert gated_alpha(0.4, 0.0, "and") == 0.0 and gated_alpha(0.4, 1.0, "and") == 0.4
    got = gated_alpha(np.array([0.2, 0.5, 0.0]), np.array([0.5, 0.5, 1.0]), "or")
    np.testing.assert_allclose(got, [0.6, 0.75, 1.0], rtol=0, atol=1e-15)
    a = np.random.default_rng(3).uniform(0.0, 1.0, 10000)   # the ends exactly: w = 1 is y3 whole
    assert np.all(gated_alpha(a, 1.0, "or") == 1.0) and np.all(gated_alpha(a, 0.0, "or") == a)
    with pytest.raises(ValueError, match="gate_law"):
        gated_alpha(0.2, 0.5, "xor")


def test_the_or_gate_opens_alpha_and_the_and_gate_is_todays_product(cp):
    """gate_law or: alpha + mu - alpha mu of the gate's membership; and: alpha x mu, bit for bit the
    product the gate was before the law existed; old bags read and."""
    rms = rms_of(yaw_acceleration=0.8, lateral_jerk=12.0, velocity_heading_error=0.03,
                 planned_grip_utilization=0.8)
    paper = condition_indicator(rms, cp)[0]
    gated = replace(cp, gate_variable="planned_grip_utilization", planned_grip_utilization_limits=(0.7, 0.9))
    opened = condition_indicator(rms, replace(gated, gate_law="or"))[0]
    assert opened == pytest.approx(paper + 0.5 - 0.5 * paper)
    falling = replace(gated, gate_law="or", planned_grip_utilization_direction=-1)
    assert condition_indicator(rms, replace(falling, planned_grip_utilization_limits=(0.9, 1.0)))[0] == 1.0
    assert condition_indicator(rms, replace(falling, planned_grip_utilization_limits=(0.5, 0.6)))[0] == paper
    rng = np.random.default_rng(7)
    for _ in range(500):
        plan = float(rng.uniform(0.0, 1.2))
        row = rms_of(yaw_acceleration=float(rng.uniform(0, 1.5)), lateral_jerk=float(rng.uniform(0, 15)),
                     velocity_heading_error=float(rng.uniform(0, 0.06)),
                     velocity_heading_error_rate=float(rng.uniform(0, 0.1)), planned_grip_utilization=plan)
        p = replace(gated, planned_grip_utilization_direction=int(rng.choice([-1, 1])))
        assert p.gate_law == "and"
        before = condition_indicator(row, replace(p, gate_variable="none"))[0]   # today's: alpha *= mu
        before *= membership(plan, 0.7, 0.9, p.planned_grip_utilization_direction)
        assert _bits(condition_indicator(row, p)[0]) == _bits(before)
    assert ADDED["classifier.gate_law"] == "and" and SCHEMA["classifier.gate_law"].choices == ("and", "or")
    with pytest.raises(ConfigError, match="gate_law"):
        SCHEMA["classifier.gate_law"].validate("xor")


def test_the_direction_flag_inverts_the_membership(cp):
    for value, up in ((0.0, 0.0), (1.0, 0.0), (2.0, 0.5), (3.0, 1.0), (5.0, 1.0)):
        assert membership(value, 1.0, 3.0, 1) == up
        assert membership(value, 1.0, 3.0, -1) == 1.0 - up
    # speed alone in alpha, 20 m/s between L1 15 and L2 30: mu 1/3, inverted 2/3
    only_speed = replace(cp, weights=(0.0, 0.0, 0.0, 0.0), speed_weight=1.0, speed_limits=(15.0, 30.0))
    rms = rms_of(speed=20.0)
    assert condition_indicator(rms, only_speed)[0] == pytest.approx(1.0 / 3.0)
    alpha, mem = condition_indicator(rms, replace(only_speed, speed_direction=-1))
    assert alpha == pytest.approx(2.0 / 3.0) and mem[VARIABLES.index("speed")] == pytest.approx(2.0 / 3.0)
    # through the classifier: transient at 20 m/s only when a high speed means steady
    for direction, transient in ((1, False), (-1, True)):
        c = classifier(replace(only_speed, speed_direction=direction))
        assert c.update(meas(0)).transient is transient


def test_direction_and_weights_are_checked():
    with pytest.raises(ConfigError, match=r"\+1 or -1"):
        load_scenario_params("normal", {"classifier.speed_direction": 0})
    with pytest.raises(ConfigError, match="maximum"):
        load_scenario_params("normal", {"classifier.speed_direction": 2})
    with pytest.raises(ConfigError, match="L1 < L2"):
        load_scenario_params("normal", {"classifier.preview_curvature_limits": [0.02, 0.01]})
    none = {"classifier.weights": [0.0, 0.0, 0.0, 0.0], "classifier.grip_utilization_weight": 0.0,
            "classifier.curvature_rate_weight": 0.0}
    with pytest.raises(ConfigError, match="sum to 0"):
        load_scenario_params("normal", none)
    # a classifier of candidates only is a classifier
    p = load_scenario_params("normal", {**none, "classifier.speed_weight": 1.0})
    assert shown_variables(p.classifier) == (*PAPER_VARIABLES, "speed", p.classifier.gate_variable)


def _paper_alpha(rms4, cp) -> float:
    """Today's paper classifier, as it was before the candidates: Fig. 8 on Table 1's four, Fig. 9."""
    limits = (cp.yaw_acceleration_limits, cp.lateral_jerk_limits, cp.velocity_heading_error_limits,
              cp.velocity_heading_error_rate_limits)
    mem = tuple(trapezoid_membership(v, lo, hi) for v, (lo, hi) in zip(rms4, limits))
    return sum(wi * mi for wi, mi in zip(cp.weights, mem)) / sum(cp.weights)


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def test_weight_0_leaves_alpha_bit_identical_to_the_papers_classifier(cp, clothoid_track):
    rng = np.random.default_rng(20)
    odd = (math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324)
    table1 = (cp.yaw_acceleration_limits, cp.lateral_jerk_limits, cp.velocity_heading_error_limits,
              cp.velocity_heading_error_rate_limits)
    for _ in range(3000):
        paper = [float(rng.choice([lo, hi, rng.uniform(0.0, 1.5 * hi)])) for lo, hi in table1]
        cand = [float(rng.choice(odd)) if rng.random() < 0.5 else float(rng.normal(0.0, 10.0))
                for _ in CANDIDATE_VARIABLES]
        other = replace(cp, gate_law=str(rng.choice(["and", "or"])),  # no gate: the law changes nothing
                        **{f"{v}_direction": int(rng.choice([-1, 1])) for v in CANDIDATE_VARIABLES},
                        **{f"{v}_limits": tuple(sorted(rng.uniform(0.0, 5.0, 2)))
                           for v in CANDIDATE_VARIABLES})
        alpha = condition_indicator((*paper, *cand), other)[0]
        assert _bits(alpha) == _bits(_paper_alpha(paper, cp)), (paper, cand)
    # Over a drive through the clothoid with noisy sensors: every step's alpha is the paper's of its
    # RMS, and the candidates' limits, directions, preview and mu g change none of it.
    ms = [replace(on_path(clothoid_track, 60.0 + 0.4 * k, k, ax=float(rng.normal(0, 2)),
                          ay=float(rng.normal(0, 3))),
                  yaw_rate=float(rng.normal(0, 0.05)), vy=float(rng.normal(0, 0.3))) for k in range(600)]
    c1 = classifier(cp, clothoid_track)
    c2 = classifier(replace(cp, preview_time=3.0, speed_direction=-1, lateral_acceleration_limits=(0.0, 0.1)),
                    clothoid_track, friction_coefficient=0.3, gravity=1.0)
    alphas = []
    for m in ms:
        a, b = c1.update(m), c2.update(m)
        assert _bits(a.alpha) == _bits(_paper_alpha(a.rms[:4], cp)) == _bits(b.alpha)
        assert a.rms[:4] == b.rms[:4] and a.transient == b.transient
        alphas.append(a.alpha)
    assert max(alphas) > 0.2  # the drive does move alpha
    # ... and a weight, however small, does take part (the comparison sees a candidate in alpha)
    rms = rms_of(lateral_acceleration=9.0, yaw_acceleration=0.5)
    with_candidate = replace(cp, lateral_acceleration_weight=1e-9)
    assert condition_indicator(rms, with_candidate)[0] != _paper_alpha(rms[:4], cp)


def test_the_paper_table1_variant_is_table1_with_no_candidate():
    """config/variants/paper_table1_classifier.yaml: Table 1's limits and weights, IV-B's Tb, the
    0.5 threshold, raw signals, every candidate at weight 0; today it is the shipped classifier."""
    v = overrides_from_files([PAPER_VARIANT])
    assert v["classifier.yaw_acceleration_limits"] == [0.25, 1.0]
    assert v["classifier.lateral_jerk_limits"] == [3.33, 10.0]
    assert v["classifier.velocity_heading_error_limits"] == [0.013, 0.04]
    assert v["classifier.velocity_heading_error_rate_limits"] == [0.03, 0.08]
    assert v["classifier.weights"] == [0.2, 0.2, 0.3, 0.3]
    assert (v["classifier.buffer_time"], v["classifier.rms_window"], v["classifier.transient_threshold"],
            v["classifier.measurement_filter_time_constant"]) == (0.2, 0.2, 0.5, 0.0)
    assert all(v[f"classifier.{c}_weight"] == 0.0 for c in CANDIDATE_VARIABLES)
    assert set(v) - {n for n in v if n.startswith("classifier.")} == {"mpc.switch_law",
                                                                      "mpc.switch_weight_rate"}
    assert v["mpc.switch_law"] == "hard" and v["classifier.hysteresis"] == 0.0
    assert v["mpc.switch_weight_rate"] == 0.0   # IV-B's switch: a step of the tracking error
    assert v["classifier.directions"] == [1.0, 1.0, 1.0, 1.0]
    # over the shipped config (the calibrated blend) it changes only what calibration changed
    shipped = load_scenario_params("aggressive")
    paper = shipped.with_overrides(v)
    changed = {k for k in shipped if paper[k] != shipped[k]}
    assert changed <= {"classifier.weights", "classifier.grip_utilization_weight",
                       "classifier.curvature_rate_weight", "mpc.switch_law",
                       "mpc.switch_weight_rate", "classifier.hysteresis", "classifier.directions",
                       "classifier.gate_variable",
                       "classifier.planned_grip_utilization_weight"}
    assert paper["classifier.gate_variable"] == "none"
    assert paper["mpc.switch_law"] == "hard" and tuple(paper["classifier.weights"]) == (0.2, 0.2, 0.3, 0.3)


def test_table1_directions_invert_a_paper_variables_membership(cp):
    """classifier.directions: -1 on a Table 1 variable is 1 - mu of Fig. 8, as a candidate's flag."""
    rms = rms_of(yaw_acceleration=0.625)       # halfway between L1 0.25 and L2 1.0
    one = replace(cp, weights=(1.0, 0.0, 0.0, 0.0))
    assert condition_indicator(rms, one)[0] == pytest.approx(0.5)
    rms = rms_of(yaw_acceleration=0.4)          # mu = 0.15 / 0.75 = 0.2
    assert condition_indicator(rms, one)[0] == pytest.approx(0.2)
    assert condition_indicator(rms, replace(one, directions=(-1.0, 1.0, 1.0, 1.0)))[0] == pytest.approx(0.8)
    with pytest.raises(ConfigError, match=r"\+1 or -1"):
        load_scenario_params("normal", {"classifier.directions": [1, 0, 1, 1]})


def test_switch_decision_hysteresis_band():
    from path_tracking_mpc.classifier import switch_decision

    # h = 0 is the paper's alpha >= threshold, whatever the state
    for alpha in (0.0, 0.49, 0.5, 0.51, 1.0):
        for state in (False, True):
            assert switch_decision(alpha, state, 0.5, 0.0) is (alpha >= 0.5)
    # h = 0.2: to transient at 0.6, back to steady below 0.4
    assert switch_decision(0.55, False, 0.5, 0.2) is False
    assert switch_decision(0.6, False, 0.5, 0.2) is True
    assert switch_decision(0.45, True, 0.5, 0.2) is True
    assert switch_decision(0.39, True, 0.5, 0.2) is False
    with pytest.raises(ConfigError, match="hysteresis"):
        load_scenario_params("normal", {"classifier.hysteresis": 1.0})


def test_hysteresis_holds_the_flag_through_the_classifier(cp):
    """alpha 0.45 after a transient stays transient with h = 0.2 (not with h = 0), and 0.55 from
    steady stays steady."""
    only_speed = replace(cp, weights=(0.0, 0.0, 0.0, 0.0), speed_weight=1.0, speed_limits=(10.0, 20.0))

    def run(h, speeds):
        c = classifier(replace(only_speed, hysteresis=h))
        flags = []
        for k, v in enumerate(speeds):
            flags.append(c.update(replace(meas(k), vx=v)).transient)
        return flags

    # the updates at steps 10, 20, 30 see steps 1-10, 11-20, 21-30: alpha 0.9, then 0.45, then 0.3
    speeds = [19.0] * 11 + [14.5] * 10 + [13.0] * 10
    assert run(0.0, speeds)[10::10] == [True, False, False]
    assert run(0.2, speeds)[10::10] == [True, True, False]
    rising = [15.5] * 11 + [19.0] * 10            # alpha 0.55, then 0.9
    assert run(0.0, rising)[10::10] == [True, True]
    assert run(0.2, rising)[10::10] == [False, True]
