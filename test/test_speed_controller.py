from dataclasses import replace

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
