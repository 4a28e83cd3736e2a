"""``ptmpc bench``: speed and memory figures of the core (printed, never asserted in tests).

Targets (2-core machine): MPC step (build + OSQP) well under the 20 ms control period; plant
faster than real time; a whole in-process lap in seconds.
"""

from __future__ import annotations

import json
import resource
import time

import numpy as np

from .config import ClassifierParams, MpcParams, PlantParams, VehicleParams, load_scenario_params
from .measurement import Measurement


def _stats(samples_s) -> dict:
    a = np.asarray(samples_s) * 1e3
    return {"mean_ms": float(a.mean()), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "n": int(a.size)}


def run_bench(scenario: str = "aggressive") -> dict:
    from sim_plant import make_plant

    from .classifier import ConditionClassifier
    from .runner import run_closed_loop
    from .scenario import Scenario

    params = load_scenario_params(scenario)
    out: dict = {"scenario": scenario}
    t0 = time.perf_counter()
    scen = Scenario.from_params(params)
    out["scenario_build_s"] = time.perf_counter() - t0

    tr = scen.track
    xs = np.linspace(0, tr.length, 2000)
    pts = tr.position(xs) + 0.7
    t0 = time.perf_counter()
    hint = None
    for p in pts:
        hint = tr.project(float(p[0]), float(p[1]), s_hint=hint).s
    out["projection_us"] = (time.perf_counter() - t0) / len(pts) * 1e6

    plant = make_plant(VehicleParams.from_params(params), PlantParams.from_params(params))
    plant.reset(**scen.initial_state())
    t0 = time.perf_counter()
    for _ in range(500):  # 10 s of sim time
        plant.step(0.01, 0.0, 0.02)
        plant.measure()
    out["plant_realtime_factor"] = 10.0 / (time.perf_counter() - t0)

    cls = ConditionClassifier(ClassifierParams.from_params(params), 0.02, tr)
    t0 = time.perf_counter()
    for k in range(2000):
        cls.update(Measurement(k * 20_000_000, float(pts[k % len(pts)][0]), float(pts[k % len(pts)][1]),
                               0.1, 20.0, 0.1, 0.2, 0.0, 1.0, 0.0))
    out["classifier_us"] = (time.perf_counter() - t0) / 2000 * 1e6

    for mode in ("beta", "switched"):
        r = run_closed_loop(params, mode=mode)
        sim_time = r.trace.time[-1]
        out[f"lap_{mode}"] = {"wall_s": r.wall_time, "sim_s": float(sim_time),
                              "realtime_factor": float(sim_time / r.wall_time),
                              "mpc_step": _stats(r.solve_times),
                              "qp_iterations_mean": float(np.mean([c.solution.iterations
                                                                   for c in r.commands]))}
    mp = MpcParams.from_params(params)
    out["mpc"] = {"control_horizon": mp.control_horizon, "prediction_horizon": mp.prediction_horizon,
                  "decision_variables": mp.control_horizon + 4}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def format_bench(b: dict) -> str:
    mpc = b["mpc"]
    lines = [f"scenario: {b['scenario']} (Nc={mpc['control_horizon']}, Np={mpc['prediction_horizon']}, "
             f"{mpc['decision_variables']} QP variables)",
             f"scenario build (track + speed profile): {b['scenario_build_s'] * 1e3:.0f} ms",
             f"path projection: {b['projection_us']:.1f} us/call",
             f"classifier update: {b['classifier_us']:.1f} us/step",
             f"double_track plant: {b['plant_realtime_factor']:.1f}x real time (1 ms RK4)"]
    for mode in ("beta", "switched"):
        lap = b[f"lap_{mode}"]
        s = lap["mpc_step"]
        lines.append(f"lap {mode}: {lap['sim_s']:.1f} s simulated in {lap['wall_s']:.1f} s "
                     f"({lap['realtime_factor']:.1f}x real time); MPC step mean {s['mean_ms']:.2f} ms, "
                     f"p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.2f} ms (budget 20 ms); "
                     f"OSQP iterations mean {lap['qp_iterations_mean']:.0f}")
    lines.append(f"peak RSS: {b['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


def main(json_out: str | None = None) -> int:
    b = run_bench()
    print(format_bench(b))
    if json_out:
        with open(json_out, "w") as f:
            json.dump(b, f, indent=2)
    return 0
