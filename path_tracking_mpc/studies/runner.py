"""The closed loop in-process: plant -> classifier -> MPC + speed loop -> plant.

Per control period k, in this order (the ROS stack does the same, message by message):

1. the plant reports measurement k (yaw through the quaternion round trip of Odometry);
2. the scenario's end rule looks at it (same rule as the launcher and the bag analysis);
3. the classifier updates with measurement k (condition k);
4. the controller answers measurement k (and condition k in switched mode);
5. the plant holds that command for Ts and integrates to k + 1.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from sim_plant import make_plant_for

from ..classifier import Condition, ConditionClassifier
from ..config import as_params
from ..controller import ControlCommand, PathTrackingController
from ..measurement import Measurement, as_transmitted
from ..metrics import RunTrace, fig4_metrics, table3_metrics, trace_from_measurements
from ..scenario import Scenario
from ..track import Projection


@dataclass
class RunResult:
    scenario: str
    mode: str
    plant: str
    measurements: list[Measurement]
    conditions: list[Condition]
    commands: list[ControlCommand]
    trace: RunTrace
    qp_status_counts: dict
    wall_time: float
    solve_times: list[float] = field(default_factory=list)

    @property
    def end_reason(self) -> str:
        return self.trace.end_reason

    def table3_metrics(self) -> dict:
        return table3_metrics(self.trace, self.qp_status_counts)

    def fig4_metrics(self) -> dict:
        return fig4_metrics(self.trace, qp_status_counts=self.qp_status_counts)


def run_closed_loop(params: Mapping[str, Any], mode: str | None = None, plant_model: str | None = None,
                    scenario: Scenario | None = None,
                    progress: Callable[[float, float], None] | None = None,
                    qp_log: list | None = None) -> RunResult:
    """Run one scenario to its end rule; ``progress(station_or_time, total)`` is optional.

    ``mode`` (original | beta | beta_ss | switched), if given, overrides ``mpc.mode``: the
    controller reads its mode from the parameters only. ``qp_log``, a list, receives every
    step's (QuadraticProgram, QPResult) (``ptmpc bench``)."""
    t_wall = time.perf_counter()
    gc_was_enabled = gc.isenabled()
    try:
        # No collector pause inside a 20 ms step (they made the rare >1 ms MPC steps): reference
        # cycles are rare here and are collected once the lap is over.
        gc.disable()
        return _run(params, mode, plant_model, scenario, progress, qp_log, t_wall)
    finally:
        if gc_was_enabled:
            gc.enable()


def _run(params, mode, plant_model, scenario, progress, qp_log, t_wall) -> RunResult:
    params = as_params(params)
    if mode is not None:  # the run's controller: the one way in is mpc.mode
        params = params.with_overrides({"mpc.mode": mode})
    scenario = scenario or Scenario.from_params(params)
    mpc_params = params.mpc
    ts = mpc_params.sample_time
    plant = make_plant_for(params, plant_model)
    plant.reset(**scenario.initial_state())
    classifier = ConditionClassifier.from_params(params, scenario.track, scenario.profile)
    controller = PathTrackingController.from_params(params, scenario.track, scenario.profile)
    controller.mpc.qp_log = qp_log
    measurements: list[Measurement] = []
    projections: list[Projection] = []  # the monitor's foot point of each measurement, for the trace
    conditions: list[Condition] = []
    commands: list[ControlCommand] = []
    utilization: dict[int, tuple[float, float]] = {}
    monitor = scenario.monitor()
    total = scenario.params.duration if scenario.params.duration > 0 else scenario.track.length
    while True:
        m = as_transmitted(plant.measure())
        measurements.append(m)
        use = plant.tire_utilization()
        if use is not None:
            utilization[m.stamp_ns] = use
        proj, reason = monitor.check(m.stamp_ns, m.x, m.y)
        projections.append(proj)
        if reason is not None:
            break
        cond = classifier.update(m)
        cmd = controller.step(m, cond)
        conditions.append(cond)
        commands.append(cmd)
        plant.step(cmd.steering_angle, cmd.acceleration, ts)
        if progress is not None and len(measurements) % 25 == 0:
            progress(m.time if scenario.params.duration > 0 else proj.s, total)
    trace = trace_from_measurements(measurements, scenario, utilization, projections)
    return RunResult(scenario.params.name, controller.mode, plant.__class__.__name__, measurements,
                     conditions, commands, trace, dict(controller.mpc.status_counts),
                     time.perf_counter() - t_wall, [c.solution.solve_time for c in commands])
