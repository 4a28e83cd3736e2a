"""The README's API snippet drives a plant of one's own; the core never imports rclpy."""

import subprocess
import sys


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
    code = ("import sys, path_tracking_mpc, path_tracking_mpc.runner, path_tracking_mpc.experiments, "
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
    with pytest.raises(ValueError, match="non-finite measurement"):
        ctrl.step(Measurement(0, math.nan, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0))
