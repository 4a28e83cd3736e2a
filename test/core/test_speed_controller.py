from dataclasses import replace

import numpy as np
import pytest

from path_tracking_mpc.config import SpeedControllerParams
from path_tracking_mpc.speed_controller import SpeedController


def test_pid_terms_and_saturation(params):
    sp = replace(SpeedControllerParams.from_params(params), kp=1.0, ki=0.5, kd=0.0)
    c = SpeedController(sp, 0.02)
    # error 2 m/s, a_ref 0.3: 0.3 + 1*2 + 0.5*(2*0.02) = 2.32
    assert c.update(20.0, 18.0, 0.3) == pytest.approx(2.32)
    assert c.update(20.0, 18.0, 0.0) == pytest.approx(2.0 + 0.5 * 0.08)
    # saturates at the limits and does not wind up
    for _ in range(100):
        a = c.update(50.0, 0.0, 0.0)
    assert a == sp.acceleration_limits[1]
    integral = c._integral
    c.update(50.0, 0.0, 0.0)
    assert c._integral == integral
    assert c.update(0.0, 50.0, 0.0) == sp.acceleration_limits[0]


def test_speed_loop_converges_on_a_lagged_plant(params):
    sp = SpeedControllerParams.from_params(params)
    c = SpeedController(sp, 0.02)
    v, a_act = 10.0, 0.0
    for _ in range(1500):  # 30 s, first-order actuator and a drag-like disturbance
        a_cmd = c.update(15.0, v, 0.0)
        a_act += 0.02 / 0.15 * (a_cmd - a_act)
        v += 0.02 * (a_act - 0.002 * v * v - 0.12)
    assert v == pytest.approx(15.0, abs=0.02)


def _budgeted(params, power_utilization=0.9):
    from path_tracking_mpc.drive_limits import DriveLimits

    limits = DriveLimits.from_params(params)
    limits = replace(limits, power_utilization=power_utilization)
    return limits, limits.table(60.0, 2.0 * limits.vehicle.friction_coefficient * limits.vehicle.gravity)


def _power_limited_run(params, budget, limits, ref, t_end=30.0):
    """A point-mass car whose drive force really is the model's limit; a reference it cannot
    reach for 12 s, then one it can. Returns the speed trace and the controller."""
    sp = replace(SpeedControllerParams.from_params(params), resistance_feedforward=False)
    c = SpeedController(sp, 0.02, budget)
    car = limits.vehicle
    v, force, trace = 20.0, 0.0, []
    for k in range(int(t_end / 0.02)):
        t = k * 0.02
        a_cmd = c.update(ref(t), v, 0.0)
        cap = float(limits.max_drive_force(v, 0.0))  # the car's real limit: the budget's own model
        force += 0.02 / 0.15 * (min(car.mass * a_cmd, cap) - force)
        v += 0.02 * (force - float(limits.resistance(v, 0.0))) / car.mass
        trace.append((t, v, a_cmd, c._integral))
    return trace, c


def test_command_held_to_the_drive_budget_and_integral_frozen(params):
    limits, budget = _budgeted(params)
    sp = SpeedControllerParams.from_params(params)
    c = SpeedController(sp, 0.02, budget)
    top = budget.drive_acceleration(30.0, 0.0)
    assert top == pytest.approx(float(limits.drive_force_budget(30.0, 0.0)) / limits.vehicle.mass, rel=2e-3)
    assert top < sp.acceleration_limits[1]
    for _ in range(50):
        a = c.update(40.0, 30.0, 0.0)  # 10 m/s short: wants far more than the budget
    assert a == pytest.approx(top) and c.limited
    frozen = c._integral
    c.update(40.0, 30.0, 0.0)
    assert c._integral == frozen
    # cornering lowers the budget
    assert c.update(40.0, 30.0, 0.0, lateral_acceleration=7.0) < top
    # and braking is held to the brake budget
    floor = -budget.brake_deceleration(30.0, 6.0)
    assert floor > sp.acceleration_limits[0]
    assert c.update(10.0, 30.0, 0.0, lateral_acceleration=6.0) == pytest.approx(floor)


def test_no_windup_against_the_power_limit(params):
    """A 20 m/s step of the reference: the car accelerates at its power limit for seconds. With
    the budget the command stays at what the car delivers, the integral stays put and the speed
    arrives without overshoot; without it (limits only at [-10, 6]) the integral winds up while
    the car cannot follow and the speed overshoots."""
    limits, budget = _budgeted(params, power_utilization=1.0)

    def ref(t):
        return 40.0

    with_budget, _ = _power_limited_run(params, budget, limits, ref)
    without, _ = _power_limited_run(params, None, limits, ref)
    over = max(v for _, v, _, _ in with_budget) - 40.0
    over0 = max(v for _, v, _, _ in without) - 40.0
    clamp = SpeedControllerParams.from_params(params).integral_limit
    assert over < 0.02
    assert over0 > 0.15
    assert max(abs(i) for _, _, _, i in without) == pytest.approx(clamp)  # wound up to its clamp
    assert max(abs(i) for _, _, _, i in with_budget) < 0.8 * clamp
    assert abs(with_budget[-1][1] - 40.0) < 0.05


def test_feedforward_preview_reads_ahead(params, tmp_path):
    """a_ref is read at s + v T: a step in the profile's acceleration shows T earlier."""
    from path_tracking_mpc.controller import PathTrackingController
    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.speed_profile import SpeedProfile
    from path_tracking_mpc.track import Track

    track = Track.from_samples(s=np.linspace(0, 200, 401), x=np.linspace(0, 200, 401), y=np.zeros(401),
                               heading=np.zeros(401), curvature=np.zeros(401))
    s = np.linspace(0, 200, 401)
    profile = SpeedProfile(s, np.full(401, 20.0), np.where(s >= 100.0, 2.0, 0.0))
    sp = SpeedControllerParams.from_params(params)
    out = []
    for preview in (0.0, 0.15):
        p2 = params.with_overrides({"speed_controller.feedforward_preview_time": preview, "mpc.mode": "beta",
                                    "speed_controller.resistance_feedforward": False,
                                    "speed_profile.drive_limits_enabled": False})
        ctl = PathTrackingController.from_params(p2, track, profile)
        m = Measurement(stamp_ns=0, x=98.0, y=0.0, yaw=0.0, vx=20.0, vy=0.0, yaw_rate=0.0, ax=0.0, ay=0.0,
                        steering_angle=0.0)
        out.append(ctl.step(m).acceleration)
    # at s = 98 m: no preview sees a_ref 0; 0.15 s at 20 m/s looks 3 m ahead, past the step
    assert out[0] == pytest.approx(sp.kp * 0.0, abs=1e-9)
    assert out[1] == pytest.approx(2.0, abs=1e-9)
