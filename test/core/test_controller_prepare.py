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
