"""The MPC against independently derived values: the model off its linearization point, (8) by
hand, (6) at saturation, an active (30), (28) from a nonzero previous force, (26) over the
horizon, and the optimum of (25) against a QP built here from the paper's definitions and
solved by a separate dense solver (DAQP's one-shot call).

Nothing here uses the MPC's condensing or its QP layout: the prediction is simulated step by
step, the cost and constraints are written term by term.
"""

import math
from dataclasses import replace

import daqp
import numpy as np
import pytest
from scipy.optimize import brentq

from path_tracking_mpc.config import MpcParams
from path_tracking_mpc.mpc import (
    PathTrackingMPC, continuous_model, discretize_zoh, front_steering_angle, rear_tire_linearization,
)

# Table 2 per tire (config/vehicle.yaml), written out here on purpose.
M, IZZ, A_, B_ = 1230.0, 1343.1, 1.04, 1.56
CF, CR, MU, G = 48840.0, 32887.0, 0.95, 9.81
FZF = M * G * B_ / (A_ + B_) / 2.0   # 3619.89 N
FZR = M * G * A_ / (A_ + B_) / 2.0   # 2413.26 N


def fiala(alpha, c, fz):
    """(3) term by term."""
    t = math.tan(alpha)
    if abs(alpha) < math.atan(3 * MU * fz / c):
        return -c * t + c**2 / (3 * MU * fz) * abs(t) * t - c**3 / (27 * MU**2 * fz**2) * t**3
    return -MU * fz * math.copysign(1.0, alpha)


def fiala_inverse(force, c, fz):
    """Slip of (3) for ``force`` by root finding (independent of the closed form in tire.py)."""
    sat = math.atan(3 * MU * fz / c)
    if abs(force) >= MU * fz:
        return -math.copysign(sat, force)
    return brentq(lambda a: fiala(a, c, fz) - force, -sat, sat, xtol=1e-15, rtol=1e-15)


# --- (7)-(9), (16) ------------------------------------------------------------------------

def test_secant_of_8_against_hand_values(vehicle):
    ux, kappa, beta, r = 20.0, 0.02, -0.01, 0.3
    lin = rear_tire_linearization(vehicle, ux, kappa, beta, r)
    alpha = beta - B_ * r / ux                                   # (5): -0.0334 rad
    f_ss = M * A_ / (A_ + B_) * ux**2 * kappa / 2.0              # (7) per tire: 1968 N
    alpha_ss = fiala_inverse(f_ss, CR, FZR)
    f_bar = fiala(alpha, CR, FZR)
    assert alpha == pytest.approx(-0.0334, abs=1e-12)
    assert f_ss == pytest.approx(1968.0, abs=1e-9)
    assert lin.slip == pytest.approx(alpha, abs=1e-15)
    assert lin.force == pytest.approx(f_bar, rel=1e-12)
    assert lin.steady_state_force == pytest.approx(f_ss, rel=1e-12)
    assert lin.steady_state_slip == pytest.approx(alpha_ss, abs=1e-12)
    # (8): C_r bar = -(F_ss - F_bar) / (alpha_ss - alpha_bar), the magnitude of the secant slope
    assert lin.stiffness == pytest.approx(-(f_ss - f_bar) / (alpha_ss - alpha), rel=1e-9)
    # The secant is much softer than the tangent of the unsaturated tire (C_r = 32887 N/rad) here.
    assert lin.stiffness == pytest.approx(15592.86, abs=0.01)


def test_tangent_of_8_when_the_slips_coincide(vehicle):
    ux, kappa, r = 20.0, 0.01, 0.2
    alpha_ss = fiala_inverse(M * A_ / (A_ + B_) * ux**2 * kappa / 2.0, CR, FZR)
    lin = rear_tire_linearization(vehicle, ux, kappa, alpha_ss + B_ * r / ux + 1e-6, r)
    assert abs(lin.slip - alpha_ss) < 1e-4  # 0/0 in (8): the tangent at the current slip
    h = 1e-6  # central difference of (3)
    slope = -(fiala(lin.slip + h, CR, FZR) - fiala(lin.slip - h, CR, FZR)) / (2 * h)
    assert lin.stiffness == pytest.approx(slope, rel=1e-5)


