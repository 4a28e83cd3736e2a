"""Each controller closes the loop on both plants; the high-speed offset test."""

import numpy as np
import pytest

from path_tracking_mpc.analysis.paper import paper_classifier_overrides
from path_tracking_mpc.classifier import VARIABLES
from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.controller import MODES
from path_tracking_mpc.metrics import fig4_metrics, table3_metrics
from path_tracking_mpc.studies.runner import run_closed_loop

# 400 m of the racing road with two corners and a curvature reversal, normal driving.
SHORT = {"scenario.window": [2600.0, 3000.0]}


@pytest.mark.parametrize("plant", ["bicycle", "double_track"])
@pytest.mark.parametrize("mode", MODES)
def test_controller_tracks_short_track(plant, mode):
    params = load_scenario_params("normal", SHORT)
    result = run_closed_loop(params, mode=mode, plant_model=plant)
    m = table3_metrics(result.trace, result.qp_status_counts)
    assert m["completed"], m
    assert result.trace.station[-1] >= 400.0
    # Normal driving (a_c = 5): every controller stays within half a metre; y2/y3 within 0.25 m.
    assert m["max_dev_m"] < (0.6 if mode == "original" else 0.25), m
    assert m["qp_status_counts"].get("solved", 0) >= 0.99 * len(result.commands)
    # The speed loop follows the profile.
    ref = np.array([c.speed_reference for c in result.commands])
    assert np.mean(np.abs(ref - result.trace.speed[:len(ref)])) < 1.0


def test_switched_uses_both_tracking_errors_when_transient():
    """The paper's hard switch (IV-B, the Table 1 variant): y3 exactly where alpha >= 0.5."""
    params = load_scenario_params("aggressive", {"scenario.window": [2750.0, 3000.0],
                                                 **paper_classifier_overrides()})
    result = run_closed_loop(params, mode="switched")
    used = {c.tracking_error for c in result.commands}
    assert used == {"beta", "beta_ss"}
    for cond, cmd in zip(result.conditions, result.commands):
        assert cmd.tracking_error == ("beta_ss" if cond.alpha >= 0.5 else "beta")


def test_switched_as_shipped_blends_by_grip_use_and_curvature_rate():
    """The shipped switched (calibrated): every MPC step the blend, the y3 weight = alpha, the mean
    of the grip ramp's membership (inverted: it falls where the grip use rises) and the curvature
    rate's (it rises in curvature transitions), and the gate, read over the lap
    (classifier.plan_window lap), closes it on a lap planned near the grip limit."""
    window = {"scenario.window": [2750.0, 3000.0]}
    grip, rate = VARIABLES.index("grip_utilization"), VARIABLES.index("curvature_rate")

    def alphas(overrides, conditions=None):
        result = run_closed_loop(load_scenario_params("aggressive", {**window, **overrides}), mode="switched")
        mpc_steps = [(c, k) for c, k in zip(result.conditions, result.commands) if k.law == "mpc"]
        assert mpc_steps and {k.tracking_error for _, k in mpc_steps} == {"blend"}
        if conditions is not None:
            conditions.extend(c for c, _ in mpc_steps)
        return np.array([c.alpha for c, _ in mpc_steps])

    conds = []
    ramp = alphas({"classifier.gate_variable": "none"}, conds)
    both = np.array([(c.memberships[grip], c.memberships[rate]) for c in conds])
    assert np.array_equal(ramp, both.mean(axis=1))          # Fig. 9's weighted mean, weights 1 and 1
    assert both[:, 0].min() < 0.2 and both[:, 0].max() > 0.8   # both ends of the grip ramp
    assert both[:, 1].min() == 0.0 and both[:, 1].max() > 0.5  # constant curvature, and a transition
    assert ramp.min() < 0.2 and ramp.max() > 0.5
    assert np.all(alphas({}) == 0.0)              # the aggressive plan (86 % of the grip) closes the gate
    # read over the 2 s preview, the same gate opens where the plan ahead is gentle
    assert alphas({"classifier.plan_window": "preview"}).max() > 0.5


def test_offset_at_30_mps_dies_out_without_yaw_oscillation():
    params = load_scenario_params("circle", {
        "scenario.track_file": "tracks/straight.csv", "scenario.max_speed": 30.0,
        "scenario.initial_speed": 30.0, "scenario.duration": 10.0})
    for mode in ("beta", "switched"):
        result = run_closed_loop(params, mode=mode, plant_model="double_track")
        tr = result.trace
        assert tr.end_reason == "completed"
        assert abs(tr.lateral_error[0]) == pytest.approx(0.5, abs=1e-6)
        late = tr.time > 6.0
        assert np.max(np.abs(tr.lateral_error[late])) < 0.02
        # Yaw-rate envelope shrinks: the last 4 s are far calmer than the first 2 s.
        early = tr.time < 2.0
        assert np.max(np.abs(tr.yaw_rate[late])) < 0.1 * np.max(np.abs(tr.yaw_rate[early]))


