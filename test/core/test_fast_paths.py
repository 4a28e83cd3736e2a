"""The control loop's fast paths give the same bits as the general code they stand in for.

Each shortcut of the in-process loop (one array for the exponent of (18), one projection per pose,
scalar np.interp, the lazily formed predicted states) is checked here against the straightforward
computation, bit for bit (``view(int64)``: signed zeros count too).
"""

from __future__ import annotations

import numpy as np
import pytest

from path_tracking_mpc.config import as_params, load_scenario_params
from path_tracking_mpc.metrics import trace_from_measurements
from path_tracking_mpc.mpc import (
    PathTrackingMPC, PlannedStates, RearTireLinearization, continuous_model, rear_tire_linearization,
    zoh_exponent,
)
from path_tracking_mpc.scenario import Scenario
from path_tracking_mpc.speed_profile import interp_scalar


def bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


def test_zoh_exponent_is_discretize_zoh_matrix_bit_for_bit(vehicle):
    rng = np.random.default_rng(0)
    for ux in (0.5, 3.0, 17.3, 40.0, *rng.uniform(1.0, 50.0, 10)):
        for kappa in (0.0, 0.013, -0.05):
            for beta, r in ((0.0, 0.0), (0.02, 0.3), (-0.08, -0.7)):
                lin = rear_tire_linearization(vehicle, float(ux), kappa, beta, r)
                for lin in (lin, RearTireLinearization(0.0, 0.0, lin.stiffness, 0.0, 0.0)):  # f0 = 0: -0.0
                    A, B, Bk, d = continuous_model(vehicle, float(ux), lin)
                    M = np.zeros((7, 7))
                    M[:4, :4], M[:4, 4:] = A, np.column_stack([B * 1000.0, Bk, d])
                    assert (bits(zoh_exponent(vehicle, float(ux), lin, 1000.0, 0.02)) == bits(M * 0.02)).all()


def test_track_curvature_of_arrays_is_the_per_sample_formula():
    track = Scenario.from_params(load_scenario_params("aggressive")).track
    s_k = track.s_samples
    s = np.concatenate([np.linspace(-30.0, track.length + 30.0, 20001), s_k, np.nextafter(s_k, -1.0), [-0.0]])
    samples = track.to_samples()
    k, c = samples["curvature"], 0.5 * np.diff(samples["curvature"]) / np.diff(s_k)
    j = np.searchsorted(s_k, s, side="right") - 1
    ext = (j < 0) | (j >= len(s_k) - 1)
    j = np.clip(j, 0, len(s_k) - 1)
    ref = k[j] + 2.0 * np.where(ext, 0.0, c[np.minimum(j, len(s_k) - 2)]) * (s - s_k[j])
    assert (bits(track.curvature(s)) == bits(ref)).all()


def test_project_keeps_its_last_answer_and_only_that():
    track = Scenario.from_params(load_scenario_params("normal")).track
    x, y = (float(v) for v in track.position(120.0))
    first = track.project(x + 0.3, y - 0.2, s_hint=118.0)
    assert track.project(x + 0.3, y - 0.2, s_hint=118.0) is first  # the same pose and hint: kept
    other = track.project(x + 0.3, y - 0.2, s_hint=None)           # another hint: computed
    assert other is not first and other == first
    fresh = Scenario.from_params(load_scenario_params("normal")).track.project(x + 0.3, y - 0.2, s_hint=118.0)
    assert fresh == first


@pytest.mark.parametrize("scenario", ["normal", "aggressive"])
def test_scalar_interp_is_np_interp(scenario):
    prof = Scenario.from_params(load_scenario_params(scenario)).profile
    s = np.concatenate([np.linspace(-5.0, prof.s[-1] + 5.0, 30001), prof.s, np.nextafter(prof.s, -1.0)])
    for arr, f in ((prof.speed, prof.speed_at), (prof.acceleration, prof.acceleration_at)):
        got = np.array([f(float(v)) for v in s])
        assert (bits(got) == bits(np.interp(s, prof.s, arr))).all()
        assert (bits([f(v) for v in s[:50]]) == bits(f(s[:50]))).all()  # arrays: np.interp itself
    assert np.isnan(interp_scalar(float("nan"), prof.s.tolist(), prof.speed.tolist()))


def test_trace_from_the_runs_projections_is_the_projected_trace():
    from path_tracking_mpc.studies.runner import run_closed_loop

    params = load_scenario_params("circle", {"scenario.duration": 2.0})
    result = run_closed_loop(params, mode="beta")
    t = result.trace
    use = {m.stamp_ns: fr for m, fr in zip(result.measurements, zip(t.front_utilization, t.rear_utilization))}
    again = trace_from_measurements(result.measurements, Scenario.from_params(as_params(params)), use)
    for name, value in vars(result.trace).items():
        if name == "end_reason":
            assert value == again.end_reason
        else:
            assert (bits(value) == bits(getattr(again, name))).all(), name


def test_predicted_states_formed_on_read_are_the_prediction(params):
    p = as_params(params)
    mpc = PathTrackingMPC(p.vehicle, p.mpc)
    kappa = np.full(p.mpc.prediction_horizon + 1, 0.01)
    sol = mpc.solve(0.01, 0.2, 0.02, 0.3, 20.0, kappa, "beta")
    lazy = sol.__dict__["_predicted_states"]
    assert isinstance(lazy, PlannedStates)
    pred = lazy.prediction
    expected = pred.x_free.copy()
    expected[1:] += (pred.responses.take(pred.state_take) @ lazy.z_forces).reshape(-1, 4)
    assert (bits(sol.predicted_states) == bits(expected)).all()
    assert sol.predicted_states is sol.predicted_states  # formed once
    assert sol.predicted_states.shape == (p.mpc.prediction_horizon + 1, 4)