@pytest.mark.parametrize("beta,r,fyf,kappa", [(0.06, 0.1, 1500.0, 0.015), (-0.05, 0.3, -800.0, -0.01),
                                              (0.0, 0.0, 0.0, 0.0)])
def test_model_16_off_the_linearization_point(vehicle, beta, r, fyf, kappa):
    """(16) with the affine rear tire (9), evaluated at a state other than the one linearized at."""
    ux = 15.0
    lin = rear_tire_linearization(vehicle, ux, 0.015, 0.01, 0.2)  # linearized at beta=0.01, r=0.2
    A, B, Bk, d = continuous_model(vehicle, ux, lin)
    dpsi, e = 0.02, 0.3
    x = np.array([beta, r, dpsi, e])
    xdot = A @ x + B * fyf + Bk * kappa + d
    alpha = beta - B_ * r / ux
    fyr = lin.force - lin.stiffness * (alpha - lin.slip)  # (9), per tire
    # (1), (2), (14), (15), two tires per axle
    assert xdot[0] == pytest.approx(2 * (fyf + fyr) / (M * ux) - r, rel=1e-12, abs=1e-12)
    assert xdot[1] == pytest.approx(2 * (A_ * fyf - B_ * fyr) / IZZ, rel=1e-12, abs=1e-12)
    assert xdot[2] == pytest.approx(r - ux * kappa, abs=1e-15)
    assert xdot[3] == pytest.approx(ux * (beta + dpsi), abs=1e-15)
    assert abs(alpha - lin.slip) > 0.01  # off the point, where a wrong C_r bar does not cancel


# --- (6) ----------------------------------------------------------------------------------

@pytest.mark.parametrize("fyf", [2000.0, -1200.0, 3438.0])
def test_steering_6_below_saturation_hand_values(vehicle, fyf):
    ux, beta, r = 20.0, 0.01, 0.3
    want = beta + A_ * r / ux - fiala_inverse(fyf, CF, FZF)
    assert front_steering_angle(vehicle, ux, beta, r, fyf) == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize("fyf", [MU * FZF, 5000.0, -5000.0, -MU * FZF * 1.5])
def test_steering_6_at_saturation(vehicle, fyf):
    """|F_yf| >= mu Fz: the smallest slip giving the peak force, atan(3 mu Fz / C), signed."""
    ux, beta, r = 18.0, -0.02, 0.25
    sat = math.atan(3 * MU * FZF / CF)
    assert sat == pytest.approx(0.20818, abs=1e-4)
    want = beta + A_ * r / ux + math.copysign(sat, fyf)
    assert front_steering_angle(vehicle, ux, beta, r, fyf) == pytest.approx(want, abs=1e-12)


# --- the QP (24)-(30), built independently --------------------------------------------------

