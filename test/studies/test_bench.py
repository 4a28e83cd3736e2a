"""ptmpc bench's reference figures on a few captured QPs (the full bench is not run in tests)."""

import sys

import numpy as np
import pytest

from path_tracking_mpc.studies.bench import TARGETS, check_targets, qp_reference_figures


@pytest.fixture(scope="module")
def qp_log():
    from path_tracking_mpc import load_scenario_params
    from path_tracking_mpc.studies.runner import run_closed_loop

    log: list = []
    params = load_scenario_params("aggressive", {"scenario.window": [2600.0, 2700.0]})
    run_closed_loop(params, mode="switched", qp_log=log)
    assert len(log) > 50
    return log[:40]


def test_reference_figures_agree_with_the_dense_floor(qp_log):
    out = qp_reference_figures(qp_log, cvxpy_every=20)
    assert out["qp_compared"] == len(qp_log) and out["reference_unsolved"] == 0
    assert out["qp_max_abs_diff"] <= 1e-6  # our daqp backend vs one-shot daqp: the same optimum
    assert out["dense_qp_ms"]["median"] > 0
    if out["cvxpy_step_ms"]["median"] is not None:
        assert out["clarabel_tight_max_abs_diff"] <= 1e-4


def test_bench_works_without_cvxpy(qp_log, monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # import cvxpy raises ImportError
    out = qp_reference_figures(qp_log[:5])
    assert out["cvxpy_step_ms"] == {"median": None}
    assert "not installed" in out["cvxpy_note"]


def test_targets_are_checked_by_direction():
    b = {"mpc_step_ms": {"median": 0.2, "p99": 0.7, "max": 1.0}, "qp_max_abs_diff": 1e-6,
         "cvxpy_over_ours": 10.0, "ours_over_dense": None, "inprocess_lap_rtf": 40.0, "table3_wall_s": 20.0}
    t = check_targets(b)
    assert set(t) == set(TARGETS)
    assert t["mpc_step_ms.median"] and not t["mpc_step_ms.p99"] and t["mpc_step_ms.max"]
    assert not t["cvxpy_over_ours"] and t["ours_over_dense"] is None and t["inprocess_lap_rtf"]
    assert np.isfinite(b["qp_max_abs_diff"])


def test_stack_figures_of_both_shapes_of_the_stack():
    """bench --stack: the one-process-per-node laps give the unprefixed figures, the composed ones
    (``--compose``) the ``composed_`` figures, each checked against its own target."""
    from types import SimpleNamespace

    from path_tracking_mpc.studies.bench import _stack_figures, format_stack

    def result(sim, wall, startup, misses, latency, metric):
        run = {"sim_time_s": sim, "run_wall_time_s": wall, "wall_s_per_sim_s": wall / sim,
               "startup_s": startup, "scheduling": {},
               "timing": {"deadline_misses": misses, "max_latency_ms": latency, "dropped": 0}}
        return SimpleNamespace(run=run, metrics={"max_dev_m": metric, "rms_dev_m": metric,
                                                 "std_yaw_rate_radps": 1.0})

    per_node = (result(50.0, 5.0, 1.5, 0, 4.0, 0.2), result(50.0, 50.0, 1.5, 2, 30.0, 0.201))
    composed = (result(50.0, 3.5, 1.2, 0, 2.0, 0.2), result(50.0, 50.0, 1.2, 0, 3.0, 0.2))
    b = {**_stack_figures(*per_node, ""), **_stack_figures(*composed, "composed_")}
    assert b["fullstack_lap_rtf"] == 10.0 and b["composed_lap_rtf"] == pytest.approx(50.0 / 3.5)
    assert b["realtime_deadline_misses"] == 2 and b["composed_realtime_deadline_misses"] == 0
    assert b["realtime_metrics_rel_diff"] == pytest.approx(0.005)
    assert b["composed_realtime_metrics_rel_diff"] == 0.0
    assert b["composed_startup_s"] == 1.2 and "composed_fullstack_lap_rtf" not in b
    tg = check_targets(b)
    assert tg["realtime_deadline_misses"] is False and tg["composed_realtime_deadline_misses"] is True
    assert tg["composed_lap_rtf"] is True and tg["fullstack_lap_rtf"] is True
    text = format_stack(b)
    lines = {ln.split()[0]: ln for ln in text.splitlines() if ln and not ln.startswith(("DDS", "The same"))}
    assert "MISSED" in lines["realtime_deadline_misses"]
    assert "ok" in lines["composed_realtime_deadline_misses"]
    assert "composed_lap_rtf" in lines and "--compose" in text
