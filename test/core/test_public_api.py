"""The README's API snippet drives a plant of one's own; the core never imports rclpy."""

import math
import subprocess
import sys

import pytest


def test_readme_api_drives_a_plant():
    from path_tracking_mpc import Measurement, PathTrackingController, Scenario, load_scenario_params
    from sim_plant import make_plant
    from path_tracking_mpc.config import PlantParams, VehicleParams

    params = load_scenario_params("normal", {"scenario.window": [2600.0, 2800.0], "mpc.mode": "switched"})
    scenario = Scenario.from_params(params)
    controller = PathTrackingController.from_params(params, scenario.track, scenario.profile)
    assert controller.mode == "switched" and params.mpc.mode == "switched"
    plant = make_plant(params.vehicle, params.plant)
    assert VehicleParams.from_params(params) is params.vehicle  # built once
    assert PlantParams.from_params(dict(params)) == params.plant
    plant.reset(**scenario.initial_state())
    for _ in range(400):
        s = plant.measure()
        m = Measurement(stamp_ns=s.stamp_ns, x=s.x, y=s.y, yaw=s.yaw, vx=s.vx, vy=s.vy, yaw_rate=s.yaw_rate,
                        ax=s.ax, ay=s.ay, steering_angle=s.steering_angle)
        cmd = controller.step(m)
        assert abs(cmd.lateral_error) < 0.3
        plant.step(cmd.steering_angle, cmd.acceleration, 0.02)
    assert cmd.station > 150.0


