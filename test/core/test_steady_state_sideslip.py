"""beta_ss of (13) against the steady state the bicycle plant actually reaches."""

import math

import pytest

from path_tracking_mpc.config import PlantParams, VehicleParams, load_scenario_params
from path_tracking_mpc.mpc import steady_state_sideslip
from sim_plant import BicyclePlant


@pytest.mark.parametrize("speed,delta", [(8.0, 0.08), (20.0, 0.025), (25.0, 0.02)])
def test_beta_ss_matches_bicycle_plant_steady_state(speed, delta):
    params = load_scenario_params("normal")
    v = VehicleParams.from_params(params)
    plant = BicyclePlant(v, PlantParams.from_params(params))
    plant.reset(0.0, 0.0, 0.0, speed)
    for _ in range(400):  # 8 s at constant steer: settled
        m = plant.measure()
        plant.step(delta, -m.yaw_rate * m.vy, 0.02)  # hold vx: vx_dot = a + r vy
    m = plant.measure()
    assert m.vx == pytest.approx(speed, rel=1e-3)
    kappa = m.yaw_rate / m.vx  # the path the car is on
    beta = m.sideslip
    assert abs(beta) > 0.002  # a real cornering sideslip, not zero
    # (13) uses small angles and Ux for the speed; the plant uses atan slips: agree to 1e-3 rad.
    assert steady_state_sideslip(v, m.vx, kappa) == pytest.approx(beta, abs=1e-3)
    assert math.copysign(1, steady_state_sideslip(v, m.vx, kappa)) == math.copysign(1, beta)
