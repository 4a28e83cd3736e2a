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
