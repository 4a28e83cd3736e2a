"""Bicycle plant: kinematics, the analytic Fiala steady state of (1)-(5), measurement, RK4 order."""

import math
from dataclasses import replace

import pytest
from scipy.optimize import brentq

from path_tracking_mpc.config import PlantParams, VehicleParams, load_scenario_params
from sim_plant import BicyclePlant, DoubleTrackPlant, make_plant

DT = 0.02  # control period (s)


@pytest.fixture(scope="module", params=[False, True], ids=["pure", "compiled"])
def params(request):
    """Every test runs the pure-Python reference and the numba-compiled RK4 (plant.compiled)."""
    if request.param:
        pytest.importorskip("numba")
    p = load_scenario_params("normal")
    return VehicleParams.from_params(p), replace(PlantParams.from_params(p), model="bicycle",
                                                 compiled=request.param)


def fiala(alpha, c, mu, fz):
    """Equation (3) written out term by term (independent of path_tracking_mpc.tire)."""
    t = math.tan(alpha)
    if abs(alpha) >= math.atan(3.0 * mu * fz / c):
        return -mu * fz * math.copysign(1.0, alpha)
    return -c * t + c * c / (3 * mu * fz) * abs(t) * t - c ** 3 / (27 * mu * mu * fz * fz) * t ** 3


def fiala_inverse(force, c, mu, fz):
    """Slip angle of one tire giving ``force`` (bisection on (3))."""
    a_sat = math.atan(3.0 * mu * fz / c)
    return brentq(lambda al: fiala(al, c, mu, fz) - force, -a_sat, a_sat, xtol=1e-15)


def steady_state(v: VehicleParams, speed: float, delta: float):
    """(r, vy) of the steady turn: Fyr = m a / L U^2 kappa with kappa = r / U, then moments."""
    m, a, b, L = v.mass, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    mu, cf, cr = v.friction_coefficient, v.front_tire_stiffness, v.rear_tire_stiffness
    fzf = v.mass * v.gravity * b / L / 2
    fzr = v.mass * v.gravity * a / L / 2

    def vy_of(r):
        fyr_total = m * a / L * speed * r           # (7) with kappa = r / U
        alpha_r = fiala_inverse(fyr_total / 2, cr, mu, fzr)
        return speed * math.tan(alpha_r) + b * r     # (5) in exact form

    def residual(r):  # a Fyf cos(delta) = b Fyr  <=>  2 f(alpha_f) cos(delta) = m b / L U r
        alpha_f = math.atan((vy_of(r) + a * r) / speed) - delta
        return 2 * fiala(alpha_f, cf, mu, fzf) * math.cos(delta) - m * b / L * speed * r

    r_max = 0.999 * mu * v.gravity / speed  # (20): the rear axle saturates at r = g mu / U
    r = brentq(residual, 1e-9, r_max, xtol=1e-15)
    return r, vy_of(r)


def hold_speed_run(plant, speed, delta, seconds):
    """Steer ``delta`` and hold vx at ``speed``: a_cmd = ax needed (-r vy) + P on the speed error."""
    for _ in range(round(seconds / DT)):
        m = plant.measure()
        plant.step(delta, -m.yaw_rate * m.vy + 2.0 * (speed - m.vx), DT)
    return plant.measure()


def test_factory_and_stamp(params):
    v, p = params
    plant = make_plant(v, p)
    assert isinstance(plant, BicyclePlant)
    assert isinstance(make_plant(v, replace(p, model="double_track")), DoubleTrackPlant)
    plant.reset(1.0, 2.0, 0.5, 10.0, stamp_ns=7)
    plant.step(0.0, 0.0, DT)
    assert plant.measure().stamp_ns == 7 + 20_000_000
    with pytest.raises(ValueError):
        plant.step(0.0, 0.0, 0.0205)  # not a multiple of the 1 ms step
    with pytest.raises(ValueError):
        plant.step(float("nan"), 0.0, DT)