def test_original_keeps_a_static_error_on_the_circle():
    """Section III-B: y1 drives dpsi (not dphi) to zero, so e cannot vanish when beta != 0."""
    params = load_scenario_params("circle")
    m1 = fig4_metrics(run_closed_loop(params, mode="original", plant_model="bicycle").trace)
    m2 = fig4_metrics(run_closed_loop(params, mode="beta", plant_model="bicycle").trace)
    assert m1["completed"] and m2["completed"]
    assert m1["steady_state_error_m"] > 0.2
    assert m2["steady_state_error_m"] < 0.02


@pytest.mark.slow
def test_aggressive_lap_on_a_profile_the_car_can_drive():
    """Issue 7's targets on the default car: with the profile bounded by what the car can drive
    and a speed loop that cannot wind up, switched tracks the aggressive lap to the paper's own
    figures (RMS <= 0.11 m, max <= 0.49 m) and the speed follows within 1 m/s; original is worst.
    With the paper's a_c-only profile the same controller misses these by far."""
    params = load_scenario_params("aggressive")
    sw = table3_metrics(run_closed_loop(params, mode="switched").trace)
    orig = table3_metrics(run_closed_loop(params, mode="original").trace)
    assert sw["completed"] and orig["completed"]
    assert sw["rms_dev_m"] <= 0.11 and sw["max_dev_m"] <= 0.49, sw
    assert sw["max_speed_error_mps"] <= 1.0, sw
    assert orig["rms_dev_m"] > 2.0 * sw["rms_dev_m"]
    assert sw["max_front_utilization"] <= 1.0 + 1e-9
    paper_profile = params.with_overrides({"speed_profile.drive_limits_enabled": False})
    old = table3_metrics(run_closed_loop(paper_profile, mode="switched").trace)
    assert old["rms_dev_m"] > 2.0 * sw["rms_dev_m"] and old["max_speed_error_mps"] > 1.5, old


def test_a_track_that_starts_in_a_braking_zone(tmp_path):
    """The profile starts cruising (a = 0: the car has no brake force built up) and the jerk limit
    ramps the braking in; the car then follows its speed and the path into the first corner.
    Before, the first metre asked for full braking and the car ran 2.5 m wide."""
    f = tmp_path / "entry.csv"
    f.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                 "0,136,0,0,0.041\n1,25,136,0.041,-0.022\n2,150,161,-0.022,0\n3,80,311,0,0\n")
    params = load_scenario_params("aggressive", {"scenario.track_file": str(f),
                                                 "scenario.window": [0.0, -1.0]})
    result = run_closed_loop(params, mode="switched")
    m = table3_metrics(result.trace)
    from path_tracking_mpc.scenario import Scenario

    profile = Scenario.from_params(params).profile
    assert profile.acceleration[0] == 0.0 and profile.speed[0] > 25.0
    assert m["completed"] and m["max_dev_m"] < 0.5 and m["max_speed_error_mps"] < 1.0, m


def test_steering_commands_stay_within_the_actuator_limit(monkeypatch):
    """A car with little steering lock (0.07 rad, just above what the track needs at rest (0.067);
    the aggressive corners ask for 0.08): every command
    stays within +-vehicle.steering_angle_limit, the binding ones sit on it, and the car drives
    exactly as when only the plant clamped (the plant's actuator stops at the same angle)."""
    from path_tracking_mpc.controller import PathTrackingController

    limit = 0.07
    params = load_scenario_params("aggressive", {"scenario.window": [2750.0, 3000.0],
                                                 "vehicle.steering_angle_limit": limit})
    clamped = run_closed_loop(params, mode="switched")
    angles = np.array([c.steering_angle for c in clamped.commands])
    assert np.max(np.abs(angles)) <= limit
    assert np.sum(np.abs(angles) == limit) > 10
    monkeypatch.setattr(PathTrackingController, "step", PathTrackingController._command)
    unclamped = run_closed_loop(params, mode="switched")
    assert np.max(np.abs([c.steering_angle for c in unclamped.commands])) > limit
    assert clamped.measurements == unclamped.measurements
