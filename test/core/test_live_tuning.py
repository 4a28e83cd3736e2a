"""Live tuning in the core: the weights and gains change from the next step, nothing else can."""

from __future__ import annotations

import pytest

from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.controller import PathTrackingController
from path_tracking_mpc.studies.runner import run_closed_loop


@pytest.fixture(scope="module")
def setup():
    from path_tracking_mpc.scenario import Scenario

    params = load_scenario_params("circle").with_overrides({"scenario.duration": 0.2, "mpc.mode": "beta"})
    ms = run_closed_loop(params).measurements
    return params, Scenario.from_params(params), ms


def test_retune_with_the_same_values_changes_nothing(setup):
    params, sc, ms = setup
    a = PathTrackingController.from_params(params, sc.track, sc.profile)
    b = PathTrackingController.from_params(params, sc.track, sc.profile)
    for i, m in enumerate(ms):
        if i == 3:
            b.retune(params)
        ca, cb = a.step(m), b.step(m)
        assert (ca.steering_angle, ca.acceleration) == (cb.steering_angle, cb.acceleration)


def test_retune_equals_a_controller_built_with_the_new_weights_when_started_fresh(setup):
    params, sc, ms = setup
    tuned = params.with_overrides({"mpc.weight_lateral": 40.0, "speed_controller.kp": 3.0})
    a = PathTrackingController.from_params(params, sc.track, sc.profile)
    a.retune(tuned)
    b = PathTrackingController.from_params(tuned, sc.track, sc.profile)
    c = PathTrackingController.from_params(params, sc.track, sc.profile)
    for m in ms:
        ca, cb, cc = a.step(m), b.step(m), c.step(m)
        assert (ca.steering_angle, ca.acceleration) == (cb.steering_angle, cb.acceleration)
    assert ca.steering_angle != cc.steering_angle and ca.acceleration != cc.acceleration


def test_retune_refuses_what_shapes_the_qp(setup):
    params, sc, _ = setup
    a = PathTrackingController.from_params(params, sc.track, sc.profile)
    with pytest.raises(ValueError, match="prediction_horizon"):
        a.retune(params.with_overrides({"mpc.prediction_horizon": params["mpc.prediction_horizon"] + 1}))


def test_tunable_names_are_schema_parameters():
    from path_tracking_mpc.config import SCHEMA
    from path_tracking_mpc.mpc import TUNABLE_FIELDS
    from path_tracking_mpc.ros.params import NODE_TUNABLE, TUNABLE

    assert TUNABLE <= set(SCHEMA)
    assert {f"mpc.{f}" for f in TUNABLE_FIELDS} == {n for n in TUNABLE if n.startswith("mpc.")}
    assert all(names <= TUNABLE for names in NODE_TUNABLE.values())
