"""What the car can drive (drive_limits.py): hand-checked limits, the plant's own physics, and a
speed profile that never asks for more than the powertrain or the driven wheels can give."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from path_tracking_mpc import tire
from path_tracking_mpc.config import VehicleParams, load_scenario_params
from path_tracking_mpc.drive_limits import DriveLimits
from path_tracking_mpc.scenario import Scenario
from path_tracking_mpc.speed_profile import compute_speed_profile
from path_tracking_mpc.track import Track

TRACKS = Path(__file__).resolve().parents[2] / "config" / "tracks"


@pytest.fixture(scope="module")
def params():
    return load_scenario_params("aggressive")


@pytest.fixture(scope="module")
def car(params):
    return VehicleParams.from_params(params)


def test_power_limited_on_a_straight(car):
    """At 30 m/s the FWD compact is power-limited: a = (u P / v - drag - rolling) / m."""
    limits = DriveLimits(car, 0.9, 0.8)
    v = 30.0
    drag = 0.5 * car.air_density * car.drag_area * v * v
    rolling = car.rolling_resistance * car.mass * car.gravity
    expected = (0.8 * car.max_drive_power / v - drag - rolling) / car.mass
    assert limits.max_acceleration(v, 0.0) == pytest.approx(expected, rel=1e-12)
    assert limits.resistance(v, 0.0) == pytest.approx(drag + rolling, rel=1e-12)


def test_friction_limited_at_low_speed_with_load_transfer(car):
    """At 5 m/s power is plentiful; the two front wheels bind, unloaded by the acceleration:
    F = 2 u mu (Fz0f - h (F - R) / (2 L)), solved for F by hand."""
    u = 0.9
    limits = DriveLimits(car, u, 1.0)
    mu, h, L, fz0 = car.friction_coefficient, car.cg_height, car.wheelbase, car.front_tire_load
    r = limits.resistance(5.0, 0.0)
    force = (2.0 * u * mu * fz0 + u * mu * h * r / L) / (1.0 + u * mu * h / L)
    assert limits.max_drive_force(5.0, 0.0) == pytest.approx(force, rel=1e-9)
    # a rear-driven copy gains from the same load transfer
    rwd = DriveLimits(replace(car, drive_front_share=0.0), u, 1.0)
    fz0r = car.rear_tire_load
    force_r = (2.0 * u * mu * fz0r - u * mu * h * r / L) / (1.0 - u * mu * h / L)
    assert rwd.max_drive_force(5.0, 0.0) == pytest.approx(force_r, rel=1e-9)


def test_inner_driven_wheel_and_cornering_drag_by_hand(car):
    """No CG height (no load transfer): the inner front wheel carries half the front axle's
    m a_y b / L and may drive with what is left of u mu Fz; the cornering drag is
    F_yf tan|alpha_f| + F_yr tan|alpha_r| with the Fiala slips of Table 2."""
    flat = replace(car, cg_height=0.0)
    u, v, ay = 0.9, 20.0, 6.0
    limits = DriveLimits(flat, u, 1.0)
    mu = car.friction_coefficient
    fyf = car.mass * ay * car.cg_to_rear_axle / car.wheelbase
    fyr = car.mass * ay * car.cg_to_front_axle / car.wheelbase
    fx_wheel = math.sqrt((u * mu * car.front_tire_load) ** 2 - (fyf / 2) ** 2)
    assert limits.max_drive_force(v, ay) == pytest.approx(2 * fx_wheel, rel=1e-12)
    a_f = abs(tire.slip_angle(fyf / 2, car.front_tire_stiffness, mu, car.front_tire_load))
    a_r = abs(tire.slip_angle(fyr / 2, car.rear_tire_stiffness, mu, car.rear_tire_load))
    drag = fyf * math.tan(a_f) + fyr * math.tan(a_r)
    base = limits.resistance(v, 0.0)
    assert limits.resistance(v, ay) - base == pytest.approx(drag, rel=1e-12)
    # an axle that cannot carry a_y at all: no drive budget
    assert limits.max_acceleration(v, 1.05 * mu * car.gravity) == -math.inf


def test_braking_budget_by_hand(car):
    """No CG height: the brake force splits brake_front_share front/rear and each axle may carry
    u mu Fz_axle, so F_b = min(u mu 2 Fz0f / s, u mu 2 Fz0r / (1 - s)) on a straight; with a_y each
    axle keeps sqrt((u mu Fz)^2 - Fy^2). The deceleration budget adds the resistance."""
    flat = replace(car, cg_height=0.0)
    u = 0.9
    limits = DriveLimits(flat, u, 1.0)
    mu, s_f = car.friction_coefficient, car.brake_front_share
    f_front, f_rear = u * mu * 2 * car.front_tire_load, u * mu * 2 * car.rear_tire_load
    want = min(f_front / s_f, f_rear / (1 - s_f))
    assert limits.max_brake_force(10.0, 0.0) == pytest.approx(want, rel=1e-9)
    ay = 5.0
    fyf = car.mass * ay * car.cg_to_rear_axle / car.wheelbase
    fyr = car.mass * ay * car.cg_to_front_axle / car.wheelbase
    want = min(math.sqrt(f_front**2 - fyf**2) / s_f, math.sqrt(f_rear**2 - fyr**2) / (1 - s_f))
    assert limits.max_brake_force(10.0, ay) == pytest.approx(want, rel=1e-9)
    assert limits.braking_budget(10.0, ay) == pytest.approx(
        (want + float(limits.resistance(10.0, ay))) / car.mass, rel=1e-9)
    # with CG height the deceleration unloads the rear: less budget than the flat car's
    assert DriveLimits(car, u, 1.0).max_brake_force(10.0, ay) < want


def test_budget_holds_speed_where_the_car_can_and_falls_with_speed_and_ay(car):
    limits = DriveLimits(car, 0.9, 0.9)
    full = limits.full_capability
    v = np.linspace(5.0, 40.0, 36)[:, None]
    ay = np.linspace(0.0, 9.0, 46)[None, :]
    budget = limits.acceleration_budget(v, ay)
    holdable = full.max_acceleration(v, ay) >= 0.0
    assert np.all(budget[holdable] >= -1e-12)
    assert np.all(budget[~holdable] < 0.0)
    finite = np.isfinite(budget)
    assert np.all(np.diff(np.where(finite, budget, -1e9), axis=0) <= 1e-9)  # falls with v
    assert np.all(np.diff(np.where(finite, budget, -1e9), axis=1) <= 1e-9)  # and with a_y
    # the steady limit of the default car: a_y it can hold at 22 m/s (the plant measured 8.38)
    assert 8.0 < float(full.max_lateral_acceleration_holding_speed(np.array([22.0]))[0]) < 8.7


def test_cornering_drag_matches_the_double_track_plant(params):
    """The drive force the plant needs to hold a steady turn is the model's resistance."""
    from path_tracking_mpc.config import PlantParams
    from sim_plant.double_track import DoubleTrackPlant

    car = replace(VehicleParams.from_params(params), cg_height=0.0)  # no load transfer
    plant = DoubleTrackPlant(car, replace(PlantParams.from_params(params), drive_time_constant=0.0))
    limits = DriveLimits(car)
    from path_tracking_mpc.config import SpeedControllerParams
    from path_tracking_mpc.speed_controller import SpeedController

    loop = SpeedController(SpeedControllerParams.from_params(params), 0.02)  # plain PI, no model
    v0, delta = 20.0, 0.045
    plant.reset(0.0, 0.0, 0.0, v0)
    for _ in range(1500):  # 30 s holding v0 at a fixed steering angle
        m = plant.measure()
        plant.step(delta, loop.update(v0, m.vx), 0.02)
        if _ == 1449:
            v_before = m.vx
    m = plant.measure()
    assert abs(m.vx - v0) < 0.01 and abs(m.vx - v_before) < 1e-3 and m.ay > 6.0  # a steady turn
    drive = plant.wheel_forces()["drive_force"]
    model = float(limits.resistance(m.vx, m.ay))
    assert model == pytest.approx(drive, rel=0.1)


