"""Equations (7)-(9), (13), (16), (18), (20)-(23), (6) and the QP constraints (26)-(30)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from path_tracking_mpc import tire
from path_tracking_mpc.config import MpcParams
from path_tracking_mpc.mpc import (
    BETA_SS_SOURCES, PathTrackingMPC, continuous_model, discretize_zoh, front_steering_angle,
    output_matrix, rear_tire_linearization, stability_envelope, steady_state_sideslip,
)


def test_per_tire_loads_and_stiffness(vehicle):
    # Table 2: m g b / L / 2 = 1230 * 9.81 * 1.56 / 2.6 / 2 = 3619.9 N per front tire.
    assert vehicle.front_tire_load == pytest.approx(3619.89, abs=0.01)
    assert vehicle.rear_tire_load == pytest.approx(2413.26, abs=0.01)
    assert vehicle.front_tire_stiffness == 48840.0
    axle = replace(vehicle, cornering_stiffness_convention="per_axle")
    assert axle.front_tire_stiffness == 24420.0


def test_rear_linearization_secant_passes_through_both_points(vehicle):
    ux, kappa, beta, r = 20.0, 0.02, -0.01, 0.3
    lin = rear_tire_linearization(vehicle, ux, kappa, beta, r)
    # (7) per tire: m a / L U^2 kappa / 2 = 1230 * 1.04 / 2.6 * 400 * 0.02 / 2 = 1968 N
    assert lin.steady_state_force == pytest.approx(1968.0)
    assert lin.slip == pytest.approx(beta - 1.56 * r / ux)
    # (9) evaluated at both slips reproduces both forces.
    f = lambda a: lin.force - lin.stiffness * (a - lin.slip)  # noqa: E731
    assert f(lin.slip) == pytest.approx(tire.lateral_force(lin.slip, 32887.0, 0.95, vehicle.rear_tire_load))
    assert f(lin.steady_state_slip) == pytest.approx(lin.steady_state_force, rel=1e-9)
    assert lin.stiffness > 0


def test_rear_linearization_tangent_fallback(vehicle):
    ux, kappa = 20.0, 0.01
    ss_slip = float(tire.slip_angle(vehicle.mass * 1.04 / 2.6 * ux**2 * kappa / 2, 32887.0, 0.95,
                                    vehicle.rear_tire_load))
    r = 0.2
    beta = ss_slip + 1.56 * r / ux  # current slip equals the steady-state slip: 0/0 in (8)
    lin = rear_tire_linearization(vehicle, ux, kappa, beta, r)
    assert math.isfinite(lin.stiffness)
    assert lin.stiffness == pytest.approx(tire.cornering_stiffness_at(ss_slip, 32887.0, 0.95,
                                                                      vehicle.rear_tire_load))


def test_continuous_model_matches_nonlinear_at_linearization_point(vehicle):
    ux, kappa, beta, r = 15.0, 0.015, 0.01, 0.2
    lin = rear_tire_linearization(vehicle, ux, kappa, beta, r)
    A, B, Bk, d = continuous_model(vehicle, ux, lin)
    fyf = 1500.0
    x = np.array([beta, r, 0.02, 0.3])
    xdot = A @ x + B * fyf + Bk * kappa + d
    fr = tire.lateral_force(beta - 1.56 * r / ux, 32887.0, 0.95, vehicle.rear_tire_load)
    # (1), (2), (14), (15) with two tires per axle
    assert xdot[0] == pytest.approx(2 * (fyf + fr) / (1230 * ux) - r)
    assert xdot[1] == pytest.approx(2 * (1.04 * fyf - 1.56 * fr) / 1343.1)
    assert xdot[2] == pytest.approx(r - ux * kappa)
    assert xdot[3] == pytest.approx(ux * (beta + 0.02))


def test_zoh_matches_fine_integration(vehicle):
    lin = rear_tire_linearization(vehicle, 20.0, 0.01, 0.0, 0.1)
    A, B, Bk, d = continuous_model(vehicle, 20.0, lin)
    ts = 0.02
    Ad, Bd = discretize_zoh(A, np.column_stack([B, Bk, d]), ts)
    x0, u, kap = np.array([0.01, 0.1, -0.02, 0.4]), 800.0, 0.01
    # RK4 of the affine ODE with 2000 sub-steps, independent of expm
    x = x0.copy()
    h = ts / 2000
    f = lambda z: A @ z + B * u + Bk * kap + d  # noqa: E731
    for _ in range(2000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(Ad @ x0 + Bd @ np.array([u, kap, 1.0]), x, rtol=1e-10, atol=1e-12)


def test_steady_state_sideslip_hand_value(vehicle):
    ux, kappa = 17.32, 0.02
    f_ss = 1230 * 1.04 / 2.6 * ux**2 * kappa / 2
    expected = float(tire.slip_angle(f_ss, 32887.0, 0.95, vehicle.rear_tire_load)) + 1.56 * kappa
    assert steady_state_sideslip(vehicle, ux, kappa) == pytest.approx(expected)
    assert steady_state_sideslip(vehicle, ux, 0.0) == 0.0
    # Low speed: kinematic b kappa
    assert steady_state_sideslip(vehicle, 0.1, 0.02) == pytest.approx(1.56 * 0.02, abs=1e-5)


def test_envelope_values(vehicle):
    H, G = stability_envelope(vehicle, 20.0)
    assert G[1] == pytest.approx(9.81 * 0.95 / 20.0)  # (20)
    # (22) with the rear tire's own load and stiffness: atan(3 * 0.95 * 2413.26 / 32887)
    assert G[0] == pytest.approx(math.atan(3 * 0.95 * 2413.26 / 32887.0), rel=1e-6)
    np.testing.assert_allclose(H @ np.array([0.05, 0.4, 0.3, -2.0]), [0.05 - 1.56 * 0.4 / 20, 0.4])


def test_output_matrices():
    x = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(output_matrix("original") @ x, [0.3, 0.4])
    np.testing.assert_allclose(output_matrix("beta") @ x, [0.4, 0.4])
    np.testing.assert_allclose(output_matrix("beta_ss") @ x, [0.3, 0.4])
    with pytest.raises(ValueError):
        output_matrix("y4")


def test_steering_map_inverts_front_tire(vehicle):
    ux, beta, r, fyf = 20.0, 0.01, 0.3, 2000.0
    delta = front_steering_angle(vehicle, ux, beta, r, fyf)
    alpha_f = beta + 1.04 * r / ux - delta  # (4)
    assert tire.lateral_force(alpha_f, 48840.0, 0.95, vehicle.front_tire_load) == pytest.approx(fyf)


@pytest.fixture()
def mpc(params, vehicle):
    """The paper's MPC exactly: no input-delay compensation."""
    return PathTrackingMPC(vehicle, replace(MpcParams.from_params(params), input_delay=0.0))