def test_straight_line_constant_speed_and_acceleration(params):
    v, p = params
    plant = BicyclePlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 15.0)
    for _ in range(100):
        plant.step(0.0, 0.0, DT)
    m = plant.measure()
    assert m.x == pytest.approx(30.0, abs=1e-9)
    assert (m.y, m.yaw, m.vy, m.yaw_rate, m.ay) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert m.vx == 15.0 and m.ax == 0.0
    # constant a_cmd = 1: x = v0 t + t^2 / 2 (RK4 is exact on this polynomial), heading 60 deg
    plant.reset(0.0, 0.0, math.pi / 3, 15.0)
    for _ in range(100):
        plant.step(0.0, 1.0, DT)
    m = plant.measure()
    assert m.vx == pytest.approx(17.0, abs=1e-9)
    assert math.hypot(m.x, m.y) == pytest.approx(32.0, abs=1e-9)
    assert math.atan2(m.y, m.x) == pytest.approx(math.pi / 3, abs=1e-12)
    assert m.ax == 1.0


@pytest.mark.parametrize("speed,delta", [(15.0, 0.02), (20.0, 0.045), (12.0, 0.09)])
def test_steady_state_matches_analytic_fiala_solution(params, speed, delta):
    v, p = params
    r_ss, vy_ss = steady_state(v, speed, delta)
    plant = BicyclePlant(v, p)
    plant.reset(0.0, 0.0, 0.0, speed)
    m = hold_speed_run(plant, speed, delta, 8.0)
    assert m.vx == pytest.approx(speed, rel=1e-6)
    assert m.yaw_rate == pytest.approx(r_ss, rel=1e-5)
    assert m.vy == pytest.approx(vy_ss, rel=1e-4, abs=1e-6)
    assert plant.sideslip == pytest.approx(math.atan2(vy_ss, speed), rel=1e-4, abs=1e-7)
    # steady state: dvy/dt = 0 so the IMU reads ay = r vx, and ax = a_cmd = -r vy
    assert m.ay == pytest.approx(m.vx * m.yaw_rate, rel=1e-5)
    forces = plant.axle_forces()
    assert forces["fyr"] == pytest.approx(v.mass * v.cg_to_front_axle / v.wheelbase
                                          * speed * m.yaw_rate, rel=1e-5)


def test_small_steer_matches_linear_understeer_formula(params):
    """Linear limit: r / delta = U / (L + K U^2), K = m / L (b / (2 Cf) - a / (2 Cr))."""
    v, p = params
    speed, delta = 15.0, 0.004
    k_us = v.mass / v.wheelbase * (v.cg_to_rear_axle / (2 * v.front_tire_stiffness)
                                   - v.cg_to_front_axle / (2 * v.rear_tire_stiffness))
    r_lin = speed * delta / (v.wheelbase + k_us * speed ** 2)
    plant = BicyclePlant(v, p)
    plant.reset(0.0, 0.0, 0.0, speed)
    m = hold_speed_run(plant, speed, delta, 6.0)
    assert m.yaw_rate == pytest.approx(r_lin, rel=5e-3)


def test_measurement_fields(params):
    v, p = params
    plant = BicyclePlant(v, p)
    plant.reset(3.0, -4.0, 3.1, 12.0, vy=0.1, yaw_rate=0.2, steering_angle=0.02)
    plant.step(0.03, -1.5, 1.0)
    m = plant.measure()
    s = plant.true_state
    assert -math.pi <= m.yaw < math.pi
    assert m.yaw == pytest.approx(math.remainder(s["yaw_continuous"], 2 * math.pi), abs=1e-12)
    assert (m.x, m.y, m.vx, m.vy, m.yaw_rate, m.ax, m.ay) == (
        s["x"], s["y"], s["vx"], s["vy"], s["yaw_rate"], s["ax"], s["ay"])
    assert m.steering_angle == 0.03 and m.ax == -1.5
    # ideal steering is clamped to the angle limit
    plant.step(1.0, 0.0, DT)
    assert plant.measure().steering_angle == v.steering_angle_limit


def test_rk4_fourth_order(params):
    v, p = params

    def run(h):
        plant = BicyclePlant(v, replace(p, integration_step=h))
        plant.reset(0.0, 0.0, 0.0, 20.0)
        for k in range(100):
            plant.step(0.05 * math.sin(2 * math.pi * k * DT), 0.5, DT)
        s = plant.true_state
        return [s[k] for k in ("x", "y", "yaw", "vx", "vy", "yaw_rate")]

    a, b, c = run(0.004), run(0.002), run(0.001)
    e1 = max(abs(x - y) for x, y in zip(a, b))
    e2 = max(abs(x - y) for x, y in zip(b, c))
    assert e2 < 1e-6
    assert e1 / e2 > 8.0  # 16 for a 4th-order method