CARS = {
    "fwd_compact": {},
    "rwd_sports": {"drive_front_share": 0.0, "max_drive_power": 250000.0, "cg_height": 0.45},
    "awd_suv": {"drive_front_share": 0.4, "mass": 2100.0, "cg_height": 0.7, "max_drive_power": 180000.0},
    "weak_fwd": {"max_drive_power": 50000.0, "friction_coefficient": 0.8},
}


@pytest.mark.parametrize("name", sorted(CARS))
def test_profile_never_asks_more_than_the_car_can_give(params, car, name):
    """At every interval of the profile, at its own (v, a_y) at both ends, a_x is within the
    budget (power, resistances, the inner driven wheel's ellipse), and a_y is holdable."""
    vehicle = replace(car, **CARS[name])
    limits = DriveLimits(vehicle, 0.9, 0.9)
    track = Track.from_clothoid_table(TRACKS / "thunderhill_race_clothoids.csv", window=(1990.0, 3490.0))
    kw = dict(combined_acceleration_limit=8.0, longitudinal_acceleration_limit=4.0,
              longitudinal_deceleration_limit=8.0, jerk_limit=8.0, max_speed=40.0, spacing=0.5)
    p = compute_speed_profile(track, drive_limits=limits, **kw)
    s, v = p.s, p.speed
    a_iv = np.diff(v * v) / (2.0 * np.diff(s))
    # curvature: the largest of the track samples around each grid point (as the planner must)
    kappa = np.maximum(np.abs(track.curvature(s)), np.abs(track.curvature(np.clip(s + 0.25, 0, None))))
    kappa = np.maximum(kappa, np.abs(track.curvature(np.clip(s - 0.25, 0, None))))
    budget = limits.acceleration_budget(v, v * v * kappa)
    allowed = np.minimum(budget[:-1], budget[1:])
    assert np.all(a_iv <= allowed + 1e-6), float(np.max(a_iv - allowed))
    hold = limits.full_capability.max_lateral_acceleration_holding_speed(v)
    assert np.all(v * v * np.abs(track.curvature(s)) <= hold + 1e-6)
    # and it never brakes harder than the axles can at its own (v, a_y)
    brake = limits.braking_budget(v, v * v * kappa)
    assert np.all(a_iv >= -np.minimum(brake[:-1], brake[1:]) - 1e-6), float(np.min(a_iv + brake[:-1]))
    # the same check fails for the paper's a_c-only profile on the default car: it is not vacuous
    if name == "fwd_compact":
        q = compute_speed_profile(track, **kw)
        a_q = np.diff(q.speed**2) / (2.0 * np.diff(q.s))
        b_q = limits.acceleration_budget(q.speed, q.speed**2 * kappa)
        assert np.max(a_q - np.minimum(b_q[:-1], b_q[1:])) > 0.5
        r_q = limits.braking_budget(q.speed, q.speed**2 * kappa)
        assert np.min(a_q + np.minimum(r_q[:-1], r_q[1:])) < -0.5  # it also brakes beyond the rear's grip


def test_scenario_uses_the_drive_limits_switch(params):
    on = Scenario.from_params(params)
    off = Scenario.from_params(params.with_overrides({"speed_profile.drive_limits_enabled": False}))
    assert on.profile.lap_time() > off.profile.lap_time()
    assert np.max(on.profile.acceleration) <= np.max(off.profile.acceleration)
