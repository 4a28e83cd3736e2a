"""The MPC of sections II-III: model (16)-(19), envelope (20)-(23), QP (24)-(30), (6).

State ``x = [beta, r, dpsi, e]``, input the lateral force of ONE front tire ``F_yf`` (N).
Table 2's stiffness is per tire, so (16) carries ``2 F_yf`` and ``2 C_r`` for the two tires of
an axle (see ``config/vehicle.yaml``).

QP scaling: forces enter the QP in ``force_unit`` (kN by default). With Q = diag(1000, 5) on
(rad, m) and R = 10 on kN, a 0.01 rad heading-type error, a 0.1 m deviation and a 0.1 kN force
step cost 0.1, 0.05 and 0.1: the weights of (31) are balanced. In N the rate term would be
1e6 times larger and the controller would barely steer.

The QP is condensed (decision variables: Nc forces and four envelope slacks). Per step:
linearize the rear tire (7)-(9), discretize (16) by (18), :func:`condense` the prediction over
Np steps, fill the QP of (24)-(30) into the fixed :class:`QpLayout`, and solve it with the
backend of ``mpc.qp_solver`` (:mod:`path_tracking_mpc.qp_solvers`).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, fields, replace

import numpy as np

from . import tire
from .config import MpcParams, VehicleParams
from .qp_solvers import FailingSolver, QPResult, QuadraticProgram, make_qp_solver

TRACKING_ERRORS = ("original", "beta", "beta_ss")
#: not in the paper: y2 and y3 mixed by a weight w in [0, 1] (``mpc.switch_law`` ``blend``):
#: [dpsi + (1 - w) beta + w beta_ss, e], w = 0 is y2 and w = 1 is y3 (:func:`blended_output_matrix`)
BLEND = "blend"
#: readings of beta_ss in (13) for y3's offset d3 of (17) (``mpc.beta_ss_source``):
#: ``step`` kappa and Ux at step k, held over the horizon (the paper: "a priori", d3 constant);
#: ``curvature_preview`` kappa previewed at each horizon step, Ux of step k;
#: ``profile_preview`` kappa and the speed profile's U_xd previewed at each horizon step;
#: ``measured_lateral_acceleration`` F_yr^ss of (7) from the measured a_y instead of Ux^2 kappa.
BETA_SS_SOURCES = ("step", "curvature_preview", "profile_preview", "measured_lateral_acceleration")
#: prefix of the status of a step whose QP was not solved (the shifted previous plan is applied)
FALLBACK = "fallback"
#: the MpcParams a running controller may change (:meth:`PathTrackingMPC.retune`): the weights of (31)
TUNABLE_FIELDS = ("weight_heading", "weight_lateral", "weight_force_rate", "weight_slack")


@dataclass(frozen=True)
class RearTireLinearization:
    """Affine rear tire of (7)-(9), per tire: F_yr = force - stiffness (alpha_r - slip)."""

    force: float               # F_r bar (N), Fiala at the current rear slip
    slip: float                # alpha_r bar (rad), current rear slip by (5)
    stiffness: float           # C_r bar (N/rad), secant slope of (8), >= 0
    steady_state_force: float  # F_r,ss of (7) per tire (N)
    steady_state_slip: float   # alpha_r,ss, the inverse tire of F_r,ss (rad)


def rear_tire_linearization(v: VehicleParams, speed: float, curvature: float, sideslip: float,
                            yaw_rate: float, slip_epsilon: float = 1e-4) -> RearTireLinearization:
    """Equations (7)-(8): the secant from the current rear slip to the steady-state one.

    (8) is 0/0 when the two slips coincide; then the local tangent of (3) is used.
    The paper writes (8) as ``(F_ss - F)/(a_ss - a)``, which with the sign of (3) is negative;
    (9) subtracts it, so the stiffness here is that slope's magnitude (>= 0 since (3) is
    monotone).
    """
    c_r, mu, fz_r = v.rear_tire_stiffness, v.friction_coefficient, v.rear_tire_load
    slip = sideslip - v.cg_to_rear_axle * yaw_rate / speed                      # (5)
    force = tire.lateral_force_scalar(slip, c_r, mu, fz_r)
    ss_force = v.mass * v.cg_to_front_axle / v.wheelbase * speed**2 * curvature / 2.0  # (7), per tire
    ss_slip = tire.slip_angle_scalar(ss_force, c_r, mu, fz_r)
    if abs(ss_slip - slip) > slip_epsilon:
        stiffness = -(ss_force - force) / (ss_slip - slip)                      # (8)
    else:
        stiffness = tire.cornering_stiffness_scalar(slip, c_r, mu, fz_r)
    return RearTireLinearization(force, slip, max(float(stiffness), 0.0), ss_force, float(ss_slip))


def steady_state_sideslip(v: VehicleParams, speed, curvature, lateral_acceleration=None):
    """Equation (13): beta_ss = f_tire^-1(F_yr^ss) + b kappa, with F_yr^ss of (7) per tire.

    ``speed`` and ``curvature`` may be arrays (a preview). With ``lateral_acceleration`` (m/s^2)
    F_yr^ss = m a / L a_y replaces the path's m a / L Ux^2 kappa of (7)."""
    if isinstance(speed, float) and isinstance(curvature, float):  # one step: scalar math
        a_y = speed**2 * curvature if lateral_acceleration is None else float(lateral_acceleration)
        ss_force = v.mass * v.cg_to_front_axle / v.wheelbase * a_y / 2.0
        slip = tire.slip_angle_scalar(ss_force, v.rear_tire_stiffness, v.friction_coefficient,
                                      v.rear_tire_load)
        return slip + v.cg_to_rear_axle * curvature
    curvature = np.asarray(curvature, dtype=float)
    speed = np.asarray(speed, dtype=float)
    a_y = speed**2 * curvature if lateral_acceleration is None else lateral_acceleration
    ss_force = v.mass * v.cg_to_front_axle / v.wheelbase * a_y / 2.0
    slip = tire.slip_angle(ss_force, v.rear_tire_stiffness, v.friction_coefficient, v.rear_tire_load)
    return slip + v.cg_to_rear_axle * curvature