def test_qp_respects_force_and_slew_limits(mpc):
    # A 3 m offset asks for far more than the slew limit allows in one step.
    sol = mpc.solve(0.0, 0.0, 0.0, 3.0, 20.0, np.zeros(51), "beta")
    assert sol.solved
    f = sol.predicted_forces
    steps = np.diff(np.concatenate([[0.0], f[:mpc.nc]]))
    assert np.max(np.abs(steps)) <= mpc.force_rate_max * (1 + 1e-4)
    assert np.max(np.abs(f)) <= mpc.force_max * (1 + 1e-4)
    assert mpc.force_rate_max == pytest.approx(48840.0 * 0.8 * 0.02)
    # (29): the force is held constant after Nc.
    assert np.all(f[mpc.nc:] == f[mpc.nc - 1])
    # Offset to the left: the controller steers right (negative force).
    assert f[0] < 0


def test_qp_slack_absorbs_envelope_violation(mpc):
    # Yaw rate far beyond g mu / U: infeasible without slack, solved with it.
    sol = mpc.solve(0.0, 1.2, 0.0, 0.0, 20.0, np.zeros(51), "original")
    assert sol.solved
    assert sol.slack.max() > 0.1
    assert np.all(sol.slack >= -1e-6)


def test_prediction_is_consistent_with_discrete_model(mpc, vehicle):
    kappa = np.linspace(0.0, 0.02, 51)
    sol = mpc.solve(0.01, 0.1, 0.02, 0.2, 18.0, kappa, "beta_ss")
    lin = sol.rear
    A, B, Bk, d = continuous_model(vehicle, 18.0, lin)
    Ad, Bd = discretize_zoh(A, np.column_stack([B, Bk, d]), 0.02)
    x = sol.predicted_states[0]
    for i in range(50):
        x = Ad @ x + Bd @ np.array([sol.predicted_forces[i], kappa[i], 1.0])
        np.testing.assert_allclose(sol.predicted_states[i + 1], x, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_qp_solver_is_set_up_once(params, vehicle, backend):
    mpc = PathTrackingMPC(vehicle, replace(MpcParams.from_params(params), input_delay=0.0, qp_solver=backend))
    assert mpc._solver.name == backend
    mpc.solve(0.0, 0.0, 0.0, 0.5, 20.0, np.zeros(51), "beta")
    solver = mpc._solver
    for k in range(5):
        mpc.solve(0.0, 0.0, 0.0, 0.5 - 0.05 * k, 20.0, np.full(51, 0.01), "beta_ss")
    assert mpc._solver is solver
    assert mpc.status_counts == {"solved": 6}


def test_input_delay_compensation_starts_from_predicted_state(params, vehicle):
    mp = replace(MpcParams.from_params(params), input_delay=0.04)
    mpc = PathTrackingMPC(vehicle, mp)
    assert mpc.delay_steps == 2
    kappa = np.full(51, 0.01)
    first = mpc.solve(0.0, 0.2, 0.0, 0.3, 20.0, kappa, "beta")
    second = mpc.solve(0.005, 0.21, 0.01, 0.28, 20.0, kappa, "beta")
    # The second horizon starts where the two forces already sent (first step: the initial force
    # 0 and F1) take the measured state through the discrete model.
    lin = second.rear
    A, B, Bk, d = continuous_model(vehicle, 20.0, lin)
    Ad, Bd = discretize_zoh(A, np.column_stack([B, Bk, d]), 0.02)
    x = np.array([0.005, 0.21, 0.01, 0.28])
    for f in (0.0, first.front_force):
        x = Ad @ x + Bd @ np.array([f, 0.01, 1.0])
    np.testing.assert_allclose(second.predicted_states[0], x, rtol=1e-9, atol=1e-12)
    # (6) maps the force at the predicted state.
    assert second.steering_angle == pytest.approx(
        front_steering_angle(vehicle, 20.0, x[0], x[1], second.front_force))


def test_beta_ss_offset_of_y3(params, vehicle):
    """d3 of (17) under each reading of (13): step k held, previewed curvature, previewed
    curvature and profile speed, F_yr^ss from the measured a_y."""
    kappa = np.linspace(0.005, 0.02, 51)  # kappa_0 != 0: the step reading is not trivially 0
    speeds = np.linspace(20.0, 15.0, 51)
    a_y = 3.0
    def per_tire(f):
        return tire.slip_angle(f, vehicle.rear_tire_stiffness, vehicle.friction_coefficient,
                               vehicle.rear_tire_load)

    mab = vehicle.mass * vehicle.cg_to_front_axle / vehicle.wheelbase / 2.0
    b = vehicle.cg_to_rear_axle
    expected = {
        "step": np.full(50, per_tire(mab * 20.0**2 * kappa[0]) + b * kappa[0]),
        "curvature_preview": per_tire(mab * 20.0**2 * kappa[1:]) + b * kappa[1:],
        "profile_preview": per_tire(mab * speeds[1:]**2 * kappa[1:]) + b * kappa[1:],
        "measured_lateral_acceleration": np.full(50, per_tire(mab * a_y) + b * kappa[0]),
    }
    assert set(expected) == set(BETA_SS_SOURCES)
    for source, want in expected.items():
        mp = replace(MpcParams.from_params(params), input_delay=0.0, beta_ss_source=source)
        sol = PathTrackingMPC(vehicle, mp).solve(0.0, 0.0, 0.0, 0.0, 20.0, kappa, "beta_ss",
                                                 speed_preview=speeds, lateral_acceleration=a_y)
        np.testing.assert_allclose(sol.extras["heading_offset"], want, rtol=1e-12, err_msg=source)
    assert not np.allclose(expected["profile_preview"], expected["curvature_preview"])
    sol = PathTrackingMPC(vehicle, mp).solve(0.0, 0.0, 0.0, 0.0, 20.0, kappa, "beta")
    assert np.all(sol.extras["heading_offset"] == 0.0)


@pytest.mark.parametrize("backend,limit", [("daqp", {"daqp_max_iter": 1}), ("osqp", {"osqp_max_iter": 10})])
def test_unsolved_qp_falls_back_to_the_shifted_plan_and_is_counted(params, vehicle, backend, limit):
    mp = replace(MpcParams.from_params(params), input_delay=0.0, qp_solver=backend)
    ok = PathTrackingMPC(vehicle, mp).solve(0.0, 0.0, 0.0, 1.0, 20.0, np.zeros(51), "beta")
    assert ok.solved and ok.status == "solved"
    mpc = PathTrackingMPC(vehicle, replace(mp, **limit))
    sol = mpc.solve(0.0, 0.0, 0.0, 1.0, 20.0, np.zeros(51), "beta")
    assert not sol.solved and sol.status.startswith("fallback: ")
    # No previous plan: the last force (0) held.
    assert sol.front_force == 0.0
    assert mpc.fallbacks == 1 and mpc.status_counts == {sol.status: 1}


def test_discretization_matches_scipy_expm_to_1e12(vehicle):
    """(18) by expm_small against scipy's expm over the speeds, curvatures and slips of a lap."""
    from scipy.linalg import expm

    from path_tracking_mpc.mpc import expm_small

    worst = 0.0
    for ux in (3.0, 8.0, 15.0, 25.0, 40.0):
        for kappa in (-0.05, 0.0, 0.02, 0.1):
            for beta, r in ((0.0, 0.0), (0.05, 0.4), (-0.1, 0.9), (0.2, -1.0)):
                lin = rear_tire_linearization(vehicle, ux, kappa, beta, r)
                A, B, Bk, d = continuous_model(vehicle, ux, lin)
                inputs = np.column_stack([B * 1000.0, Bk, d])
                M = np.zeros((7, 7))
                M[:4, :4], M[:4, 4:] = A, inputs
                for ts in (0.02, 0.1):
                    ref = expm(M * ts)
                    err = np.max(np.abs(expm_small(M * ts) - ref)) / max(1.0, np.max(np.abs(ref)))
                    worst = max(worst, err)
                    assert err < 2e-13, (ux, kappa, beta, r, ts, err)
                    Ad, Bd = discretize_zoh(A, inputs, ts)
                    np.testing.assert_allclose(np.hstack([Ad, Bd]), ref[:4], rtol=0,
                                               atol=1e-12 * np.abs(ref).max())
    assert worst < 1e-12
    X = np.random.default_rng(0).normal(size=(6, 6)) * 3.0  # a large norm: several squarings
    np.testing.assert_allclose(expm_small(X), expm(X), rtol=1e-11, atol=1e-12)


def test_fallback_applies_the_shifted_previous_plan_within_the_slew_limit(params, vehicle):
    mp = replace(MpcParams.from_params(params), input_delay=0.0, qp_solver="daqp")
    mpc = PathTrackingMPC(vehicle, mp)
    first = mpc.solve(0.0, 0.0, 0.0, 2.0, 20.0, np.zeros(51), "beta")
    assert first.solved
    plan = first.predicted_forces[:mpc.nc] / mp.force_unit
    mpc._solver.settings["iter_limit"] = 1  # the next QP is not solved
    mpc._solver.reset()
    second = mpc.solve(0.0, 0.0, 0.0, 2.0, 20.0, np.zeros(51), "beta")
    assert not second.solved and mpc.fallbacks == 1
    want = np.concatenate([plan[1:], plan[-1:]])
    dfmax = mpc.force_rate_max / mp.force_unit
    want[0] = np.clip(want[0], plan[0] - dfmax, plan[0] + dfmax)
    np.testing.assert_allclose(second.predicted_forces[:mpc.nc] / mp.force_unit, want, rtol=0, atol=1e-12)
    assert np.all(second.slack == 0.0)
    # A plan beyond (30) (the limit lowered after planning) is clipped to it.
    mpc.force_max = 0.5 * abs(plan).max() * mp.force_unit
    mpc.force_rate_max = 1e9
    third = mpc.solve(0.0, 0.0, 0.0, 2.0, 20.0, np.zeros(51), "beta")
    assert np.max(np.abs(third.predicted_forces)) == pytest.approx(mpc.force_max, rel=1e-12)