def test_core_does_not_import_rclpy():
    code = ("import sys, path_tracking_mpc, path_tracking_mpc.studies.runner, "
            "path_tracking_mpc.studies.experiments, "
            "path_tracking_mpc.bag, sim_plant; assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_controller_rejects_unknown_mode_and_nan():
    import math

    import pytest

    from path_tracking_mpc import Measurement, PathTrackingController, Scenario, load_scenario_params
    from path_tracking_mpc.config import ConfigError

    params = load_scenario_params("normal", {"scenario.window": [2600.0, 2700.0]})
    scenario = Scenario.from_params(params)
    with pytest.raises(ConfigError, match="mpc.mode"):
        params.with_overrides({"mpc.mode": "y4"})
    ctrl = PathTrackingController.from_params(params.with_overrides({"mpc.mode": "beta"}), scenario.track,
                                              scenario.profile)
    assert ctrl.mode == "beta" and params.mpc.mode == "switched"  # the original is frozen
    with pytest.raises(ValueError, match="non-finite or implausible measurement"):
        ctrl.step(Measurement(0, math.nan, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def _controller_on_a_straight(params, overrides=None):
    import numpy as np

    from path_tracking_mpc import PathTrackingController
    from path_tracking_mpc.speed_profile import SpeedProfile
    from path_tracking_mpc.track import Track

    n = 401
    s = np.linspace(0.0, 200.0, n)
    track = Track.from_samples(s=s, x=s.copy(), y=np.zeros(n), heading=np.zeros(n), curvature=np.zeros(n))
    profile = SpeedProfile(s, np.full(n, 5.0), np.zeros(n))
    p = params.with_overrides({"mpc.mode": "beta", **(overrides or {})})
    return PathTrackingController.from_params(p, track, profile)


def test_low_speed_law_at_standstill(params):
    """Below mpc.low_speed_threshold (16) is not used: the kinematic law steers toward the path,
    well defined at v = 0, and the step is reported and counted as low_speed."""
    import math

    from path_tracking_mpc import Measurement

    ctrl = _controller_on_a_straight(params)
    k = params.mpc.low_speed_lateral_gain
    lock = params.vehicle.steering_angle_limit
    for v in (0.0, 0.5):
        m = Measurement(stamp_ns=int(v * 1e9), x=10.0, y=0.8, yaw=0.05, vx=v, vy=0.0, yaw_rate=0.0, ax=0.0,
                        ay=0.0, steering_angle=0.0)
        cmd = ctrl.step(m)
        assert cmd.law == "low_speed" and cmd.solution.status == "low_speed"
        law = -0.05 - math.atan(k * 0.8 / (v + 1.0))
        # at standstill the law asks for 0.72 rad, beyond full lock: the command stops at the lock
        assert cmd.steering_angle == pytest.approx(max(-lock, law), rel=1e-12)
        assert cmd.acceleration > 0.0  # the speed loop pulls away toward 5 m/s
    assert ctrl.mpc.status_counts["low_speed"] == 2
    assert ctrl.steering_limited == 1 and -0.05 - math.atan(k * 0.8) < -lock
    fast = ctrl.step(Measurement(stamp_ns=2 * 10**9, x=10.0, y=0.8, yaw=0.05, vx=5.0, vy=0.0, yaw_rate=0.0,
                                 ax=0.0, ay=0.0, steering_angle=0.0))
    assert fast.law == "mpc" and fast.solution.status == "solved"


def test_safe_command_after_consecutive_qp_failures(params, monkeypatch):
    """Every QP fails (the backend is made to fail): each step applies the shifted previous plan
    and is counted; from the N-th failure in a row the command holds the steering and brakes."""
    from path_tracking_mpc import Measurement

    n = params.mpc.max_consecutive_fallbacks
    ctrl = _controller_on_a_straight(params)
    ok = ctrl.step(Measurement(stamp_ns=0, x=10.0, y=0.3, yaw=0.0, vx=5.0, vy=0.0, yaw_rate=0.0, ax=0.0,
                               ay=0.0, steering_angle=0.01))
    assert ok.law == "mpc" and ok.solution.solved
    solver = ctrl.mpc._solver

    def failing(*args, **kwargs):
        from path_tracking_mpc.qp_solvers import QPResult

        res = real(*args, **kwargs)
        return QPResult(None, "forced failure", False, res.iterations, res.solve_time)

    real = solver.solve
    monkeypatch.setattr(solver, "solve", failing)
    laws = []
    for k in range(1, n + 2):
        cmd = ctrl.step(Measurement(stamp_ns=k * 20_000_000, x=10.0 + 0.1 * k, y=0.3, yaw=0.0, vx=5.0, vy=0.0,
                                    yaw_rate=0.0, ax=0.0, ay=0.0, steering_angle=0.012))
        laws.append(cmd.law)
        assert not cmd.solution.solved and cmd.solution.status.startswith("fallback")
    assert laws == ["mpc"] * (n - 1) + ["safe_stop"] * 2
    # braking, steered by the kinematic law (no QP): on this straight, heading 0, e = 0.3 m at
    # 5 m/s: delta = atan(L 0) - 0 - atan(k 0.3 / (5 + 1))
    k = params.mpc.low_speed_lateral_gain
    assert cmd.steering_angle == pytest.approx(-math.atan(k * 0.3 / 6.0), abs=1e-12)
    assert cmd.acceleration == -params.mpc.safe_stop_deceleration
    assert ctrl.safe_stops == 2 and ctrl.mpc.fallbacks == n + 1
    assert ctrl.safe_stop_latched
    # latched down to a standstill: below the low-speed threshold it still brakes (the low-speed
    # law would drive off again), until a QP solves again
    slow = Measurement(stamp_ns=(n + 2) * 20_000_000, x=11.0, y=0.3, yaw=0.0, vx=0.5, vy=0.0, yaw_rate=0.0,
                       ax=0.0, ay=0.0, steering_angle=0.0)
    assert ctrl.step(slow).law == "safe_stop"
    monkeypatch.setattr(solver, "solve", real)
    again = ctrl.step(Measurement(stamp_ns=(n + 3) * 20_000_000, x=11.01, y=0.3, yaw=0.0, vx=0.5, vy=0.0,
                                  yaw_rate=0.0, ax=0.0, ay=0.0, steering_angle=0.0))
    assert again.law == "low_speed" and not ctrl.safe_stop_latched