def independent_qp(vehicle, mp, x0, ux, kappa, tracking_error, f_prev_n, blend_weight=None):
    """The QP of (24)-(30) from the definitions: z = [F_0..F_{Nc-1} (kN), s_0..s_3].

    Prediction by stepping the discrete model of (18) once per unit input (no condensing code),
    cost (25) = sum_i Q0 y0_i^2 + Q1 y1_i^2 + R sum_k (F_k - F_{k-1})^2 + W s + rho/2 |s|^2.
    """
    nc, npred, ne = mp.control_horizon, mp.prediction_horizon, min(mp.envelope_horizon, mp.prediction_horizon)
    unit = mp.force_unit
    lin = rear_tire_linearization(vehicle, ux, kappa[0], x0[0], x0[1])
    A, B, Bk, d = continuous_model(vehicle, ux, lin)
    Ad, Bd = discretize_zoh(A, np.column_stack([B, Bk, d]), mp.sample_time)

    def simulate(forces_kn):
        x, xs = np.array(x0, float), []
        for i in range(npred):
            f = forces_kn[min(i, nc - 1)] * unit  # (29): the last force held past Nc
            x = Ad @ x + Bd @ np.array([f, kappa[i], 1.0])
            xs.append(x)
        return np.array(xs)  # x_1 .. x_Np

    base = simulate(np.zeros(nc))
    cols = np.stack([simulate(np.eye(nc)[c]) - base for c in range(nc)], axis=-1)  # (Np, 4, Nc)
    if tracking_error == "beta":
        head = base[:, 2] + base[:, 0], cols[:, 2] + cols[:, 0]
    elif tracking_error == "blend":  # (1 - w) y2 + w y3, not in the paper (mpc.switch_law blend)
        w = blend_weight
        head = base[:, 2] + (1 - w) * base[:, 0], cols[:, 2] + (1 - w) * cols[:, 0]
    else:
        head = base[:, 2].copy(), cols[:, 2]
    f_ss = M * A_ / (A_ + B_) * ux**2 * kappa[0] / 2.0
    beta_ss = fiala_inverse(f_ss, CR, FZR) + B_ * kappa[0]   # (13) at kappa_0, Ux (the "step" reading)
    if tracking_error == "beta_ss":  # y3: + beta_ss
        head = (head[0] + beta_ss, head[1])
    if tracking_error == "blend":
        head = (head[0] + blend_weight * beta_ss, head[1])
    y_const = np.stack([head[0], base[:, 3]], axis=1)                 # (Np, 2)
    y_lin = np.stack([head[1], cols[:, 3]], axis=1)                    # (Np, 2, Nc)
    q_w = np.array([mp.weight_heading, mp.weight_lateral])
    n = nc + 4
    H = np.zeros((n, n))
    f = np.zeros(n)
    for i in range(npred):
        for j in range(2):
            H[:nc, :nc] += 2 * q_w[j] * np.outer(y_lin[i, j], y_lin[i, j])
            f[:nc] += 2 * q_w[j] * y_const[i, j] * y_lin[i, j]
    fp = f_prev_n / unit
    for k in range(nc):  # R (F_k - F_{k-1})^2, F_{-1} = the previous force
        g = np.zeros(nc)
        g[k] = 1.0
        if k > 0:
            g[k - 1] = -1.0
        H[:nc, :nc] += 2 * mp.weight_force_rate * np.outer(g, g)
        if k == 0:
            f[:nc] += -2 * mp.weight_force_rate * fp * g
    H[nc:, nc:] = mp.slack_quadratic_weight * np.eye(4)
    f[nc:] = mp.weight_slack
    fmax = mp.front_force_limit_factor * MU * FZF / unit                  # (30)
    dfmax = CF * mp.steering_rate_limit * mp.sample_time / unit           # (28)
    rows, lo, up = [], [], []
    for k in range(nc):
        g = np.zeros(n)
        g[k] = 1.0
        if k > 0:
            g[k - 1] = -1.0
        rows.append(g)
        lo.append(-dfmax + (fp if k == 0 else 0.0))
        up.append(dfmax + (fp if k == 0 else 0.0))
    # (20)-(23) written out: |beta - b r / Ux| <= atan(3 mu Fz_r / C_r), |r| <= g mu / Ux
    Hx = np.array([[1.0, -B_ / ux, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    Gx = np.array([math.atan(3 * MU * FZR / CR), G * MU / ux])
    env_rows = []
    for i in range(ne):  # (26): |H x_{i+1}| <= G + slack, one slack per row type
        for j in range(2):
            for sign, s_idx in ((1.0, 2 * j), (-1.0, 2 * j + 1)):
                g = np.zeros(n)
                g[:nc] = sign * (Hx[j] @ cols[i])
                g[nc + s_idx] = -1.0
                env_rows.append(g)
                rows.append(g)
                lo.append(-np.inf)
                up.append(Gx[j] - sign * (Hx[j] @ base[i]))
    lb = np.concatenate([np.full(nc, -fmax), np.zeros(4)])
    ub = np.concatenate([np.full(nc, fmax), np.full(4, np.inf)])
    return dict(H=H, f=f, A=np.array(rows), lo=np.array(lo), up=np.array(up), lb=lb, ub=ub,
                base=base, cols=cols, Hx=Hx, Gx=Gx, fmax=fmax, dfmax=dfmax)


def solve_independent(qp):
    bu = np.concatenate([qp["ub"], qp["up"]])
    bl = np.concatenate([qp["lb"], qp["lo"]])
    x, fval, flag, _ = daqp.solve(qp["H"], qp["f"], qp["A"], bu, bl, np.zeros(bu.size, dtype=np.int32))
    assert flag == 1
    return x, fval


@pytest.fixture()
def mp(params):
    return replace(MpcParams.from_params(params), input_delay=0.0)


CASES = {
    # name: (x0, ux, kappa, tracking error, previous force N, parameter changes)
    "offset_beta": ([0.0, 0.0, 0.0, 1.5], 20.0, np.zeros(51), "beta", 0.0, {}),
    "prev_force_curve": ([0.02, 0.25, 0.01, -0.4], 18.0, np.linspace(0.01, 0.03, 51), "beta", 1800.0, {}),
    "envelope_active": ([0.05, 0.6, 0.0, 0.2], 20.0, np.full(51, 0.02), "original", 2500.0, {}),
    "force_limit": ([0.0, 0.0, 0.05, 2.0], 20.0, np.zeros(51), "original", 0.0,
                    {"front_force_limit_factor": 0.12}),
    "beta_ss_offset": ([0.03, 0.35, -0.02, 0.3], 20.0, np.linspace(0.02, 0.03, 51), "beta_ss", 1200.0, {}),
    "slew_up_from_negative": ([0.0, 0.0, 0.0, -2.5], 20.0, np.zeros(51), "beta", -1500.0, {}),
    "slacks_distinct_weights": ([0.12, 1.1, 0.0, 0.0], 20.0, np.full(51, -0.02), "original", -1000.0,
                                {"weight_slack": (2.0, 30.0, 5.0, 40.0), "slack_quadratic_weight": 50.0}),
    "other_weights": ([0.01, 0.1, -0.03, 0.6], 15.0, np.full(51, -0.01), "beta", -900.0,
                      {"weight_heading": 300.0, "weight_lateral": 20.0, "weight_force_rate": 3.0,
                       "weight_slack": (5.0, 7.0, 9.0, 11.0), "slack_quadratic_weight": 500.0}),
}


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_optimum_matches_an_independent_solve_of_25(vehicle, mp, case, backend):
    x0, ux, kappa, te, f_prev, changes = CASES[case]
    p = replace(mp, qp_solver=backend, osqp_eps_abs=1e-9, osqp_eps_rel=1e-9, osqp_max_iter=200000, **changes)
    mpc = PathTrackingMPC(vehicle, p)
    mpc.reset(front_force=f_prev)
    sol = mpc.solve(*x0, ux, kappa, te)
    assert sol.solved
    qp = independent_qp(vehicle, p, x0, ux, kappa, te, f_prev)
    z_ref, _ = solve_independent(qp)
    nc = p.control_horizon
    z = np.concatenate([sol.predicted_forces[:nc] / p.force_unit, sol.slack])
    tol = 1e-7 if backend == "daqp" else 2e-4
    np.testing.assert_allclose(z, z_ref, atol=tol, rtol=0)
    # The same cost at both: (25) by the independent definition.
    cost = lambda zz: 0.5 * zz @ qp["H"] @ zz + qp["f"] @ zz  # noqa: E731
    assert cost(z) == pytest.approx(cost(z_ref), rel=1e-6, abs=1e-6)


def test_force_limit_30_is_active(vehicle, mp):
    x0, ux, kappa, te, _, changes = CASES["force_limit"]
    p = replace(mp, **changes)
    sol = PathTrackingMPC(vehicle, p).solve(*x0, ux, kappa, te)
    fmax = 0.12 * MU * FZF  # (30): 412.7 N per tire
    assert PathTrackingMPC(vehicle, p).force_max == pytest.approx(fmax, rel=1e-12)
    assert np.max(np.abs(sol.predicted_forces)) == pytest.approx(fmax, rel=1e-9)
    at_limit = np.isclose(np.abs(sol.predicted_forces), fmax, rtol=1e-9)
    assert at_limit.sum() >= 3
    # Raised 1000x, the limit no longer binds and the plan changes.
    free = PathTrackingMPC(vehicle, replace(p, front_force_limit_factor=2.0)).solve(*x0, ux, kappa, te)
    assert np.max(np.abs(free.predicted_forces)) > 1.5 * fmax


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_slew_28_from_a_nonzero_previous_force(vehicle, mp, sign):
    mpc = PathTrackingMPC(vehicle, mp)
    mpc.reset(front_force=sign * 2000.0)
    # A big offset to the left asks for a large force the other way: the first step is slew-limited.
    sol = mpc.solve(0.0, 0.0, 0.0, sign * 3.0, 20.0, np.zeros(51), "beta")
    dfmax = CF * 0.8 * 0.02  # (28): 781.44 N per period
    assert mpc.force_rate_max == pytest.approx(dfmax)
    steps = np.diff(np.concatenate([[sign * 2000.0], sol.predicted_forces[:mp.control_horizon]]))
    assert np.max(np.abs(steps)) <= dfmax * (1 + 1e-9)
    assert sol.front_force == pytest.approx(sign * (2000.0 - dfmax), rel=1e-9)  # from F_prev, not 0


def test_envelope_26_holds_over_the_horizon(vehicle, mp):
    x0, ux, kappa, te, f_prev, _ = CASES["envelope_active"]
    mpc = PathTrackingMPC(vehicle, mp)
    mpc.reset(front_force=f_prev)
    sol = mpc.solve(*x0, ux, kappa, te)
    ne = min(mp.envelope_horizon, mp.prediction_horizon)
    alpha_sat = math.atan(3 * MU * FZR / CR)                    # (22)
    r_max = G * MU / ux                                         # (20)
    xs = sol.predicted_states[1:ne + 1]
    side = xs[:, 0] - B_ * xs[:, 1] / ux                         # (21)
    s = sol.slack
    tol = 1e-6
    assert np.all(side <= alpha_sat + s[0] + tol) and np.all(-side <= alpha_sat + s[1] + tol)
    assert np.all(xs[:, 1] <= r_max + s[2] + tol) and np.all(-xs[:, 1] <= r_max + s[3] + tol)
    # The yaw-rate row binds (the initial r = 0.6 is above g mu / U = 0.466): some step is at the
    # bound plus its slack, and without the envelope the plan is different.
    assert np.max(np.abs(xs[:, 1] - (r_max + s[2]))) > 0 and np.min(np.abs(xs[:, 1] - (r_max + s[2]))) < 1e-6
    # Both signs of both rows of (26): a state past the envelope the other way binds rows 1 and 3.
    neg = PathTrackingMPC(vehicle, mp)
    neg.reset(front_force=-f_prev)
    sol_n = neg.solve(-x0[0], -x0[1], -x0[2], -x0[3], ux, -kappa, te)
    np.testing.assert_allclose(sol_n.predicted_forces, -sol.predicted_forces, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(sol_n.slack, sol.slack[[1, 0, 3, 2]], rtol=1e-7, atol=1e-9)
    off = PathTrackingMPC(vehicle, replace(mp, envelope_enabled=False))
    off.reset(front_force=f_prev)
    assert np.max(np.abs(off.solve(*x0, ux, kappa, te).predicted_forces - sol.predicted_forces)) > 10.0


# --- the blend of y2 and y3 (not in the paper: mpc.switch_law blend) ----------------------------


@pytest.mark.parametrize("w", [0.0, 0.3, 0.8, 1.0])
def test_blend_matches_an_independent_solve_and_its_ends_are_y2_and_y3(vehicle, mp, w):
    x0, ux, kappa, f_prev = [0.03, 0.35, -0.02, 0.3], 20.0, np.linspace(0.02, 0.03, 51), 1200.0
    mpc = PathTrackingMPC(vehicle, mp)
    mpc.reset(front_force=f_prev)
    sol = mpc.solve(*x0, ux, kappa, "blend", beta_ss_weight=w)
    assert sol.solved and sol.tracking_error == "blend"
    z_ref, _ = solve_independent(independent_qp(vehicle, mp, x0, ux, kappa, "blend", f_prev, blend_weight=w))
    nc = mp.control_horizon
    np.testing.assert_allclose(np.concatenate([sol.predicted_forces[:nc] / mp.force_unit, sol.slack]), z_ref,
                               atol=1e-7, rtol=0)
    if w in (0.0, 1.0):   # the ends: y2 and y3 themselves
        ref = PathTrackingMPC(vehicle, mp)
        ref.reset(front_force=f_prev)
        end = ref.solve(*x0, ux, kappa, "beta" if w == 0.0 else "beta_ss")
        np.testing.assert_allclose(sol.predicted_forces, end.predicted_forces, atol=1e-9, rtol=0)


def test_blend_needs_a_weight_in_0_1(vehicle, mp):
    mpc = PathTrackingMPC(vehicle, mp)
    for bad in (None, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="beta_ss_weight"):
            mpc.solve(0.0, 0.0, 0.0, 0.0, 20.0, np.zeros(51), "blend", beta_ss_weight=bad)