def continuous_model(v: VehicleParams, speed: float, lin: RearTireLinearization):
    """Equation (16): returns A (4x4), B_Fyf (4,), B_kappa (4,), d (4,), force in N."""
    m, izz, a, b, ux = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, speed
    c = lin.stiffness
    f0 = lin.force + c * lin.slip  # F_r bar + C_r bar alpha_r bar
    A = np.array([
        [-2.0 * c / (m * ux), 2.0 * c * b / (m * ux**2) - 1.0, 0.0, 0.0],
        [2.0 * c * b / izz, -2.0 * c * b**2 / (izz * ux), 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [ux, 0.0, ux, 0.0],
    ])
    B = np.array([2.0 / (m * ux), 2.0 * a / izz, 0.0, 0.0])
    Bk = np.array([0.0, 0.0, -ux, 0.0])
    d = np.array([2.0 * f0 / (m * ux), -2.0 * b * f0 / izz, 0.0, 0.0])
    return A, B, Bk, d


#: The per-step products below call np.dot, not @: for these small float64 operands both end in
#: the same BLAS routine (gemm, gemv or dot) with the same data, and np.dot skips the generalized
#: ufunc machinery of @ (a third less time per call; the closed-loop runs stay bit for bit equal).
_dot = np.dot

#: Taylor coefficients 1/k!, k = 0..15, as 4 blocks of 4 for Paterson-Stockmeyer in expm_small
_TAYLOR = np.array([[1.0 / math.factorial(4 * b + j) for j in range(4)] for b in range(4)])


def expm_small(X: np.ndarray) -> np.ndarray:
    """exp(X) of a small dense matrix: scaling and squaring with a degree-15 Taylor polynomial.

    X is scaled by 2^-s to a 1-norm <= 1/2 (bounded by sqrt(n) times the Frobenius norm),
    where the Taylor remainder is below 0.5^16/16! < 1e-18, then squared s times. Agrees with
    ``scipy.linalg.expm`` to 1e-12 (test_mpc_equations) in about a third of its time on the
    7x7 matrix of (18), in numpy alone.
    """
    n = X.shape[0]
    flat = X.reshape(-1)
    norm = math.sqrt(n * float(_dot(flat, flat)))  # >= the 1-norm (Cauchy-Schwarz per column)
    if not math.isfinite(norm):
        return np.full((n, n), np.nan)
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    W = _powers_template(n).copy()  # I, X, X^2, X^3
    if s:
        X = np.multiply(X, 0.5 ** s, out=W[1])
    else:
        W[1] = X
    _dot(X, X, out=W[2])
    _dot(W[2], X, out=W[3])
    X4 = _dot(W[3], X)
    b0, b1, b2, b3 = _dot(_TAYLOR, W.reshape(4, n * n)).reshape(4, n, n)  # sum_j X^j / (4b + j)!
    E = b0 + _dot(X4, b1 + _dot(X4, b2 + _dot(X4, b3)))
    for _ in range(s):
        E = _dot(E, E)
    return E


_POWERS: dict[int, np.ndarray] = {}


def _powers_template(n: int) -> np.ndarray:
    """(4, n, n) with the identity in front: expm_small's X^0..X^3, copied and filled per call."""
    w = _POWERS.get(n)
    if w is None:
        w = _POWERS[n] = np.zeros((4, n, n))
        w[0] = np.eye(n)
    return w


def discretize_zoh(A, inputs, ts: float):
    """Exact zero-order-hold discretization (18) of ``x' = A x + sum_j b_j u_j``.

    ``inputs`` is an (n, k) matrix of input columns (F_yf, kappa and the constant d as an
    input held at 1). One matrix exponential of the augmented system gives Ad and all Bd.
    """
    n, k = inputs.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n] = A
    M[:n, n:] = inputs
    E = expm_small(M * ts)
    return E[:n, :n], E[:n, n:]


def zoh_exponent(v: VehicleParams, speed: float, lin: RearTireLinearization, force_unit: float,
                 ts: float) -> np.ndarray:
    """``M ts``, the matrix :func:`discretize_zoh` exponentiates, for (16) with the inputs
    [B_Fyf force_unit, B_kappa, d]: the floats of ``continuous_model`` and ``discretize_zoh``
    (same products, same order), written into one (7, 7) array instead of eight small ones
    (the MPC's per-step path; test_fast_paths checks it bit for bit)."""
    m, izz, a, b, ux = v.mass, v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle, speed
    c = lin.stiffness
    f0 = lin.force + c * lin.slip  # F_r bar + C_r bar alpha_r bar
    #      beta, r, dpsi, e of A                                    | B_Fyf | B_kappa | d
    return np.array([
        [(-2.0 * c / (m * ux)) * ts, (2.0 * c * b / (m * ux**2) - 1.0) * ts, 0.0, 0.0,
         ((2.0 / (m * ux)) * force_unit) * ts, 0.0, (2.0 * f0 / (m * ux)) * ts],
        [(2.0 * c * b / izz) * ts, (-2.0 * c * b**2 / (izz * ux)) * ts, 0.0, 0.0,
         ((2.0 * a / izz) * force_unit) * ts, 0.0, (-2.0 * b * f0 / izz) * ts],
        [0.0, 1.0 * ts, 0.0, 0.0, 0.0, -ux * ts, 0.0],
        [ux * ts, 0.0, ux * ts, 0.0, 0.0, 0.0, 0.0],
        [0.0] * 7,
        [0.0] * 7,
        [0.0] * 7,
    ])


