"""The baseline steering laws (kapania, pure_pursuit, stanley): each law against hand-checked
values, both laps in closed loop, and the same floats on the ROS 2 stack as in process."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def params():
    from path_tracking_mpc.config import load_scenario_params

    return load_scenario_params("normal")


def _straight():
    from path_tracking_mpc.track import FrenetTracker, Track

    n = 401
    s = np.linspace(0.0, 200.0, n)
    track = Track.from_samples(s=s, x=s.copy(), y=np.zeros(n), heading=np.zeros(n), curvature=np.zeros(n))
    return track, FrenetTracker(track)


def _m(**kw):
    from path_tracking_mpc.measurement import Measurement

    base = dict(stamp_ns=0, x=50.0, y=0.0, yaw=0.0, vx=10.0, vy=0.0, yaw_rate=0.0, ax=0.0, ay=0.0,
                steering_angle=0.0)
    return Measurement(**{**base, **kw})


def test_kapania_feedforward_is_the_linear_understeer_steer_on_gentle_curves(params):
    """In the tires' linear range the inverted Fiala model gives delta_ffw = L kappa + F_f / C_f -
    F_r / C_r with the steady-state forces per tire F_f = m b / L Ux^2 kappa / 2 (and a for F_r)."""
    from path_tracking_mpc.baselines import kapania_feedforward

    v = params.vehicle
    assert kapania_feedforward(v, 20.0, 0.0) == 0.0
    ux, kappa = 10.0, 1e-4
    f_front = v.mass * v.cg_to_rear_axle / v.wheelbase * ux**2 * kappa / 2
    f_rear = v.mass * v.cg_to_front_axle / v.wheelbase * ux**2 * kappa / 2
    hand = v.wheelbase * kappa + f_front / v.front_tire_stiffness - f_rear / v.rear_tire_stiffness
    assert kapania_feedforward(v, ux, kappa) == pytest.approx(hand, rel=1e-4)
    assert kapania_feedforward(v, ux, -kappa) == pytest.approx(-hand, rel=1e-4)


def test_kapania_feedback_acts_on_the_lookahead_error(params):
    from path_tracking_mpc.baselines import kapania_steering

    v, p = params.vehicle, params.mpc
    # straight road (beta_ss of (13) is 0): -k_p (e + x_la dpsi)
    assert kapania_steering(v, p, 20.0, 0.0, 0.5, 0.0) == pytest.approx(-p.kapania_gain * 0.5, abs=1e-15)
    assert kapania_steering(v, p, 20.0, 0.0, 0.0, 0.02) == pytest.approx(
        -p.kapania_gain * p.kapania_lookahead * 0.02, abs=1e-15)


def test_pure_pursuit_steers_toward_the_lookahead_point(params):
    from path_tracking_mpc.baselines import pure_pursuit_steering

    v, p = params.vehicle, params.mpc
    track, frenet = _straight()
    assert pure_pursuit_steering(v, p, _m(), track, 50.0) == pytest.approx(0.0, abs=1e-12)
    # 1 m left of the path at 2 m/s: Ld = max(5 m, 1 s x 2 m/s) = 5 m from the rear axle
    m = _m(y=1.0, vx=2.0)
    b = v.cg_to_rear_axle
    dx, dy = 5.0, -1.0  # target (50 - b + 5, 0) seen from the rear axle (50 - b, 1)
    hand = math.atan(2 * v.wheelbase * math.sin(math.atan2(dy, dx)) / math.hypot(dx, dy))
    assert pure_pursuit_steering(v, p, m, track, frenet.project(m.x, m.y).s) == pytest.approx(hand, abs=1e-9)
    assert b > 0


def test_stanley_uses_the_front_axle_error(params):
    from path_tracking_mpc.baselines import stanley_steering

    v, p = params.vehicle, params.mpc
    track, frenet = _straight()
    hand = -math.atan(p.stanley_gain * 0.5 / (p.stanley_softening + 10.0))
    assert stanley_steering(v, p, _m(y=0.5), frenet) == pytest.approx(hand, abs=1e-12)
    # heading 0.1 rad to the left on the path: front axle a sin(0.1) left of it too
    a = v.cg_to_front_axle
    hand = -0.1 - math.atan(p.stanley_gain * a * math.sin(0.1) / (p.stanley_softening + 10.0))
    assert stanley_steering(v, p, _m(yaw=0.1), frenet) == pytest.approx(hand, abs=1e-9)


@pytest.mark.parametrize("scenario", ["normal", "aggressive"])
def test_every_baseline_completes_both_laps_on_the_default_car(scenario):
    from path_tracking_mpc.baselines import BASELINES
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.metrics import table3_metrics
    from path_tracking_mpc.studies.runner import run_closed_loop

    for mode in BASELINES:
        r = run_closed_loop(load_scenario_params(scenario), mode=mode)
        m = table3_metrics(r.trace)
        assert m["completed"], (scenario, mode, r.trace.end_reason)
        assert r.qp_status_counts == {mode: len(r.trace.time) - 1}, r.qp_status_counts  # no QP at all
        assert m["max_dev_m"] < 8.0  # stayed on the road (the abort rule is wider)


@pytest.mark.ros
@pytest.mark.slow
def test_a_baseline_on_the_stack_equals_the_in_process_run(tmp_path):
    from conftest import launch_run

    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.metrics import table3_metrics
    from path_tracking_mpc.studies.runner import run_closed_loop

    run = launch_run(tmp_path / "run", "--scenario", "normal", "--controller", "kapania", "--duration", "4")
    ros = json.loads((run.out / "metrics.json").read_text())
    local = table3_metrics(run_closed_loop(load_scenario_params("normal", {"scenario.duration": 4.0}),
                                           mode="kapania").trace)
    for k in ("max_dev_m", "rms_dev_m", "std_yaw_rate_radps"):
        assert ros[k] == pytest.approx(local[k], rel=1e-9, abs=1e-12), k
    assert ros["qp_status_counts"] == {"kapania": 200}
