"""One QP solver interface for the MPC, after Autoware's ``QPSolverInterface``.

The MPC hands a backend one :class:`QuadraticProgram` per step, in a fixed dense layout::

    minimize    1/2 z' P z + q' z
    subject to  lb <= z <= ub          (simple bounds, one per variable)
                lo <= A z <= up        (general rows)

and gets a :class:`QPResult` back. Backends (``mpc.qp_solver``):

* ``daqp``: DAQP, a dense dual active-set solver. The default: on the aggressive lap it solves
  each QP to the exact active-set optimum in ~0.04 ms (``ptmpc bench``), against ~0.5 ms and
  ~130 iterations of OSQP. Every step starts cold (no working set carried between steps), so
  a solution depends on its QP only.
* ``osqp``: OSQP (ADMM), the design card's solver, set up once in the fixed sparsity pattern
  of the layout and afterwards updated and warm-started with the shifted previous plan.

Both stop at an iteration bound (``mpc.daqp_max_iter``, ``mpc.osqp_max_iter``), never at a
wall-time limit, so that runs are deterministic. A result with ``solved`` False makes the
MPC fall back to its shifted previous plan (see :mod:`path_tracking_mpc.mpc`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

QP_SOLVERS = ("daqp", "osqp")
#: the status string of every successful solve, whatever the backend (metrics, bag diagnostics)
SOLVED = "solved"
#: OSQP's own success statuses
OSQP_SOLVED_STATUSES = ("solved", "solved inaccurate")
#: DAQP exit flags (https://darnstrom.github.io/daqp/parameters)
DAQP_EXIT_FLAGS = {1: SOLVED, 2: "solved soft", -1: "primal infeasible", -2: "cycling",
                   -3: "unbounded", -4: "iteration limit", -5: "nonconvex",
                   -6: "initial active set overdetermined"}


@dataclass
class QuadraticProgram:
    """Dense QP data; ``P`` is the full symmetric matrix (n, n), ``A`` is (m, n)."""

    P: np.ndarray
    q: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    A: np.ndarray
    lo: np.ndarray
    up: np.ndarray

    def copy(self) -> "QuadraticProgram":
        return QuadraticProgram(*(np.array(a, copy=True) for a in
                                  (self.P, self.q, self.lb, self.ub, self.A, self.lo, self.up)))

    def objective(self, z) -> float:
        z = np.asarray(z, dtype=float)
        return float(0.5 * z @ self.P @ z + self.q @ z)

    def max_violation(self, z) -> float:
        """Largest bound or row violation at ``z`` (0 when feasible)."""
        z = np.asarray(z, dtype=float)
        az = self.A @ z
        v = [np.max(self.lb - z, initial=0.0), np.max(z - self.ub, initial=0.0),
             np.max(self.lo - az, initial=0.0), np.max(az - self.up, initial=0.0)]
        return float(max(v))


@dataclass
class QPResult:
    x: np.ndarray | None
    status: str       # SOLVED on success, else the backend's reason
    solved: bool
    iterations: int
    solve_time: float  # s, inside the backend (update + solve)


class QPSolver(Protocol):
    """What the MPC needs of a backend."""

    name: str
    uses_warm_start: bool  # whether solve() reads warm_start (else the MPC does not build it)

    def solve(self, qp: QuadraticProgram, warm_start: np.ndarray | None = None) -> QPResult:
        """Solve ``qp``; ``warm_start`` is a primal guess (backends may ignore it)."""

    def reset(self) -> None:
        """Forget any state kept between solves."""


class DaqpSolver:
    """DAQP through its reusable ``daqp.Model`` workspace, cold-started at every solve."""

    name = "daqp"
    uses_warm_start = False

    def __init__(self, max_iter: int, primal_tol: float, dual_tol: float):
        import daqp  # on use: osqp takes ~0.5 s to import, daqp ~0.15 s; a node loads only the solver it runs

        self._daqp = daqp
        self.settings = {"iter_limit": int(max_iter), "primal_tol": float(primal_tol),
                         "dual_tol": float(dual_tol)}
        self._model = None
        self._sense = None

    def reset(self) -> None:
        self._model = None

    def solve(self, qp: QuadraticProgram, warm_start: np.ndarray | None = None) -> QPResult:
        t0 = time.perf_counter()
        bu = np.concatenate([qp.ub, qp.up])
        bl = np.concatenate([qp.lb, qp.lo])
        if self._model is None:
            self._sense = np.zeros(bu.shape[0], dtype=np.int32)
            self._model = self._daqp.Model()
            self._model.settings = self.settings
            self._model.setup(qp.P, qp.q, qp.A, bu, bl, self._sense.copy())
        else:  # an explicit all-inactive sense: no working set carried over (cold start)
            self._model.update(H=qp.P, f=qp.q, A=qp.A, bupper=bu, blower=bl, sense=self._sense.copy())
        x, _, flag, info = self._model.solve()
        flag = int(flag)
        status = DAQP_EXIT_FLAGS.get(flag) or f"daqp exit flag {flag}"
        solved = flag == 1 and x is not None and all(map(math.isfinite, x.tolist()))
        return QPResult(np.asarray(x, dtype=float) if solved else None, status, solved,
                        int(info.get("iterations", 0)), time.perf_counter() - t0)


def _csc_pattern(mask: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC matrix with the nonzero pattern of ``mask`` and the transposed mask to fill its data."""
    mask_t = np.ascontiguousarray(mask.T)
    cols, rows = np.nonzero(mask_t)  # column-major order of the original matrix
    indptr = np.zeros(mask.shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    indptr = np.cumsum(indptr)
    m = sp.csc_matrix((np.ones(len(rows)), rows.astype(np.int64), indptr), shape=mask.shape)
    return m, mask_t


class OsqpSolver:
    """OSQP in a fixed sparsity pattern: set up once, then updated and warm-started.

    OSQP takes one stacked constraint matrix, here ``[I; A]`` with bounds ``[lb; lo]``,
    ``[ub; up]``. ``p_pattern`` (upper triangle of P) and ``a_pattern`` (of A) are the
    nonzero patterns the layout guarantees at every step.
    """

    name = "osqp"
    uses_warm_start = True

    def __init__(self, p_pattern: np.ndarray, a_pattern: np.ndarray, eps_abs: float, eps_rel: float,
                 max_iter: int):
        import osqp  # on use: osqp takes ~0.5 s to import, daqp ~0.15 s; a node loads only the solver it runs

        self._osqp = osqp
        major = int(str(getattr(osqp, "__version__", "1")).split(".")[0] or 1)
        self._major = major
        # osqp 1.x renamed `polish` and made solve() take raise_error; keep 0.6 working.
        self._settings = {"verbose": False, "eps_abs": eps_abs, "eps_rel": eps_rel, "max_iter": int(max_iter),
                          ("polishing" if major >= 1 else "polish"): True,
                          ("warm_starting" if major >= 1 else "warm_start"): True}
        n = p_pattern.shape[0]
        self._p_csc, self._p_mask_t = _csc_pattern(np.triu(p_pattern))
        full = np.vstack([np.eye(n, dtype=bool), a_pattern])
        self._a_csc, self._a_mask_t = _csc_pattern(full)
        self._a_full = np.zeros(full.shape)
        self._a_full[:n] = np.eye(n)
        self._n = n
        self._solver = None

    def reset(self) -> None:
        self._solver = None

    def solve(self, qp: QuadraticProgram, warm_start: np.ndarray | None = None) -> QPResult:
        t0 = time.perf_counter()
        n = self._n
        self._a_full[n:] = qp.A
        px = qp.P.T[self._p_mask_t]
        ax = self._a_full.T[self._a_mask_t]
        lo = np.concatenate([qp.lb, qp.lo])
        up = np.concatenate([qp.ub, qp.up])
        if self._solver is None:
            self._solver = self._osqp.OSQP()
            pc, ac = self._p_csc.copy(), self._a_csc.copy()
            pc.data, ac.data = px, ax
            self._solver.setup(pc, qp.q, ac, lo, up, **self._settings)
        else:
            self._solver.update(Px=px, Ax=ax, q=qp.q, l=lo, u=up)
            if warm_start is not None:
                self._solver.warm_start(x=warm_start)
        res = self._solver.solve(raise_error=False) if self._major >= 1 else self._solver.solve()
        status = str(res.info.status)  # "solved" or "solved inaccurate" on success
        solved = status in OSQP_SOLVED_STATUSES and res.x is not None and bool(np.all(np.isfinite(res.x)))
        return QPResult(np.asarray(res.x, dtype=float) if solved else None, status, solved,
                        int(res.info.iter), time.perf_counter() - t0)


def make_qp_solver(name: str, params, p_pattern: np.ndarray, a_pattern: np.ndarray) -> QPSolver:
    """The backend ``name`` (``mpc.qp_solver``) with its settings from :class:`MpcParams`."""
    if name == "daqp":
        return DaqpSolver(params.daqp_max_iter, params.daqp_primal_tol, params.daqp_dual_tol)
    if name == "osqp":
        return OsqpSolver(p_pattern, a_pattern, params.osqp_eps_abs, params.osqp_eps_rel,
                          params.osqp_max_iter)
    raise ValueError(f"unknown QP solver {name!r}; expected one of {QP_SOLVERS}")


#: status of a QP a :class:`FailingSolver` refused
FORCED_FAILURE = "forced failure"


class FailingSolver:
    """Fault injection (``ptmpc faults``): wraps a backend and fails every QP, so the MPC's
    fallback (shifted last plan) and the controller's safe stop can be tested on the real path."""

    def __init__(self, inner: QPSolver):
        self.inner = inner
        self.name = f"failing({inner.name})"
        self.uses_warm_start = inner.uses_warm_start

    def solve(self, qp: QuadraticProgram, warm_start: np.ndarray | None = None) -> QPResult:
        return QPResult(None, FORCED_FAILURE, False, 0, 0.0)

    def reset(self) -> None:
        self.inner.reset()


def solve_dense_reference(qp: QuadraticProgram, max_iter: int = 10_000) -> QPResult:
    """DAQP's one-shot ``daqp.solve`` on ``qp`` (no workspace reuse): the reference and the floor."""
    import daqp  # on use: osqp takes ~0.5 s to import, daqp ~0.15 s; a node loads only the solver it runs

    t0 = time.perf_counter()
    x, _, flag, info = daqp.solve(qp.P, qp.q, qp.A, np.concatenate([qp.ub, qp.up]),
                                  np.concatenate([qp.lb, qp.lo]),
                                  np.zeros(qp.q.shape[0] + qp.A.shape[0], dtype=np.int32),
                                  iter_limit=max_iter)
    solved = int(flag) == 1
    return QPResult(np.asarray(x, dtype=float) if solved else None,
                    DAQP_EXIT_FLAGS.get(int(flag), f"daqp exit flag {int(flag)}"), solved,
                    int(info.get("iterations", 0)), time.perf_counter() - t0)
