"""mpc.compiled: the numba kernels (path_tracking_mpc/mpc_kernels.py) give the numpy references' QP
to ~1e-13, the closed loop with them drives the same lap, and the MPC falls back to the references,
with a warning, when numba is missing."""

import math

import numpy as np
import pytest

from path_tracking_mpc import mpc as M
from path_tracking_mpc import mpc_kernels
from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.studies.runner import run_closed_loop

pytest.importorskip("numba")

TOL = 1e-12  # relative to the array's largest entry (plus 1)
QP_FIELDS = ("P", "q", "A", "lo", "up", "lb", "ub")


def close(a, b, tol=TOL):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    finite = np.isfinite(b)
    assert (np.isfinite(a) == finite).all() and (a[~finite] == b[~finite]).all()  # the same +-inf
    scale = 1.0 + np.abs(b[finite]).max(initial=0.0)
    return float(np.abs(a[finite] - b[finite]).max(initial=0.0)) <= tol * scale


def pair(overrides=None):
    params = load_scenario_params("normal", overrides)
    compiled = M.PathTrackingMPC(params.vehicle, params.with_overrides({"mpc.compiled": True}).mpc)
    reference = M.PathTrackingMPC(params.vehicle, params.with_overrides({"mpc.compiled": False}).mpc)
    assert compiled._kernels is mpc_kernels and reference._kernels is None
    return compiled, reference


def states(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        kappa = rng.normal(0.0, 0.02, 51)
        yield (rng.normal(0, 0.05), rng.normal(0, 0.3), rng.normal(0, 0.05), rng.normal(0, 0.5),
               rng.uniform(2.0, 45.0), kappa), rng.normal(0.0, 3000.0, 8), rng.normal(0, 0.01, (50, 2))


def test_expm_small_matches_the_reference_and_scipy():
    from scipy.linalg import expm

    rng = np.random.default_rng(3)
    for scale in (0.0, 0.01, 0.05, 0.4, 3.0):  # no squaring up to a norm of 1/2, then up to 7
        X = rng.normal(0.0, 1.0, (7, 7)) * scale
        assert close(mpc_kernels.expm_small(X), M.expm_small(X))
        assert close(mpc_kernels.expm_small(X), expm(X), 1e-11)
    X = np.zeros((7, 7))
    X[2, 3] = math.nan
    assert np.isnan(mpc_kernels.expm_small(X)).all()


@pytest.mark.parametrize("input_delay", [0.0, 0.04, 0.1])
def test_prepare_is_the_reference_prediction(input_delay):
    compiled, reference = pair({"mpc.input_delay": input_delay})
    assert compiled.delay_steps == round(input_delay / 0.02)
    for args, history, _ in states(40, 5):
        for m in (compiled, reference):
            m._force_history = list(history[:m.delay_steps])
            m._prepared = None
        a, b = compiled.prepare(*args), reference.prepare(*args)
        assert a[0] == b[0] and a[3] == b[3]  # Ux and the rear tire of (7)-(9): shared code
        for x, y in zip((a[1], a[2], a[4].x_free, a[4].responses, a[5], a[6]),
                        (b[1], b[2], b[4].x_free, b[4].responses, b[5], b[6])):
            assert close(x, y)
        assert close(a[4].gamma, b[4].gamma)


@pytest.mark.parametrize("envelope", [True, False])
def test_build_qp_is_the_reference_qp(envelope):
    compiled, reference = pair({"mpc.envelope_enabled": envelope})
    for args, _, offset in states(30, 7):
        for m in (compiled, reference):
            m._prepared = None
        a, b = compiled.prepare(*args), reference.prepare(*args)
        for C in (M.output_matrix("original"), M.output_matrix("beta"), M.blended_output_matrix(0.3)):
            qa = compiled.build_qp(a[4], C, offset, a[5], a[6], 0.7)
            qb = reference.build_qp(b[4], C, offset, b[5], b[6], 0.7)
            for f in QP_FIELDS:
                assert close(getattr(qa, f), getattr(qb, f)), f
            assert np.array_equal(qa.P, qa.P.T)  # DAQP reads the full symmetric P


def test_solve_gives_the_reference_force_in_every_mode():
    compiled, reference = pair()
    for i, (args, _, _) in enumerate(states(20, 11)):
        for te, w in (("original", None), ("beta", None), ("beta_ss", None), (M.BLEND, 0.4)):
            sa = compiled.solve(*args, tracking_error=te, beta_ss_weight=w)
            sb = reference.solve(*args, tracking_error=te, beta_ss_weight=w)
            assert sa.status == sb.status
            assert sa.front_force == pytest.approx(sb.front_force, rel=1e-7, abs=1e-6), (i, te)
            assert close(sa.predicted_states, sb.predicted_states, 1e-7)


def test_closed_loop_laps_agree():
    params = load_scenario_params("aggressive", {"scenario.duration": 12.0})
    runs = {c: run_closed_loop(params.with_overrides({"mpc.compiled": c}), mode="beta")
            for c in (True, False)}
    ea, eb = (np.asarray(runs[c].trace.lateral_error) for c in (True, False))
    assert ea.shape == eb.shape and ea.size > 500
    assert np.abs(ea - eb).max() < 1e-8
    assert np.abs(eb).max() > 0.01  # a lap that steers, not a straight line


def test_without_numba_the_reference_runs_with_a_warning(monkeypatch):
    monkeypatch.setattr(mpc_kernels, "AVAILABLE", False)
    params = load_scenario_params("normal")
    with pytest.warns(RuntimeWarning, match="mpc.compiled is true but numba is not importable"):
        m = M.PathTrackingMPC(params.vehicle, params.mpc)
    assert m._kernels is None
    sol = m.solve(0.0, 0.0, 0.0, 0.1, 20.0, np.zeros(51), "beta")
    assert sol.solved and sol.front_force != 0.0
