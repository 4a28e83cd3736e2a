"""The MPC of sections II-III: model (16)-(19), envelope (20)-(23), QP (24)-(30), (6).

State ``x = [beta, r, dpsi, e]``, input the lateral force of ONE front tire ``F_yf`` (N).
Table 2's stiffness is per tire, so (16) carries ``2 F_yf`` and ``2 C_r`` for the two tires of
an axle (see ``config/vehicle.yaml``).

QP scaling: forces enter the QP in ``force_unit`` (kN by default). With Q = diag(1000, 5) on
(rad, m) and R = 10 on kN, a 0.01 rad heading-type error, a 0.1 m deviation and a 0.1 kN force
step cost 0.1, 0.05 and 0.1: the weights of (31) are balanced. In N the rate term would be
1e6 times larger and the controller would barely steer.

The QP is condensed (decision variables: Nc forces and four envelope slacks), built in a fixed
sparsity pattern, set up once in OSQP and afterwards only updated and warm-started.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import expm

from . import tire
from .config import MpcParams, VehicleParams

TRACKING_ERRORS = ("original", "beta", "beta_ss")
#: readings of beta_ss in (13) for y3's offset d3 of (17) (``mpc.beta_ss_source``):
#: ``step`` kappa and Ux at step k, held over the horizon (the paper: "a priori", d3 constant);
#: ``curvature_preview`` kappa previewed at each horizon step, Ux of step k;
#: ``profile_preview`` kappa and the speed profile's U_xd previewed at each horizon step;
#: ``measured_lateral_acceleration`` F_yr^ss of (7) from the measured a_y instead of Ux^2 kappa.
BETA_SS_SOURCES = ("step", "curvature_preview", "profile_preview", "measured_lateral_acceleration")
SOLVED_STATUSES = ("solved", "solved inaccurate")
# osqp 1.x renamed `polish` and made solve() take raise_error; keep 0.6 (older installs) working.
_OSQP_MAJOR = int(str(getattr(osqp, "__version__", "1")).split(".")[0] or 1)
_POLISH_KEY = "polishing" if _OSQP_MAJOR >= 1 else "polish"
_WARM_KEY = "warm_starting" if _OSQP_MAJOR >= 1 else "warm_start"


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
    ss_slip = tire.slip_angle(ss_force, c_r, mu, fz_r)
    if abs(ss_slip - slip) > slip_epsilon:
        stiffness = -(ss_force - force) / (ss_slip - slip)                      # (8)
    else:
        stiffness = tire.cornering_stiffness_at(slip, c_r, mu, fz_r)
    return RearTireLinearization(force, slip, max(float(stiffness), 0.0), ss_force, float(ss_slip))


def steady_state_sideslip(v: VehicleParams, speed, curvature, lateral_acceleration=None):
    """Equation (13): beta_ss = f_tire^-1(F_yr^ss) + b kappa, with F_yr^ss of (7) per tire.

    ``speed`` and ``curvature`` may be arrays (a preview). With ``lateral_acceleration`` (m/s^2)
    F_yr^ss = m a / L a_y replaces the path's m a / L Ux^2 kappa of (7)."""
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


def discretize_zoh(A, inputs, ts: float):
    """Exact zero-order-hold discretization (18) of ``x' = A x + sum_j b_j u_j``.

    ``inputs`` is an (n, k) matrix of input columns (F_yf, kappa and the constant d as an
    input held at 1). One matrix exponential of the augmented system gives Ad and all Bd.
    """
    n, k = inputs.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n] = A
    M[:n, n:] = inputs
    E = expm(M * ts)
    return E[:n, :n], E[:n, n:]


def stability_envelope(v: VehicleParams, speed: float):
    """Equations (20)-(23): H (2x4) and G (2,) with |H x| <= G.

    Row 0: |beta - b r / Ux| <= alpha_r,sat (21)-(22); row 1: |r| <= g mu / Ux (20).
    alpha_r,sat is the Fiala saturation slip of one rear tire, arctan(3 mu Fz_r / C_r): (22)
    with the rear load m g a/L and the rear stiffness taken for the same tire(s).
    """
    alpha_sat = float(tire.saturation_slip(v.rear_tire_stiffness, v.friction_coefficient, v.rear_tire_load))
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


