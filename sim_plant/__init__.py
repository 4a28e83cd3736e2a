"""Plant simulators standing in for CarSim: a double-track car (default) and the MPC's own bicycle.

``make_plant(vehicle, plant)`` picks the model named by ``plant.model``. Every plant has the
interface of :class:`sim_plant.base.Plant`: ``reset``, ``step`` (zero-order hold + fixed-step
RK4), ``measure`` (a :class:`~path_tracking_mpc.measurement.Measurement`), ``true_state``.
"""

from __future__ import annotations

from dataclasses import replace

from path_tracking_mpc.config import Params, PlantParams, VehicleParams

from .base import Plant
from .bicycle import BicyclePlant
from .double_track import DoubleTrackPlant

PLANTS = {cls.model_name: cls for cls in (DoubleTrackPlant, BicyclePlant)}


def make_plant(vehicle: VehicleParams, plant: PlantParams) -> Plant:
    """The plant of ``plant.model`` ("double_track" | "bicycle"), simulating the car as it truly
    is: ``vehicle`` scaled by the ``plant.*_scale`` truth parameters (1 = the car the controller
    is told about)."""
    try:
        cls = PLANTS[plant.model]
    except KeyError:
        raise ValueError(f"unknown plant model '{plant.model}' (known: {', '.join(PLANTS)})") from None
    return cls(plant.true_vehicle(vehicle), plant)


def make_plant_for(p: Params, plant_model: str | None = None) -> Plant:
    """The plant of a run's parameters (``plant.model``, or ``plant_model`` in its place)."""
    plant_params = p.plant if plant_model is None else replace(p.plant, model=plant_model)
    return make_plant(p.vehicle, plant_params)


__all__ = ["PLANTS", "BicyclePlant", "DoubleTrackPlant", "Plant", "make_plant", "make_plant_for"]
