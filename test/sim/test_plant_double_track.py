"""Double-track plant: symmetry, reduction to the bicycle, load transfer, friction ellipse,
steering actuator, resistances, sensor noise, RK4 order and speed."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from path_tracking_mpc.config import PlantParams, VehicleParams, load_scenario_params
from sim_plant import BicyclePlant, DoubleTrackPlant, make_plant

DT = 0.02  # control period (s)


@pytest.fixture(scope="module", params=[False, True], ids=["pure", "compiled"])
def params(request):
    """Every test runs the pure-Python reference and the numba-compiled RK4 (plant.compiled)."""
    if request.param:
        pytest.importorskip("numba")
    p = load_scenario_params("normal")
    return VehicleParams.from_params(p), replace(PlantParams.from_params(p), compiled=request.param)


def hold_speed_run(plant, speed, delta, seconds):
    """Steer ``delta`` and hold vx at ``speed``: P speed loop, the needed -r vy, resistance feedforward."""
    mass = plant.vehicle.mass
    for _ in range(round(seconds / DT)):
        m = plant.measure()
        resist = plant.wheel_forces()["resistance"] / mass if isinstance(plant, DoubleTrackPlant) else 0.0
        plant.step(delta, -m.yaw_rate * m.vy + 3.0 * (speed - m.vx) + resist, DT)
    return plant.measure()


def test_default_model_is_double_track(params):
    v, p = params
    assert p.model == "double_track"
    assert isinstance(make_plant(v, p), DoubleTrackPlant)


def test_straight_line_stays_straight(params):
    v, p = params
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 20.0)
    m = hold_speed_run(plant, 20.0, 0.0, 5.0)
    assert (m.y, m.yaw, m.vy, m.yaw_rate, m.ay, m.steering_angle) == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert m.vx == pytest.approx(20.0, abs=0.01)
    assert m.x == pytest.approx(100.0, abs=0.2)
    w = plant.wheel_forces()
    assert w["fz"][0] == w["fz"][1] and w["fz"][2] == w["fz"][3]  # no lateral transfer
    assert w["fy"] == (0.0, 0.0, 0.0, 0.0)


def test_steady_turn_measurement_consistent(params):
    v, p = params
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 15.0)
    m = hold_speed_run(plant, 15.0, 0.04, 8.0)
    assert m.yaw_rate > 0.1 and m.ay > 1.0  # left turn
    assert m.ay == pytest.approx(m.vx * m.yaw_rate, rel=1e-3)  # dvy/dt ~ 0
    assert m.ax == pytest.approx(-m.yaw_rate * m.vy, abs=2e-3)  # dvx/dt ~ 0
    assert m.steering_angle == pytest.approx(0.04, abs=1e-9)
    # the same turn to the right is the mirror image
    mirror = DoubleTrackPlant(v, p)
    mirror.reset(0.0, 0.0, 0.0, 15.0)
    n = hold_speed_run(mirror, 15.0, -0.04, 8.0)
    assert (n.x, n.y, n.yaw, n.vy, n.yaw_rate) == pytest.approx((m.x, -m.y, -m.yaw, -m.vy, -m.yaw_rate),
                                                                  abs=1e-9)


@pytest.mark.parametrize("speed,delta", [(15.0, 0.02), (20.0, 0.02)])
def test_reduces_to_bicycle_without_load_transfer(params, speed, delta):
    v, p = params
    v = replace(v, cg_height=0.0, drag_area=0.0, rolling_resistance=0.0)
    dt_plant, bi_plant = DoubleTrackPlant(v, p), BicyclePlant(v, replace(p, model="bicycle"))
    for plant in (dt_plant, bi_plant):
        plant.reset(0.0, 0.0, 0.0, speed)
    m = hold_speed_run(dt_plant, speed, delta, 8.0)
    n = hold_speed_run(bi_plant, speed, delta, 8.0)
    assert m.yaw_rate == pytest.approx(n.yaw_rate, rel=0.01)
    assert m.vy == pytest.approx(n.vy, rel=0.03, abs=2e-3)
    assert m.ay == pytest.approx(n.ay, rel=0.01)
    w = dt_plant.wheel_forces()
    assert w["fz"] == pytest.approx((v.front_tire_load,) * 2 + (v.rear_tire_load,) * 2, rel=1e-12)


def test_roll_stiffness_distribution_shifts_balance(params):
    """Degressive load sensitivity: more front roll stiffness -> more understeer (lower r)."""
    v, p = params
    rates = []
    for share in (0.3, 0.55, 0.8):
        plant = DoubleTrackPlant(replace(v, roll_stiffness_front_share=share), p)
        plant.reset(0.0, 0.0, 0.0, 15.0)
        m = hold_speed_run(plant, 15.0, 0.03, 8.0)
        assert m.ay == pytest.approx(m.vx * m.yaw_rate, rel=1e-4)  # a steady turn, ay ~ 2.6 m/s^2
        rates.append(m.yaw_rate)
    assert rates[2] < rates[1] < rates[0] < 1.1 * rates[2]
    assert rates[2] < 0.97 * rates[0]


def test_load_transfer_sums_to_weight(params):
    v, p = params
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 18.0)
    for _ in range(150):
        plant.step(0.05, 2.0, DT)  # accelerating left turn
    s = plant.true_state
    axf, ayf = s["filtered_ax"], s["filtered_ay"]
    assert axf > 0.5 and ayf > 3.0
    fz = plant.wheel_forces()["fz"]
    assert sum(fz) == pytest.approx(v.mass * v.gravity, rel=1e-12)
    m, h, L = v.mass, v.cg_height, v.wheelbase
    d_long = m * axf * h / L / 2
    d_f = v.roll_stiffness_front_share * m * ayf * h / v.track_width_front
    d_r = (1 - v.roll_stiffness_front_share) * m * ayf * h / v.track_width_rear
    f0 = v.mass * v.gravity * v.cg_to_rear_axle / L / 2
    r0 = v.mass * v.gravity * v.cg_to_front_axle / L / 2
    assert fz == pytest.approx((f0 - d_long - d_f, f0 - d_long + d_f, r0 + d_long - d_r,
                                r0 + d_long + d_r), rel=1e-12)
    assert fz[1] > fz[0] and fz[3] > fz[2]  # outer (right) wheels of a left turn carry more
    # the filtered accelerations follow the IMU ones in a quasi-steady manoeuvre
    assert axf == pytest.approx(s["ax"], abs=0.05) and ayf == pytest.approx(s["ay"], abs=0.1)


def test_friction_ellipse_reduces_lateral_capacity(params):
    v, p = params
    p_instant = replace(p, drive_time_constant=0.0)
    v = replace(v, max_drive_power=1e8, cg_height=0.0, drive_front_share=0.0)
    mu = v.friction_coefficient
    plant = DoubleTrackPlant(v, p_instant)
    plant.reset(0.0, 0.0, 0.0, 20.0, vy=0.3)  # rear slip alpha_r = atan(0.015)
    plant.step(0.0, 0.0, 0.0)
    free = plant.wheel_forces()
    plant.step(0.0, 3.0, 0.0)  # hold a 3 m/s^2 drive request (rear-wheel drive), no time passes
    driven = plant.wheel_forces()
    fz, c = v.rear_tire_load, v.rear_tire_stiffness
    fx = v.mass * 3.0 / 2
    assert driven["fx"][2] == pytest.approx(fx)
    fy_max = math.sqrt((mu * fz) ** 2 - fx ** 2)
    for cap, fy in ((mu * fz, free["fy"][2]), (fy_max, driven["fy"][2])):  # Fiala (3), peak = cap
        z = c * 0.015 / (3 * cap)
        assert fy == pytest.approx(-cap * (1 - (1 - z) ** 3), rel=1e-9)
    assert abs(driven["fy"][2]) < abs(free["fy"][2]) * 0.97
    # a request beyond mu Fz is clipped to the friction limit and leaves no lateral force
    plant.step(0.0, 9.0, 0.0)
    over = plant.wheel_forces()
    assert over["fx"][2] == pytest.approx(mu * fz) and over["fy"][2] == 0.0
    assert over["fx_request"][2] == pytest.approx(v.mass * 9.0 / 2)
    for w in (free, driven, over):
        for fzi, fxi, fyi in zip(w["fz"], w["fx"], w["fy"]):
            assert math.hypot(fxi, fyi) <= mu * fzi * (1 + 1e-12)


def test_steering_rate_limit_and_lag(params):
    v, p = params
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 15.0)
    angles = [0.0]
    for _ in range(200):
        plant.step(0.3, 0.0, 0.001)
        angles.append(plant.measure().steering_angle)
    rates = np.diff(angles) / 0.001
    assert rates.max() <= p.steering_rate_limit * (1 + 1e-9)
    assert angles[100] == pytest.approx(0.1 * p.steering_rate_limit, rel=1e-9)  # rate-limited ramp
    # a small step stays below the rate limit: pure first-order lag 0.01 (1 - exp(-t / tau))
    plant.reset(0.0, 0.0, 0.0, 15.0)
    plant.step(0.01, 0.0, 0.04)
    tau = p.steering_time_constant
    assert plant.measure().steering_angle == pytest.approx(0.01 * (1 - math.exp(-0.04 / tau)), rel=1e-6)
    # the command is clamped to the angle limit
    plant.step(2.0, 0.0, 2.0)
    assert plant.measure().steering_angle == pytest.approx(v.steering_angle_limit, abs=1e-9)


def test_steering_without_lag_is_a_pure_rate_limiter(params):
    v, p = params
    plant = DoubleTrackPlant(v, replace(p, steering_time_constant=0.0))
    plant.reset(0.0, 0.0, 0.0, 15.0)
    plant.step(0.1, 0.0, 0.06)
    assert plant.measure().steering_angle == pytest.approx(0.06 * p.steering_rate_limit, rel=1e-12)
    plant.step(0.1, 0.0, 0.2)
    assert plant.measure().steering_angle == 0.1


def test_dead_time_delays_response(params):
    v, p = params
    dead = 0.1
    plain = DoubleTrackPlant(v, p)
    delayed = DoubleTrackPlant(v, replace(p, steering_dead_time=dead))
    a, b = [], []
    for plant, out in ((plain, a), (delayed, b)):
        plant.reset(0.0, 0.0, 0.0, 15.0)
        for k in range(30):
            plant.step(0.02 if k < 15 else -0.01, 0.0, DT)
            out.append(plant.measure().steering_angle)
    shift = round(dead / DT)
    assert b[:shift] == [0.0] * shift
    assert b[shift:] == pytest.approx(a[:-shift], abs=1e-15)
    assert a[0] > 0.0


def test_coasting_drag_and_rolling_resistance(params):
    v, p = params
    k = 0.5 * v.air_density * v.drag_area / v.mass
    v0, t = 30.0, 10.0
    plant = DoubleTrackPlant(replace(v, rolling_resistance=0.0), p)
    plant.reset(0.0, 0.0, 0.0, v0)
    plant.step(0.0, 0.0, t)
    assert plant.measure().vx == pytest.approx(v0 / (1 + k * v0 * t), rel=1e-9)  # dv/dt = -k v^2
    assert plant.measure().ax == pytest.approx(-k * plant.measure().vx ** 2, rel=1e-9)
    # with rolling resistance dv/dt = -k v^2 - Crr g: v = sqrt(c/k) tan(atan(v0 sqrt(k/c)) - sqrt(kc) t)
    c = v.rolling_resistance * v.gravity
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, v0)
    plant.step(0.0, 0.0, t)
    expected = math.sqrt(c / k) * math.tan(math.atan(v0 * math.sqrt(k / c)) - math.sqrt(k * c) * t)
    assert plant.measure().vx == pytest.approx(expected, rel=1e-9)
    # rolling resistance fades at standstill: the car stops and stays stopped, no reversing
    plant.reset(0.0, 0.0, 0.0, 0.5)
    plant.step(0.0, -3.0, 10.0)
    assert 0.0 <= plant.measure().vx < 0.05


def test_drive_force_lag_and_power_limit(params):
    v, p = params
    plant = DoubleTrackPlant(replace(v, drag_area=0.0, rolling_resistance=0.0), p)
    plant.reset(0.0, 0.0, 0.0, 10.0)
    plant.step(0.0, 2.0, p.drive_time_constant)
    f = plant.true_state["drive_force_state"]
    assert f == pytest.approx(v.mass * 2.0 * (1 - math.exp(-1.0)), rel=1e-6)
    plant.reset(0.0, 0.0, 0.0, 40.0)
    plant.step(0.0, 10.0, 2.0)
    s = plant.true_state
    assert s["ax"] == pytest.approx(v.max_drive_power / s["vx"] / v.mass, rel=1e-9)


def test_noise_seeded_reproducible_and_off_exact(params):
    v, p = params
    noisy = replace(p, noise_enabled=True, noise_position_std=0.05, noise_yaw_std=0.01,
                    noise_velocity_std=0.1, noise_yaw_rate_std=0.02, noise_acceleration_std=0.3)

    def record(pp, n=400):
        plant = DoubleTrackPlant(v, pp)
        plant.reset(0.0, 0.0, 0.0, 15.0)
        out = []
        for _ in range(n):
            plant.step(0.02, 0.0, DT)
            m, s = plant.measure(), plant.true_state
            out.append((m.x - s["x"], m.y - s["y"], m.yaw - s["yaw"], m.vx - s["vx"], m.vy - s["vy"],
                        m.yaw_rate - s["yaw_rate"], m.ax - s["ax"], m.ay - s["ay"]))
        return np.array(out)

    assert np.all(record(p, 50) == 0.0)
    a, b = record(noisy), record(noisy)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, record(replace(noisy, noise_seed=2)))
    std = a.std(axis=0)
    assert std == pytest.approx([0.05, 0.05, 0.01, 0.1, 0.1, 0.02, 0.3, 0.3], rel=0.15)


def test_rk4_fourth_order(params):
    v, p = params

    def run(h):
        plant = DoubleTrackPlant(v, replace(p, integration_step=h))
        plant.reset(0.0, 0.0, 0.0, 20.0)
        for k in range(100):  # 2 s of a 1 Hz sine steer while accelerating
            plant.step(0.03 * math.sin(2 * math.pi * k * DT), 0.5, DT)
        s = plant.true_state
        return np.array([s[k] for k in ("x", "y", "yaw_continuous", "vx", "vy", "yaw_rate",
                                        "steering_angle", "drive_force_state")])

    a, b, c = run(0.004), run(0.002), run(0.001)
    e1, e2 = np.abs(a - b).max(), np.abs(b - c).max()
    assert np.abs(b - c)[:6].max() < 1e-6
    assert e1 / e2 > 8.0  # 16 for a 4th-order method


def test_faster_than_real_time(params):
    """Target 5x real time; asserted loosely (2x) so a loaded CI machine does not flake."""
    v, p = params
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 20.0)
    t0 = time.perf_counter()
    for k in range(100):
        plant.step(0.03 * math.sin(0.2 * k), 0.3, DT)
        plant.measure()
    assert time.perf_counter() - t0 < 2.0 / 2


def test_brake_force_follows_wheel_loads_within_an_axle(params):
    """ABS/EBD split: under trail braking the inner wheels brake less, in proportion to Fz."""
    v, p0 = params
    p = replace(p0, drive_time_constant=0.0)
    plant = DoubleTrackPlant(v, p)
    plant.reset(0.0, 0.0, 0.0, 30.0)
    for _ in range(25):  # brake at 6 m/s^2 while turning left for 0.5 s
        plant.step(0.03, -6.0, 0.02)
    wf = plant.wheel_forces()
    fz, fxr = wf["fz"], wf["fx_request"]
    assert fz[0] < fz[1] and fz[2] < fz[3]  # left (inner) wheels unloaded
    assert fxr[0] / fxr[1] == pytest.approx(fz[0] / fz[1], rel=1e-9)
    assert fxr[2] / fxr[3] == pytest.approx(fz[2] / fz[3], rel=1e-9)
    front = (fxr[0] + fxr[1]) / (sum(fxr))
    assert front == pytest.approx(v.brake_front_share, rel=1e-9)
    # The car stays stable: a small steer under hard braking does not spin it.
    assert abs(plant.measure().sideslip) < 0.05


@pytest.mark.parametrize("model", ["double_track", "bicycle"])
def test_truth_scales_change_the_plant_not_the_description(params, model):
    """plant.*_scale: the plant simulates the car as it truly is. Softer front tires (0.7) make the
    same steady steer give less yaw rate; the vehicle description itself is untouched."""
    v, p = params
    p = replace(p, model=model)
    base = make_plant(v, p)
    soft = make_plant(v, replace(p, front_stiffness_scale=0.7, mass_scale=1.2, friction_scale=0.8))
    assert soft.vehicle.front_cornering_stiffness == pytest.approx(0.7 * v.front_cornering_stiffness)
    assert soft.vehicle.mass == pytest.approx(1.2 * v.mass)
    assert soft.vehicle.friction_coefficient == pytest.approx(0.8 * v.friction_coefficient)
    assert soft.vehicle.rear_cornering_stiffness == v.rear_cornering_stiffness
    assert base.vehicle == v
    r = []
    for plant in (base, soft):
        plant.reset(0.0, 0.0, 0.0, 15.0)
        r.append(hold_speed_run(plant, 15.0, 0.02, 4.0).yaw_rate)
    assert r[1] < 0.97 * r[0]