def stability_envelope(v: VehicleParams, speed: float, alpha_sat: float | None = None):
    """Equations (20)-(23): H (2x4) and G (2,) with |H x| <= G.

    Row 0: |beta - b r / Ux| <= alpha_r,sat (21)-(22); row 1: |r| <= g mu / Ux (20).
    alpha_r,sat is the Fiala saturation slip of one rear tire, arctan(3 mu Fz_r / C_r): (22)
    with the rear load m g a/L and the rear stiffness taken for the same tire(s). It depends
    on the vehicle only; ``alpha_sat`` passes it in precomputed.
    """
    if alpha_sat is None:
        alpha_sat = float(tire.saturation_slip(v.rear_tire_stiffness, v.friction_coefficient,
                                               v.rear_tire_load))
    r_max = v.gravity * v.friction_coefficient / speed
    H = np.array([[1.0, -v.cg_to_rear_axle / speed, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return H, np.array([alpha_sat, r_max])


def output_matrix(tracking_error: str):
    """C of (17): y1 = [dpsi, e], y2 = [dpsi + beta, e], y3 = [dpsi, e] + [beta_ss, 0]."""
    if tracking_error == "beta":
        return np.array([[1.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    if tracking_error in ("original", "beta_ss"):
        return np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    raise ValueError(f"unknown tracking error {tracking_error!r}; expected one of {TRACKING_ERRORS}")


def blended_output_matrix(beta_ss_weight: float):
    """C of the blend: (1 - w) C2 + w C3 of (17), whose offset is w d3 (beta_ss of (13))."""
    w = float(beta_ss_weight)
    return np.array([[1.0 - w, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def front_steering_angle(v: VehicleParams, speed: float, sideslip: float, yaw_rate: float,
                         front_force: float) -> float:
    """Equation (6): delta = beta + a r / Ux - f_tire^-1(F_yf)."""
    slip = tire.slip_angle_scalar(front_force, v.front_tire_stiffness, v.friction_coefficient,
                                  v.front_tire_load)
    return sideslip + v.cg_to_front_axle * yaw_rate / speed - slip


@dataclass
class MpcSolution:
    front_force: float            # F_yf* of (33), one tire (N)
    steering_angle: float         # delta of (6) (rad)
    tracking_error: str           # original | beta | beta_ss
    status: str                   # "solved" (or OSQP's "solved inaccurate"), else "fallback: <reason>"
    solved: bool
    solve_time: float             # s, build + solve (extras["qp_solve_time"]: the backend alone)
    iterations: int
    predicted_states: np.ndarray  # (Np + 1, 4): x_0 .. x_Np
    predicted_forces: np.ndarray  # (Np,) N
    slack: np.ndarray             # (4,)
    rear: RearTireLinearization | None = None
    extras: dict = field(default_factory=dict)


class PlannedStates:
    """The predicted states of a solved step, formed on first read: x_free + gamma z (29) is a
    gather and a product the closed loop itself never uses (the controller node publishes it)."""

    __slots__ = ("prediction", "z_forces")

    def __init__(self, prediction: "Prediction", z_forces: np.ndarray):
        self.prediction, self.z_forces = prediction, z_forces

    def __call__(self) -> np.ndarray:
        return self.prediction.states(self.z_forces)


def _get_predicted_states(sol: MpcSolution) -> np.ndarray:
    x = sol.__dict__["_predicted_states"]
    if isinstance(x, PlannedStates):
        x = sol.__dict__["_predicted_states"] = x()
    return x


def _set_predicted_states(sol: MpcSolution, x) -> None:
    sol.__dict__["_predicted_states"] = x


# MpcSolution.predicted_states takes an array or a PlannedStates (read: always the array)
MpcSolution.predicted_states = property(_get_predicted_states, _set_predicted_states,
                                        doc="(Np + 1, 4): x_0 .. x_Np")


def _gather_index(control_horizon: int, prediction_horizon: int) -> np.ndarray:
    """Index (Np, Nc) into [h_0..h_{Np-1}, s_0..s_{Np-1}, 0] that places each response in gamma.

    Column c < Nc-1 of gamma[r] is the impulse response h_{r-c} = Ad^{r-c} bd (0 for r < c);
    the last column is the step response s_{r-Nc+1} = sum_{m <= r-Nc+1} h_m, the last force
    held past Nc by (29).
    """
    nc, npred = control_horizon, prediction_horizon
    r = np.arange(npred)[:, None]
    c = np.arange(nc)[None, :]
    idx = np.where(r >= c, r - c, 2 * npred)
    idx[:, nc - 1] = np.where(r[:, 0] >= nc - 1, npred + r[:, 0] - (nc - 1), 2 * npred)
    return idx


class QpLayout:
    """Where the variables and rows of the condensed QP (24)-(30) live.

    Variables ``z`` (``nz = Nc + 4``): ``forces`` F_yf at k..k+Nc-1 in force_unit (the last one
    is held to Np by (29)), then ``slacks``, one per envelope row type of (26). Simple bounds
    on ``z``: (30) on the forces, slack >= 0. General rows: ``slew`` (28), ``Nc`` rows of the
    difference operator, then ``envelope`` (26), four rows per constrained step i = 1..Ne:
    ``+H0 x_i - s0``, ``-H0 x_i - s1``, ``+H1 x_i - s2``, ``-H1 x_i - s3`` (H of (20)-(23)).

    It also owns the gathers from the condensed responses (:class:`Prediction`) to the QP:
    with ``O = [C; H]`` and ``R = responses @ O.T`` (2 Np + 1, 4), ``take(R, output_take)``
    is d y / d z_forces transposed (Nc, 2 Np) for the cost and ``take(R, envelope_take) *
    envelope_sign`` the force columns of the envelope rows.
    """

    n_slack = 4

    def __init__(self, control_horizon: int, prediction_horizon: int, envelope_horizon: int):
        nc, npred, ne = int(control_horizon), int(prediction_horizon), int(envelope_horizon)
        self.nc, self.np_, self.ne = nc, npred, ne
        self.nz = nc + self.n_slack
        self.forces = slice(0, nc)
        self.slacks = slice(nc, self.nz)
        self.slew = slice(0, nc)
        self.envelope = slice(nc, nc + 4 * ne)
        self.m = nc + 4 * ne
        #: difference operator of (27): dF = D z_forces - e1 F_prev
        self.D = np.eye(nc) - np.eye(nc, k=-1)
        #: (Np, Nc) into responses: column c of gamma[r] (see _gather_index)
        self.gather = _gather_index(nc, npred)
        g = self.gather
        # gamma as (4 Np, Nc): [4 r + j, c] = responses[gather[r, c], j]
        self.state_take = (4 * g[:, None, :] + np.arange(4)[None, :, None]).reshape(4 * npred, nc)
        # psi^T[c, 2 r + j] = R[gather[r, c], j], output j of C (0: heading-type, 1: e)
        self.output_take = (4 * g.T[:, :, None] + np.arange(2)).reshape(nc, 2 * npred)
        # envelope row (i, j, sign): sign * R[gather[i, c], 2 + j]
        env = 4 * g[:ne, None, None, :] + 2 + np.arange(2)[None, :, None, None] + np.zeros((1, 1, 2, 1), int)
        self.envelope_take = env.reshape(4 * ne, nc)
        self.envelope_sign = np.tile([[1.0], [-1.0]], (2 * ne, 1))

    def envelope_rows(self, a: np.ndarray) -> np.ndarray:
        """View of the envelope rows of ``a`` (rows first) as (Ne, output j, sign, ...)."""
        return a[self.envelope].reshape(self.ne, 2, 2, *a.shape[1:])

    def p_pattern(self) -> np.ndarray:
        """Nonzeros of P at every step: the dense force block and the diagonal slack block."""
        mask = np.zeros((self.nz, self.nz), dtype=bool)
        mask[self.forces, self.forces] = True
        mask[self.slacks, self.slacks] = np.eye(self.n_slack, dtype=bool)
        return mask

    def a_pattern(self) -> np.ndarray:
        """Nonzeros of the general rows at every step."""
        mask = np.zeros((self.m, self.nz), dtype=bool)
        mask[self.slew, self.forces] = self.D != 0
        mask[self.envelope, self.forces] = True
        env = self.envelope_rows(mask)
        for j in range(2):
            for sign in range(2):
                env[:, j, sign, self.nc + 2 * j + sign] = True
        return mask


@dataclass
class Prediction:
    """The condensed prediction over Np steps: x_{r+1} = x_free[r + 1] + gamma[r] @ z_forces.

    ``gamma`` (Np, 4, Nc) is not stored: its columns are the impulse responses h_m = Ad^m bd
    and, in the last column, the step response (the last force held past Nc, (29)); both are
    kept once in ``responses`` and placed by ``index`` (see :func:`_gather_index`).
    """

    x_free: np.ndarray      # (Np + 1, 4): x_0 .. x_Np with all forces 0
    responses: np.ndarray   # (2 Np + 1, 4): h_0 .. h_{Np-1}, s_0 .. s_{Np-1}, 0
    index: np.ndarray       # (Np, Nc) into responses
    state_take: np.ndarray  # (4 Np, Nc) flat into responses: gamma as (4 Np, Nc)

    @property
    def gamma(self) -> np.ndarray:
        """d x_{r+1} / d z_forces, (Np, 4, Nc)."""
        return self.responses[self.index].transpose(0, 2, 1)

    def outputs(self, out: np.ndarray) -> np.ndarray:
        """d (out x_{r+1}) / d z_forces as (Np, Nc, rows of out): one product, then one gather."""
        return (self.responses @ out.T)[self.index]

    def states(self, z_forces: np.ndarray) -> np.ndarray:
        """x_0 .. x_Np under the forces ``z_forces`` (force_unit)."""
        x = self.x_free.copy()
        x[1:] += _dot(self.responses.take(self.state_take), z_forces).reshape(-1, 4)
        return x


_ZERO_ROW = np.zeros((1, 4))  # the response of no force, last in Prediction.responses


def condense(Ad: np.ndarray, bd: np.ndarray, bkd: np.ndarray, dd: np.ndarray, x0: np.ndarray,
             kappa: np.ndarray, control_horizon: int, prediction_horizon: int,
             layout: "QpLayout | None" = None) -> Prediction:
    """Stack the discrete model x_{i+1} = Ad x_i + bd F_i + bkd kappa_i + dd of (18) over Np steps.

    Three responses are propagated at once: the free response (kappa and d, from x0), the
    impulse response of a force at step 0 and its step response. Each is the prefix sum
    y_i = sum_{j <= i} Ad^(i-j) u_j, done by doubling (log2 Np batched products with
    Ad, Ad^2, Ad^4, ...) instead of Np sequential ones. ``layout`` (a :class:`QpLayout` of
    the same horizons) passes the gather indices precomputed.
    """
    nc, npred = control_horizon, prediction_horizon
    # u[i] rows: [free-response input, impulse input, step input] at step i (row vectors).
    u = np.zeros((npred, 3, 4))
    np.add(np.multiply.outer(kappa[:npred], bkd), dd, out=u[:, 0])  # kappa_i bkd + dd
    u[0, 0] += _dot(Ad, x0)
    u[0, 1] = bd
    u[:, 2] = bd
    rows = u.reshape(-1, 4)  # a view: step i's three inputs are rows 3 i .. 3 i + 2
    power_t, shift = Ad.T, 1
    while shift < npred:  # after this pass u[i] = sum over i - 2 shift < j <= i of Ad^(i-j) u[j]
        rows[3 * shift:] += _dot(rows[:-3 * shift], power_t)
        shift *= 2
        if shift < npred:
            power_t = _dot(power_t, power_t)
    x_free = np.concatenate((x0[None], u[:, 0]))
    responses = np.concatenate((u[:, 1], u[:, 2], _ZERO_ROW))
    if layout is None:
        layout = QpLayout(nc, npred, 0)
    return Prediction(x_free, responses, layout.gather, layout.state_take)


def _compiled_kernels(wanted: bool):
    """:mod:`.mpc_kernels` for ``mpc.compiled``, compiled (or loaded from numba's cache) now and
    not in the first step; None when not wanted, or (with a warning) when numba is missing."""
    if not wanted:
        return None
    from . import mpc_kernels  # optional numba (extra "fast"): imported only when compiled is asked for

    if not mpc_kernels.AVAILABLE:
        warnings.warn(f"mpc.compiled is true but numba is not importable ({mpc_kernels.IMPORT_ERROR}): "
                      "the MPC runs its numpy references (the same QP, ~0.1 ms slower per step); "
                      "`pip install numba` (extra \"fast\") to compile it", RuntimeWarning, stacklevel=3)
        return None
    return mpc_kernels


class PathTrackingMPC:
    """Condensed QP (24)-(30) over Nc front forces and four slacks (backend: ``mpc.qp_solver``)."""

    def __init__(self, vehicle: VehicleParams, params: MpcParams):
        self.v = vehicle
        self.p = params
        self.nc, self.np_ = params.control_horizon, params.prediction_horizon
        self.ne = min(params.envelope_horizon, self.np_)
        self.unit = params.force_unit
        v = vehicle
        # (30): the friction-limited force of one front tire.
        self.force_max = params.front_force_limit_factor * v.friction_coefficient * v.front_tire_load
        # (28): the force change the steering actuator can deliver in one period.
        self.force_rate_max = v.front_tire_stiffness * params.steering_rate_limit * params.sample_time
        self.layout = lay = QpLayout(self.nc, self.np_, self.ne)
        self.nz = lay.nz
        nc, fmax, dfmax = self.nc, self.force_max / self.unit, self.force_rate_max / self.unit
        # Everything that depends on the parameters only, built once (the weights: per retune).
        self._set_cost(params)
        # Simple bounds: (30) on the forces, slacks >= 0.
        self._lb = np.concatenate([np.full(nc, -fmax), np.zeros(lay.n_slack)])
        self._ub = np.concatenate([np.full(nc, fmax), np.full(lay.n_slack, np.inf)])
        # General rows: (28) difference operator, slack columns of (26); their bounds.
        a = np.zeros((lay.m, lay.nz))
        a[lay.slew, lay.forces] = lay.D
        env = lay.envelope_rows(a)
        for j in range(2):
            for sign in range(2):
                env[:, j, sign, nc + 2 * j + sign] = -1.0
        self._a_template = a
        self._lo_template = np.full(lay.m, -np.inf)
        self._up_template = np.full(lay.m, np.inf)
        self._lo_template[lay.slew], self._up_template[lay.slew] = -dfmax, dfmax
        self._outputs = {e: output_matrix(e) for e in TRACKING_ERRORS}
        self._alpha_sat = float(tire.saturation_slip(v.rear_tire_stiffness, v.friction_coefficient,
                                                     v.rear_tire_load))
        self._held_forces = np.minimum(np.arange(self.np_), nc - 1)  # z index of F at each step
        self._solver = make_qp_solver(params.qp_solver, params, lay.p_pattern(), lay.a_pattern())
        self.delay_steps = int(round(params.input_delay / params.sample_time))
        # Forces sent but still in the actuator (delay compensation), oldest first.
        self._force_history: list[float] = [0.0] * self.delay_steps
        self._prev_force = 0.0      # F_yf applied at the last step (N)
        self._prev_plan = None      # last z (optimal or fallback), for warm start and fallback
        self.status_counts: dict[str, int] = {}
        self._prepared = None       # (inputs, result) of the last prepare()
        #: set to a list to keep every step's (QuadraticProgram, QPResult), e.g. for ``ptmpc bench``
        self.qp_log: list | None = None
        self._kernels = _compiled_kernels(params.compiled)
        if self._kernels is not None:
            self._warm_up_kernels()

    @property
    def compiled(self) -> bool:
        """Whether the per-step prediction and QP fill run compiled (mpc.compiled and numba)."""
        return self._kernels is not None

    def _warm_up_kernels(self) -> None:
        """Call each compiled kernel once with this MPC's shapes and types: numba compiles (or loads
        its cache) here, at construction, not inside the first 20 ms step."""
        k, npred = self._kernels, self.np_
        E = k.expm_small(np.zeros((7, 7)))
        _, _, x_free, responses = k.predict(E, np.zeros(4), np.zeros(npred + 1), np.zeros(self.delay_steps),
                                            npred)
        pred = Prediction(x_free, responses, self.layout.gather, self.layout.state_take)
        H, G = stability_envelope(self.v, max(self.p.min_speed, 1.0), self._alpha_sat)
        self.build_qp(pred, self._outputs["beta"], np.zeros((npred, 2)), H, G, 0.0)

    def _set_cost(self, params: MpcParams) -> None:
        """Cost (25): the constant part of P (rate weight R of (27), quadratic slack weight), the
        slack weights W and the diagonal of Q over the horizon."""
        lay = self.layout
        p_const = np.zeros((lay.nz, lay.nz))
        p_const[lay.forces, lay.forces] = 2.0 * params.weight_force_rate * (lay.D.T @ lay.D)
        p_const[lay.slacks, lay.slacks] = np.eye(lay.n_slack) * params.slack_quadratic_weight
        self._p_const = p_const
        self._q_slack = np.asarray(params.weight_slack, dtype=float)
        self._qdiag = np.tile([params.weight_heading, params.weight_lateral], self.np_)

    def retune(self, params: MpcParams) -> None:
        """Take new weights Q, R, W (:data:`TUNABLE_FIELDS`) from the next :meth:`solve` on; the
        state (warm start, last force) is kept. Every other field shapes the QP or the timing:
        a change there raises ValueError."""
        same = replace(params, **{f: getattr(self.p, f) for f in TUNABLE_FIELDS})
        if same != self.p:
            changed = [f.name for f in fields(MpcParams) if getattr(same, f.name) != getattr(self.p, f.name)]
            raise ValueError(f"only the weights can change at run time, not {changed}")
        self.p = params
        self._prepared = None
        self._set_cost(params)

    @property
    def fallbacks(self) -> int:
        """Steps since the last reset whose QP was not solved (the shifted last plan was applied)."""
        return sum(n for s, n in self.status_counts.items() if s.startswith(FALLBACK))

    def reset(self, front_force: float = 0.0) -> None:
        self._prepared = None
        self._prev_force = float(front_force)
        self._force_history = [float(front_force)] * self.delay_steps
        self._prev_plan = None
        self.status_counts = {}
        self._solver.reset()

    def fail_every_qp(self, on: bool = True) -> None:
        """Fault injection: from now on every QP fails (:class:`~.qp_solvers.FailingSolver`), or
        the backend works again."""
        if on and not isinstance(self._solver, FailingSolver):
            self._solver = FailingSolver(self._solver)
        elif not on and isinstance(self._solver, FailingSolver):
            self._solver = self._solver.inner

    def reset_plan(self) -> None:
        """Forget the previous force and plan (another law steered this step): the next QP's
        (27)-(28) start from zero force, with no warm start; the status counts are kept."""
        self._prev_force = 0.0
        self._force_history = [0.0] * self.delay_steps
        self._prev_plan = None

    # ----------------------------------------------------------------------------------
    def build_qp(self, pred: Prediction, C: np.ndarray, y_offset: np.ndarray, H: np.ndarray,
                 G: np.ndarray, f_prev: float) -> QuadraticProgram:
        """The QP of (24)-(30) in the layout, from the condensed prediction; ``f_prev`` in force_unit.

        Cost (25): sum_i ||C x_i + offset_i||_Q^2 + R dF^2 + slack terms; (28) slew rows with the
        previous force in the first row; (26) envelope rows over Ne steps with slacks.
        """
        p, lay = self.p, self.layout
        if self._kernels is not None:  # mpc.compiled: the same numbers, compiled (mpc_kernels.fill_qp)
            P, q, A, lo, up = self._kernels.fill_qp(
                pred.responses, pred.x_free, C, H, G, y_offset, float(f_prev), float(p.weight_force_rate),
                bool(p.envelope_enabled), self._p_const, self._qdiag, self._q_slack, self._a_template,
                self._lo_template, self._up_template, lay.output_take, lay.envelope_take,
                lay.envelope_sign, lay.envelope.start)
            return QuadraticProgram(P, q, self._lb, self._ub, A, lo, up)
        npred, ne = self.np_, self.ne
        R = _dot(pred.responses, np.concatenate((C, H)).T)  # (2 Np + 1, 4): C rows, then H rows
        psi_t = R.take(lay.output_take)                    # d y / d z_forces, transposed (Nc, 2 Np)
        y0 = (_dot(pred.x_free[1:], C.T) + y_offset).reshape(2 * npred)
        psi_q = psi_t * self._qdiag
        P = self._p_const.copy()
        P[lay.forces, lay.forces] += 2.0 * _dot(psi_q, psi_t.T)
        q = np.concatenate((2.0 * _dot(psi_q, y0), self._q_slack))  # forces, then slacks
        q[0] -= 2.0 * p.weight_force_rate * f_prev
        A = self._a_template.copy()
        lo = self._lo_template.copy()
        up = self._up_template.copy()
        lo[0] += f_prev
        up[0] += f_prev
        np.multiply(R.take(lay.envelope_take), lay.envelope_sign, out=A[lay.envelope, lay.forces])
        if p.envelope_enabled:
            hx = _dot(pred.x_free[1:ne + 1], H.T)              # (ne, 2)
            env_up = up[lay.envelope].reshape(ne, 2, 2)      # lay.envelope_rows(up)
            env_up[:, :, 0] = G - hx
            env_up[:, :, 1] = G + hx
        return QuadraticProgram(P, q, self._lb, self._ub, A, lo, up)

    def _fallback_plan(self, f_prev: float) -> np.ndarray:
        """The shifted last plan; if none, the last force held; within (28) and (30)."""
        nc = self.nc
        fmax, dfmax = self.force_max / self.unit, self.force_rate_max / self.unit
        if self._prev_plan is not None:
            z = np.concatenate([self._prev_plan[1:nc], self._prev_plan[nc - 1:nc], np.zeros(4)])
        else:
            z = np.concatenate([np.full(nc, f_prev), np.zeros(4)])
        z[:nc] = np.clip(z[:nc], -fmax, fmax)
        z[0] = np.clip(z[0], f_prev - dfmax, f_prev + dfmax)
        return z

    def prepare(self, sideslip: float, yaw_rate: float, heading_error: float, lateral_error: float,
                speed: float, curvature_preview):
        """The part of :meth:`solve` that does not depend on the tracking error: the affine rear
        tire (7)-(9) at the measured state, the model (1)-(5), its ZOH discretization, the input
        delay, the condensed prediction and the envelope (20)-(23). Returns ``(ux, kappa, x0,
        lin, pred, H, G)``.

        Kept for the next call with the same inputs and force history, so a node can compute it
        while the condition (which picks y1, y2 or y3) is still on its way; :meth:`solve` then
        takes it as is. The floats are the same either way."""
        v, p = self.v, self.p
        npred, unit = self.np_, self.unit
        kappa = np.asarray(curvature_preview, dtype=float)
        key = (float(sideslip), float(yaw_rate), float(heading_error), float(lateral_error), float(speed),
               kappa.tobytes(), tuple(self._force_history))
        if self._prepared is not None and self._prepared[0] == key:
            return self._prepared[1]
        ux = max(float(speed), p.min_speed)
        if kappa.shape[0] < npred + 1:
            kappa = np.concatenate([kappa, np.full(npred + 1 - kappa.shape[0], kappa[-1])])
        x0 = np.array([sideslip, yaw_rate, heading_error, lateral_error], dtype=float)
        lin = rear_tire_linearization(v, ux, float(kappa[0]), sideslip, yaw_rate,
                                      p.linearization_slip_epsilon)
        pred, x0, kappa = self._predict(zoh_exponent(v, ux, lin, unit, p.sample_time), x0, kappa)
        H, G = stability_envelope(v, ux, self._alpha_sat)
        out = (ux, kappa, x0, lin, pred, H, G)
        self._prepared = (key, out)
        return out

    def _predict(self, exponent: np.ndarray, x0: np.ndarray, kappa: np.ndarray):
        """(18) over the horizon from ``exponent`` (M Ts of :func:`zoh_exponent`): the input delay,
        then :func:`condense`; returns ``(pred, x0, kappa)``, the horizon's start state and preview."""
        npred, unit = self.np_, self.unit
        k = self._kernels
        if k is not None:  # mpc.compiled: the same steps as below, compiled (mpc_kernels)
            delayed = np.array(self._force_history, dtype=float) / unit
            x0, kappa, x_free, responses = k.predict(k.expm_small(exponent), x0, np.ascontiguousarray(kappa),
                                                     delayed, npred)
            return Prediction(x_free, responses, self.layout.gather, self.layout.state_take), x0, kappa
        # (16) discretized by (18): discretize_zoh(continuous_model(...)) with one array built
        E = expm_small(exponent)
        Ad = E[:4, :4]
        bd, bkd, dd = E[:4, 4:].T.copy()  # the three input columns, each contiguous
        if self.delay_steps:
            # Input-delay compensation: the forces already sent act during the delay, so the
            # horizon starts from the state they lead to (0 delay: the paper's model as is).
            # x0 <- Ad x0 + bd f + bkd kappa_j + dd, the sums per element in that order
            cols = tuple(zip(bd.tolist(), bkd.tolist(), dd.tolist()))
            for j, f in enumerate(self._force_history):
                fu, kj = f / unit, float(kappa[j])
                x0 = np.array([ax + b_ * fu + bk * kj + d_ for ax, (b_, bk, d_) in
                               zip(_dot(Ad, x0).tolist(), cols)])
            d = self.delay_steps
            shifted = np.empty_like(kappa)  # the preview from the step the horizon starts at
            shifted[:-d] = kappa[d:]
            shifted[-d:] = kappa[-1]
            kappa = shifted
        return condense(Ad, bd, bkd, dd, x0, kappa, self.nc, npred, self.layout), x0, kappa

    def solve(self, sideslip: float, yaw_rate: float, heading_error: float, lateral_error: float,
              speed: float, curvature_preview, tracking_error: str, speed_preview=None,
              lateral_acceleration: float | None = None, beta_ss_weight: float | None = None) -> MpcSolution:
        """One receding-horizon step; ``curvature_preview`` holds kappa at steps 0..Np.

        ``tracking_error`` :data:`BLEND` mixes y2 and y3 with ``beta_ss_weight`` w in [0, 1]
        (:func:`blended_output_matrix`, offset w d3); the others ignore it.

        ``speed_preview`` (U_xd at steps 0..Np) and ``lateral_acceleration`` (measured a_y) are
        read only by the ``profile_preview`` and ``measured_lateral_acceleration`` readings of
        beta_ss (``mpc.beta_ss_source``)."""
        t0 = time.perf_counter()
        v, p = self.v, self.p
        nc, npred, unit = self.nc, self.np_, self.unit
        ux, kappa, x0, lin, pred, H, G = self.prepare(sideslip, yaw_rate, heading_error, lateral_error, speed,
                                                      curvature_preview)
        ux_prev = None
        uses_ss = tracking_error == "beta_ss" or tracking_error == BLEND
        if tracking_error == BLEND and not (beta_ss_weight is not None and 0.0 <= beta_ss_weight <= 1.0):
            raise ValueError(f"tracking error 'blend' needs a beta_ss_weight in [0, 1], "
                             f"got {beta_ss_weight!r}")
        if uses_ss and p.beta_ss_source == "profile_preview":
            if speed_preview is None:
                raise ValueError("beta_ss_source 'profile_preview' needs speed_preview")
            ux_prev = np.maximum(np.asarray(speed_preview, dtype=float), p.min_speed)
            if ux_prev.shape[0] < npred + 1:
                ux_prev = np.concatenate([ux_prev, np.full(npred + 1 - ux_prev.shape[0], ux_prev[-1])])
            if self.delay_steps:
                ux_prev = np.concatenate([ux_prev[self.delay_steps:], np.full(self.delay_steps, ux_prev[-1])])
        C = self._outputs.get(tracking_error)
        if tracking_error == BLEND:
            C = blended_output_matrix(beta_ss_weight)
        elif C is None:
            C = output_matrix(tracking_error)  # raises, naming the known ones
        y_offset = np.zeros((npred, 2))
        if uses_ss:
            # d3 of (17): beta_ss of (13) "a priori" from kappa and Ux at step k, constant over the
            # horizon as in (17) (``step``, the default); the other readings: BETA_SS_SOURCES.
            src = p.beta_ss_source
            if src == "step":
                y_offset[:, 0] = steady_state_sideslip(v, ux, kappa[0])
            elif src == "curvature_preview":
                y_offset[:, 0] = steady_state_sideslip(v, ux, kappa[1:npred + 1])
            elif src == "profile_preview":
                y_offset[:, 0] = steady_state_sideslip(v, ux_prev[1:npred + 1], kappa[1:npred + 1])
            elif src == "measured_lateral_acceleration":
                if lateral_acceleration is None:
                    raise ValueError("beta_ss_source 'measured_lateral_acceleration' needs the measured a_y")
                y_offset[:, 0] = steady_state_sideslip(v, ux, kappa[0], float(lateral_acceleration))
            else:  # validated by the schema
                raise ValueError(f"unknown beta_ss_source {src!r}; expected one of {BETA_SS_SOURCES}")
            if tracking_error == BLEND:
                y_offset[:, 0] *= beta_ss_weight
        f_prev = self._prev_force / unit
        qp = self.build_qp(pred, C, y_offset, H, G, f_prev)
        warm = None
        if self._prev_plan is not None and self._solver.uses_warm_start:  # the shifted previous plan
            warm = np.concatenate([self._prev_plan[1:nc], self._prev_plan[nc - 1:nc], self._prev_plan[nc:]])
        res: QPResult = self._solver.solve(qp, warm)
        if self.qp_log is not None:
            self.qp_log.append((qp, res))
        if res.solved:
            z, status = res.x, res.status
        else:  # keep the shifted last plan; if none, hold the last force within the slew limit
            z, status = self._fallback_plan(f_prev), f"{FALLBACK}: {res.status}"
        self.status_counts[status] = self.status_counts.get(status, 0) + 1
        self._prev_plan = z
        force = float(z[0] * unit)                                           # (33)
        self._prev_force = force
        if self.delay_steps:
            self._force_history = self._force_history[1:] + [force]
        # (6) at the state the force will meet: the measured one, or the delay-predicted one.
        steering = front_steering_angle(v, ux, float(x0[0]), float(x0[1]), force)
        x_pred = PlannedStates(pred, z[:nc])  # pred.states(z[:nc]) when read
        forces = z.take(self._held_forces) * unit                         # (29)
        return MpcSolution(front_force=force, steering_angle=steering, tracking_error=tracking_error,
                           status=status, solved=bool(res.solved), solve_time=time.perf_counter() - t0,
                           iterations=res.iterations, predicted_states=x_pred,
                           predicted_forces=forces, slack=z[nc:].copy(), rear=lin,
                           extras={"heading_offset": y_offset[:, 0], "qp_solve_time": res.solve_time})
