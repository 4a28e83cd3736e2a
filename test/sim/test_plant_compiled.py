"""plant.compiled: the numba RK4 loops reproduce the pure-Python reference plants to 1e-9, and the
plants fall back to the reference, with a warning, when numba is missing."""

import math
from dataclasses import replace

import numpy as np
import pytest

from path_tracking_mpc.config import PlantParams, VehicleParams, load_scenario_params
from sim_plant import _kernels, make_plant

pytest.importorskip("numba")

DT = 0.02
TOL = 1e-9


@pytest.fixture(scope="module")
def params():
    p = load_scenario_params("normal")
    return VehicleParams.from_params(p), PlantParams.from_params(p)


def commands(n):
    """A lap's worth of varied driving: launch from rest, hard cornering past the friction limit,
    trail braking, full-lock steps, braking to a standstill and a restart."""
    rng = np.random.default_rng(8)
    out = []
    for k in range(n):
        t = k * DT
        phase = (k // 500) % 4
        steer = 0.12 * math.sin(0.7 * t) + 0.05 * math.sin(2.9 * t) + 0.01 * rng.standard_normal()
        if phase == 0:
            accel = 3.0
        elif phase == 1:
            accel = -7.0 * (0.5 + 0.5 * math.sin(1.3 * t))  # trail braking
        elif phase == 2:
            steer = 0.6 if (k // 50) % 2 else -0.6  # beyond the angle limit
            accel = 1.0
        else:
            accel = -9.5  # to a standstill: brake fade and rolling-resistance fade
        out.append((steer, accel))
    return out


def snapshot(plant):
    s = plant.true_state
    m = plant.measure()
    vals = [v for v in s.values() if isinstance(v, float)]
    vals += [m.x, m.y, m.yaw, m.vx, m.vy, m.yaw_rate, m.ax, m.ay, m.steering_angle]
    vals += list(plant.tire_utilization())
    if hasattr(plant, "wheel_forces"):
        w = plant.wheel_forces()
        for key in ("fz", "fx", "fy", "fx_request"):
            vals += list(w[key])
        vals += [w["drive_force"], w["resistance"], w["mz"]]
    return np.array(vals)


def max_difference(vehicle, plant_params, steps, start_speed=0.0):
    pure = make_plant(vehicle, replace(plant_params, compiled=False))
    fast = make_plant(vehicle, replace(plant_params, compiled=True))
    assert not pure.compiled and fast.compiled
    for p in (pure, fast):
        p.reset(1.0, -2.0, 0.3, start_speed)
    worst = 0.0
    speeds = []
    for steer, accel in commands(steps):
        pure.step(steer, accel, DT)
        fast.step(steer, accel, DT)
        a, b = snapshot(pure), snapshot(fast)
        assert a.shape == b.shape
        worst = max(worst, float(np.abs(a - b).max()))
        speeds.append(pure.true_state["vx"])
    assert pure.stamp_ns == fast.stamp_ns
    return worst, speeds


@pytest.mark.parametrize("case", ["shipped", "dead_time_no_lag", "dead_time_lag_instant_drive"])
def test_double_track_compiled_matches_reference(params, case):
    v, p = params
    if case == "dead_time_no_lag":
        p = replace(p, steering_dead_time=0.037, steering_time_constant=0.0)
    elif case == "dead_time_lag_instant_drive":
        p = replace(p, steering_dead_time=0.1, drive_time_constant=0.0)
    worst, speeds = max_difference(v, p, 2000)
    assert max(speeds) > 20.0 and min(speeds[1000:]) < 0.5  # the run covers speed and standstill
    assert worst <= TOL


def test_bicycle_compiled_matches_reference(params):
    v, p = params
    worst, _ = max_difference(v, replace(p, model="bicycle"), 1500, start_speed=15.0)
    assert worst <= TOL


def test_dead_time_ring_buffer_survives_reset(params):
    v, p = params
    p = replace(p, steering_dead_time=0.05)
    pure = make_plant(v, replace(p, compiled=False))
    fast = make_plant(v, replace(p, compiled=True))
    for plant in (pure, fast):
        plant.reset(0.0, 0.0, 0.0, 10.0)
        plant.step(0.1, 0.0, 0.033)  # leaves the FIFO mid-way
        plant.reset(0.0, 0.0, 0.0, 10.0, steering_angle=0.02)
        plant.step(0.05, 0.0, 0.041)
    assert np.abs(snapshot(pure) - snapshot(fast)).max() <= TOL
    assert fast.true_state["steering_target"] == pure.true_state["steering_target"]


@pytest.mark.parametrize("model", ["double_track", "bicycle"])
def test_falls_back_to_pure_python_without_numba(params, model, monkeypatch):
    v, p = params
    monkeypatch.setattr(_kernels, "AVAILABLE", False)
    monkeypatch.setattr(_kernels, "IMPORT_ERROR", ImportError("No module named 'numba'"))
    with pytest.warns(RuntimeWarning, match="numba is not importable"):
        plant = make_plant(v, replace(p, model=model, compiled=True))
    assert not plant.compiled
    plant.reset(0.0, 0.0, 0.0, 10.0)
    plant.step(0.02, 0.5, DT)
    assert plant.measure().yaw_rate > 0.0
