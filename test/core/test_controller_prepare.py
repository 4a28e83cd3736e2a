"""PathTrackingController.prepare: the condition-free part of a step computed ahead gives the
same command, bit for bit, as the step alone (what the DDS controller relies on)."""

from __future__ import annotations

import pytest

from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.controller import PathTrackingController
from path_tracking_mpc.studies.runner import run_closed_loop
from path_tracking_mpc.scenario import Scenario


@pytest.mark.parametrize("input_delay", [0.0, 0.04])
def test_prepare_then_step_is_step(input_delay):
    params = load_scenario_params("aggressive").with_overrides(
        {"scenario.duration": 4.0, "mpc.input_delay": input_delay})
    ref = run_closed_loop(params, mode="switched")
    scen = Scenario.from_params(params)
    plain = PathTrackingController.from_params(params, scen.track, scen.profile)
    ahead = PathTrackingController.from_params(params, scen.track, scen.profile)
    calls = {"computed": 0}
    compute = ahead.mpc.prepare

    def counting(*a):
        before = ahead.mpc._prepared
        out = compute(*a)
        calls["computed"] += ahead.mpc._prepared is not before
        return out

    ahead.mpc.prepare = counting
    for k, (m, cond) in enumerate(zip(ref.measurements, ref.conditions)):
        if k % 3:  # and every third step without it: the step must not reuse another measurement's
            ahead.prepare(m)
        a, b = ahead.step(m, cond), plain.step(m, cond)
        assert (a.steering_angle, a.acceleration, a.front_force, a.station) == (
            b.steering_angle, b.acceleration, b.front_force, b.station)
        assert (a.solution.predicted_states == b.solution.predicted_states).all()
    # computed once per measurement (in prepare), reused by the step
    assert calls["computed"] == len(ref.conditions) > 100


def test_switched_blend_passes_scale_times_alpha_as_the_y3_weight():
    """mpc.switch_law blend: the controller asks the MPC for "blend" with w = scale x alpha of the
    condition, whatever the flag; hard: y2 or y3 by the flag (IV-B)."""
    from dataclasses import replace as dc_replace

    params = load_scenario_params("normal").with_overrides(
        {"scenario.duration": 1.0, "mpc.switch_law": "blend", "mpc.blend_weight_scale": 0.6})
    ref = run_closed_loop(params, mode="switched")
    scen = Scenario.from_params(params)
    ctl = PathTrackingController.from_params(params, scen.track, scen.profile)
    seen = []
    solve = ctl.mpc.solve

    def spy(*a, **k):
        seen.append((a[6], k.get("beta_ss_weight")))
        return solve(*a, **k)

    ctl.mpc.solve = spy
    for m, cond in zip(ref.measurements[:20], ref.conditions[:20]):
        for alpha, transient in ((0.25, False), (0.9, True)):
            ctl.step(m, dc_replace(cond, alpha=alpha, transient=transient))
    assert seen and all(te == "blend" for te, _ in seen)
    assert sorted({round(w, 12) for _, w in seen}) == [0.15, 0.54]
    hard = PathTrackingController.from_params(params.with_overrides({"mpc.switch_law": "hard"}), scen.track,
                                              scen.profile)
    cmds = [hard.step(m, dc_replace(c, alpha=0.9, transient=True)) for m, c in
            zip(ref.measurements[:5], ref.conditions[:5])]
    assert {c.tracking_error for c in cmds} == {"beta_ss"}


def _condition(alpha: float, transient: bool):
    from path_tracking_mpc.classifier import Condition

    return Condition(0, alpha, transient, (), (), (), True)


def test_switch_weight_rate_ramps_w_by_rate_times_ts():
    """mpc.switch_weight_rate: w moves toward its target (hard: the flag, blend: scale x alpha) by
    at most rate x Ts per step; the first step after a reset takes the target at once; a hard
    switch on its ramp is the blend, at its ends y2 or y3 (by hand: 5 1/s x 0.02 s = 0.1)."""
    from path_tracking_mpc.controller import SwitchWeight

    params = load_scenario_params("normal")
    hard = SwitchWeight(params.with_overrides({"mpc.switch_law": "hard", "mpc.switch_weight_rate": 5.0}).mpc)
    assert hard.update(_condition(0.1, False)) == ("beta", None)
    seen = [hard.update(_condition(0.9, True)) for _ in range(11)]
    assert [te for te, _ in seen] == ["blend"] * 9 + ["beta_ss"] * 2
    assert [round(w, 12) for _, w in seen[:9]] == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    te, w = hard.update(_condition(0.2, False))
    assert te == "blend" and w == pytest.approx(0.9)
    hard.reset()
    assert hard.update(_condition(0.2, False)) == ("beta", None)   # from 0.9 it would be 0.8
    blend = SwitchWeight(params.with_overrides({"mpc.switch_law": "blend", "mpc.blend_weight_scale": 0.5,
                                                "mpc.switch_weight_rate": 2.0}).mpc)
    assert blend.update(_condition(1.0, True)) == ("blend", 0.5)
    assert blend.update(_condition(0.0, False)) == ("blend", pytest.approx(0.46))
    assert blend.update(_condition(0.94, True)) == ("blend", pytest.approx(0.47))


def test_switch_weight_rate_0_is_the_step_of_the_paper():
    """rate 0 (the shipped default): w is its target at every step, the hard switch y2 or y3 by the
    flag (IV-B) and never the blend, as before the parameter existed."""
    from path_tracking_mpc.controller import SwitchWeight, tracking_error_for

    params = load_scenario_params("normal")
    assert params.mpc.switch_weight_rate == 0.0
    hard = SwitchWeight(params.with_overrides({"mpc.switch_law": "hard"}).mpc)
    for alpha, transient in ((0.9, True), (0.1, False), (0.7, True)):
        cond = _condition(alpha, transient)
        assert hard.update(cond) == (tracking_error_for("switched", cond, "hard"), None)
    blend = SwitchWeight(params.with_overrides({"mpc.switch_law": "blend",
                                                "mpc.blend_weight_scale": 1.0}).mpc)
    assert [blend.update(_condition(a, a >= 0.5))[1] for a in (0.9, 0.1, 0.7)] == [0.9, 0.1, 0.7]