def front_steering_angle(v: VehicleParams, speed: float, sideslip: float, yaw_rate: float,
                         front_force: float) -> float:
    """Equation (6): delta = beta + a r / Ux - f_tire^-1(F_yf)."""
    slip = tire.slip_angle(front_force, v.front_tire_stiffness, v.friction_coefficient, v.front_tire_load)
    return sideslip + v.cg_to_front_axle * yaw_rate / speed - float(slip)


@dataclass
class MpcSolution:
    front_force: float            # F_yf* of (33), one tire (N)
    steering_angle: float         # delta of (6) (rad)
    tracking_error: str           # original | beta | beta_ss
    status: str                   # OSQP status, or "fallback" text
    solved: bool
    solve_time: float             # s, build + solve
    iterations: int
    predicted_states: np.ndarray  # (Np + 1, 4): x_0 .. x_Np
    predicted_forces: np.ndarray  # (Np,) N
    slack: np.ndarray             # (4,)
    rear: RearTireLinearization | None = None
    extras: dict = field(default_factory=dict)


class PathTrackingMPC:
    """Condensed QP (24)-(30) over Nc front forces and four slacks, solved by OSQP."""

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
        nz = self.nc + 4
        self.nz = nz
        nc = self.nc
        # Difference operator of (27): dF = D z - e1 F_prev.
        D = np.eye(nc) - np.eye(nc, k=-1)
        self._D = D
        self._DtD = D.T @ D
        # Fixed sparsity patterns.
        p_mask = np.zeros((nz, nz), dtype=bool)
        p_mask[:nc, :nc] = np.triu(np.ones((nc, nc), dtype=bool))
        p_mask[nc:, nc:] = np.eye(4, dtype=bool)
        m_rows = 2 * nc + 4 * self.ne + 4
        a_mask = np.zeros((m_rows, nz), dtype=bool)
        a_mask[:nc, :nc] = np.eye(nc, dtype=bool)
        a_mask[nc:2 * nc, :nc] = D != 0
        env = slice(2 * nc, 2 * nc + 4 * self.ne)
        a_mask[env, :nc] = True
        for j in range(4):
            a_mask[2 * nc + j:2 * nc + 4 * self.ne:4, nc + j] = True
        a_mask[-4:, nc:] = np.eye(4, dtype=bool)
        # Step-independent parts of the constraints: (30) identity, (28) difference operator,
        # slack columns of (26), slack >= 0; their bounds.
        fmax, dfmax = self.force_max / self.unit, self.force_rate_max / self.unit
        at = np.zeros((m_rows, nz))
        at[:nc, :nc] = np.eye(nc)
        at[nc:2 * nc, :nc] = D
        for j in range(4):
            at[2 * nc + j:2 * nc + 4 * self.ne:4, nc + j] = -1.0
        at[-4:, nc:] = np.eye(4)
        lo_t = np.full(m_rows, -np.inf)
        up_t = np.full(m_rows, np.inf)
        lo_t[:nc], up_t[:nc] = -fmax, fmax
        lo_t[nc:2 * nc], up_t[nc:2 * nc] = -dfmax, dfmax
        lo_t[-4:] = 0.0
        self._a_template, self._lo_template, self._up_template = at, lo_t, up_t
        self._p_mask_t = p_mask.T.copy()
        self._a_mask_t = a_mask.T.copy()
        self._m_rows = m_rows
        self._solver = None
        self.delay_steps = int(round(params.input_delay / params.sample_time))
        # Forces sent but still in the actuator (delay compensation), oldest first.
        self._force_history: list[float] = [0.0] * self.delay_steps
        self._prev_force = 0.0      # F_yf applied at the last step (N)
        self._prev_plan = None      # last optimal z, for warm start and fallback
        self.status_counts: dict[str, int] = {}

    @staticmethod
    def _csc(mask_t: np.ndarray, shape):
        cols, rows = np.nonzero(mask_t)  # column-major order of the original matrix
        indptr = np.zeros(shape[1] + 1, dtype=np.int64)
        np.add.at(indptr, cols + 1, 1)
        indptr = np.cumsum(indptr)
        data = np.ones(len(rows))
        return sp.csc_matrix((data, rows.astype(np.int64), indptr), shape=shape)

    def reset(self, front_force: float = 0.0) -> None:
        self._prev_force = float(front_force)
        self._force_history = [float(front_force)] * self.delay_steps
        self._prev_plan = None
        self.status_counts = {}
        self._solver = None

    # ----------------------------------------------------------------------------------
    def solve(self, sideslip: float, yaw_rate: float, heading_error: float, lateral_error: float,
              speed: float, curvature_preview, tracking_error: str, speed_preview=None,
              lateral_acceleration: float | None = None) -> MpcSolution:
        """One receding-horizon step; ``curvature_preview`` holds kappa at steps 0..Np.

        ``speed_preview`` (U_xd at steps 0..Np) and ``lateral_acceleration`` (measured a_y) are
        read only by the ``profile_preview`` and ``measured_lateral_acceleration`` readings of
        beta_ss (``mpc.beta_ss_source``)."""
        t0 = time.perf_counter()
        v, p = self.v, self.p
        nc, npred, ne, unit = self.nc, self.np_, self.ne, self.unit
        ux = max(float(speed), p.min_speed)
        kappa = np.asarray(curvature_preview, dtype=float)
        if kappa.shape[0] < npred + 1:
            kappa = np.concatenate([kappa, np.full(npred + 1 - kappa.shape[0], kappa[-1])])
        ux_prev = None
        if tracking_error == "beta_ss" and p.beta_ss_source == "profile_preview":
            if speed_preview is None:
                raise ValueError("beta_ss_source 'profile_preview' needs speed_preview")
            ux_prev = np.maximum(np.asarray(speed_preview, dtype=float), p.min_speed)
            if ux_prev.shape[0] < npred + 1:
                ux_prev = np.concatenate([ux_prev, np.full(npred + 1 - ux_prev.shape[0], ux_prev[-1])])
        x0 = np.array([sideslip, yaw_rate, heading_error, lateral_error], dtype=float)

        lin = rear_tire_linearization(v, ux, float(kappa[0]), sideslip, yaw_rate,
                                      p.linearization_slip_epsilon)
        A, B, Bk, d = continuous_model(v, ux, lin)
        Ad, Bd_all = discretize_zoh(A, np.column_stack([B * unit, Bk, d]), p.sample_time)
        bd, bkd, dd = Bd_all[:, 0], Bd_all[:, 1], Bd_all[:, 2]
        if self.delay_steps:
            # Input-delay compensation: the forces already sent act during the delay, so the
            # horizon starts from the state they lead to (0 delay: the paper's model as is).
            for j, f in enumerate(self._force_history):
                x0 = Ad @ x0 + bd * (f / unit) + bkd * kappa[j] + dd
            kappa = np.concatenate([kappa[self.delay_steps:], np.full(self.delay_steps, kappa[-1])])
            if ux_prev is not None:
                ux_prev = np.concatenate([ux_prev[self.delay_steps:], np.full(self.delay_steps, ux_prev[-1])])

        # Free response (z = 0) and impulse responses h_m = Ad^m bd.
        x_free = np.empty((npred + 1, 4))
        x_free[0] = x0
        h = np.empty((npred, 4))
        h[0] = bd
        for i in range(npred):
            x_free[i + 1] = Ad @ x_free[i] + bkd * kappa[i] + dd
            if i + 1 < npred:
                h[i + 1] = Ad @ h[i]
        # Gamma[r] maps z to x_{r+1}; the last force is held past Nc, constraint (29).
        gamma = np.zeros((npred, 4, nc))
        for c in range(nc - 1):
            gamma[c:, :, c] = h[:npred - c]
        gamma[nc - 1:, :, nc - 1] = np.cumsum(h, axis=0)[:npred - nc + 1]

        C = output_matrix(tracking_error)
        y_offset = np.zeros((npred, 2))
        if tracking_error == "beta_ss":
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
        psi = np.einsum("ij,rjc->ric", C, gamma).reshape(2 * npred, nc)
        y0 = (x_free[1:] @ C.T + y_offset).reshape(2 * npred)
        qdiag = np.tile([p.weight_heading, p.weight_lateral], npred)
        psi_q = psi.T * qdiag
        f_prev = self._prev_force / unit
        P = np.zeros((self.nz, self.nz))
        P[:nc, :nc] = 2.0 * (psi_q @ psi + p.weight_force_rate * self._DtD)
        P[nc:, nc:] = np.eye(4) * p.slack_quadratic_weight
        q = np.zeros(self.nz)
        q[:nc] = 2.0 * (psi_q @ y0) - 2.0 * p.weight_force_rate * f_prev * self._D[0]
        q[nc:] = p.weight_slack

        # Constraints: (30) bounds, (28) slew, (26) envelope with slacks, slacks >= 0. The constant
        # rows and bounds come from templates built once; only what depends on the step is set.
        fmax, dfmax = self.force_max / unit, self.force_rate_max / unit
        Am = self._a_template.copy()
        lo = self._lo_template.copy()
        up = self._up_template.copy()
        lo[nc] += f_prev
        up[nc] += f_prev
        H, G = stability_envelope(v, ux)
        hg = np.einsum("hj,rjc->rhc", H, gamma[:ne])  # (ne, 2, nc)
        hx = x_free[1:ne + 1] @ H.T                     # (ne, 2)
        r0 = 2 * nc
        rows = Am[r0:r0 + 4 * ne]
        rows[0::4, :nc], rows[1::4, :nc] = hg[:, 0], -hg[:, 0]
        rows[2::4, :nc], rows[3::4, :nc] = hg[:, 1], -hg[:, 1]
        if p.envelope_enabled:
            env_up = np.empty((ne, 4))
            env_up[:, 0], env_up[:, 1] = G[0] - hx[:, 0], G[0] + hx[:, 0]
            env_up[:, 2], env_up[:, 3] = G[1] - hx[:, 1], G[1] + hx[:, 1]
            up[r0:r0 + 4 * ne] = env_up.reshape(-1)

        px = P.T[self._p_mask_t]
        ax = Am.T[self._a_mask_t]
        if self._solver is None:
            self._solver = osqp.OSQP()
            Pc = self._csc(self._p_mask_t, (self.nz, self.nz))
            Pc.data = px
            Ac = self._csc(self._a_mask_t, (self._m_rows, self.nz))
            Ac.data = ax
            self._solver.setup(Pc, q, Ac, lo, up, verbose=False, eps_abs=p.osqp_eps_abs,
                               eps_rel=p.osqp_eps_rel, max_iter=p.osqp_max_iter,
                               **{_POLISH_KEY: True, _WARM_KEY: True})
        else:
            self._solver.update(Px=px, Ax=ax, q=q, l=lo, u=up)
            if self._prev_plan is not None:  # shifted previous plan as the warm start
                z_ws = np.concatenate([self._prev_plan[1:nc], self._prev_plan[nc - 1:nc],
                                       self._prev_plan[nc:]])
                self._solver.warm_start(x=z_ws)
        res = self._solver.solve(raise_error=False) if _OSQP_MAJOR >= 1 else self._solver.solve()
        status = str(res.info.status)
        solved = status in SOLVED_STATUSES and res.x is not None and np.all(np.isfinite(res.x))
        if solved:
            z = np.asarray(res.x, dtype=float)
        else:  # keep the shifted last plan; if none, hold the last force within the slew limit
            if self._prev_plan is not None:
                z = np.concatenate([self._prev_plan[1:nc], self._prev_plan[nc - 1:nc], np.zeros(4)])
            else:
                z = np.concatenate([np.full(nc, f_prev), np.zeros(4)])
            z[:nc] = np.clip(z[:nc], -fmax, fmax)
            z[0] = np.clip(z[0], f_prev - dfmax, f_prev + dfmax)
        self.status_counts[status] = self.status_counts.get(status, 0) + 1
        self._prev_plan = z
        force = float(z[0] * unit)                                           # (33)
        self._prev_force = force
        if self.delay_steps:
            self._force_history = self._force_history[1:] + [force]
        # (6) at the state the force will meet: the measured one, or the delay-predicted one.
        steering = front_steering_angle(v, ux, float(x0[0]), float(x0[1]), force)
        x_pred = np.empty((npred + 1, 4))
        x_pred[0] = x0
        x_pred[1:] = x_free[1:] + gamma @ z[:nc]
        forces = np.concatenate([z[:nc], np.full(npred - nc, z[nc - 1])]) * unit
        return MpcSolution(front_force=force, steering_angle=steering, tracking_error=tracking_error,
                           status=status, solved=bool(solved), solve_time=time.perf_counter() - t0,
                           iterations=int(res.info.iter), predicted_states=x_pred,
                           predicted_forces=forces, slack=z[nc:].copy(), rear=lin,
                           extras={"heading_offset": y_offset[:, 0]})
