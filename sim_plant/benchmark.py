"""Real-time factor of the plants: ``python -m sim_plant.benchmark [sim_seconds]``.

Drives each plant with a 0.5 Hz sine steer at 20 m/s in 20 ms zero-order-hold steps and one
``measure()`` per step, as a control loop does, and prints simulated seconds per wall second, for
the pure-Python reference and the numba-compiled RK4 (``plant.compiled``; compilation or cache
loading happens at construction, outside the timing).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace

from path_tracking_mpc.config import PlantParams, VehicleParams, load_scenario_params

from . import PLANTS, make_plant


def realtime_factor(model: str, sim_seconds: float = 10.0, control_period: float = 0.02,
                    compiled: bool | None = None) -> float:
    """Simulated seconds per wall-clock second of ``model`` with the shipped parameters
    (``compiled``: override ``plant.compiled``)."""
    params = load_scenario_params("normal")
    pp = replace(PlantParams.from_params(params), model=model)
    if compiled is not None:
        pp = replace(pp, compiled=compiled)
    plant = make_plant(VehicleParams.from_params(params), pp)
    plant.reset(0.0, 0.0, 0.0, 20.0)
    steps = round(sim_seconds / control_period)
    t0 = time.perf_counter()
    for k in range(steps):
        plant.step(0.03 * math.sin(math.pi * k * control_period), 0.2, control_period)
        plant.measure()
    return steps * control_period / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    seconds = float(argv[0]) if argv else 10.0
    for model in PLANTS:
        for compiled in (False, True):
            rtf = realtime_factor(model, seconds if compiled else min(seconds, 10.0), compiled=compiled)
            print(f"{model:>12} {'compiled' if compiled else 'pure':>8}: {rtf:7.1f} sim-s per wall-s")


if __name__ == "__main__":
    main()
