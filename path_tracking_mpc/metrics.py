"""Metrics of Table 3 and Fig. 4 from a run's measurements (in-process or read from a bag).

Everything is recomputed from the measured poses by projecting them on the track, so a run
and its bag give the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from .measurement import Measurement, wrap_angle
from .track import Projection


@dataclass
class RunTrace:
    """Time series of one run, one row per control step up to the end step."""

    time: np.ndarray
    station: np.ndarray
    lateral_error: np.ndarray
    heading_error: np.ndarray
    yaw_rate: np.ndarray
    sideslip: np.ndarray
    speed: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    steering_angle: np.ndarray
    x: np.ndarray
    y: np.ndarray
    end_reason: str
    speed_reference: np.ndarray      # U_xd of the profile at the station (m/s)
    front_utilization: np.ndarray    # the plant's most used front wheel, |F| / (mu Fz); nan: not reported
    rear_utilization: np.ndarray


def trace_from_measurements(measurements: Iterable[Measurement], scenario,
                            utilization: Mapping[int, tuple[float, float]] | None = None,
                            projections: Sequence[Projection] | None = None) -> RunTrace:
    """Project every measurement and cut at the scenario's end rule (inclusive).

    ``utilization``: stamp -> (front, rear) tire utilization where the plant reports it.
    ``projections``: the foot points a fresh :meth:`~path_tracking_mpc.scenario.Scenario.monitor`
    gave these measurements, in order (the in-process runner's own monitor did exactly that):
    used as they are instead of projecting again, the same bits."""
    rows = []
    monitor = scenario.monitor()
    reason = "incomplete"
    utilization = utilization or {}
    nan2 = (math.nan, math.nan)
    for k, m in enumerate(measurements):
        if projections is None:
            proj, end = monitor.check(m.stamp_ns, m.x, m.y)
        else:
            proj = projections[k]
            end = scenario.end_reason(m.stamp_ns, proj.s, proj.lateral_error)
        dpsi = wrap_angle(m.yaw - proj.heading)  # (10), as FrenetTracker.heading_error
        rows.append((m.time, proj.s, proj.lateral_error, dpsi, m.yaw_rate,
                     m.sideslip, m.vx, m.ax, m.ay, m.steering_angle, m.x, m.y,
                     *utilization.get(m.stamp_ns, nan2)))
        if end is not None:
            reason = end
            break
    a = np.array(rows, dtype=float).reshape(-1, 14)
    v_ref = np.asarray(scenario.profile.speed_at(a[:, 1]), dtype=float).reshape(-1)
    return RunTrace(*(a[:, i] for i in range(12)), end_reason=reason, speed_reference=v_ref,
                    front_utilization=a[:, 12], rear_utilization=a[:, 13])


def _finite_max(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def table3_metrics(trace: RunTrace, qp_status_counts: dict | None = None) -> dict:
    """Table 3: max |e|, RMS e, std of yaw rate; plus completed, max |beta| and QP statuses."""
    e = trace.lateral_error
    out = {
        "max_dev_m": float(np.max(np.abs(e))) if e.size else float("nan"),
        "rms_dev_m": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "std_yaw_rate_radps": float(np.std(trace.yaw_rate)) if e.size else float("nan"),
        "completed": trace.end_reason == "completed",
        "end_reason": trace.end_reason,
        "max_sideslip_rad": float(np.max(np.abs(trace.sideslip))) if e.size else float("nan"),
        "duration_s": float(trace.time[-1] - trace.time[0]) if e.size else 0.0,
    }
    out.update(speed_and_grip_metrics(trace))
    if qp_status_counts is not None:
        out["qp_status_counts"] = dict(sorted(qp_status_counts.items()))
    return out


def speed_and_grip_metrics(trace: RunTrace) -> dict:
    """Speed tracking (profile U_xd at the station vs the measured vx) and, where the plant reports
    it, the peak tire utilization of each axle: an infeasible demand shows in these numbers."""
    dv = trace.speed_reference - trace.speed
    out = {
        "rms_speed_error_mps": float(np.sqrt(np.mean(dv**2))) if dv.size else float("nan"),
        "max_speed_error_mps": float(np.max(np.abs(dv))) if dv.size else float("nan"),
    }
    for name, arr in (("max_front_utilization", trace.front_utilization),
                      ("max_rear_utilization", trace.rear_utilization)):
        peak = _finite_max(arr)
        if peak is not None:
            out[name] = peak
    return out


def fig4_metrics(trace: RunTrace, settle_window: float = 2.0, qp_status_counts: dict | None = None) -> dict:
    """Fig. 4: overshoot, steady-state error and yaw-rate overshoot of the offset recovery.

    overshoot_m: how far e swings past its settled value, against the initial offset
    (the classic step-response overshoot, 0 for a monotone approach; the paper reports
    overshoot and static error separately);
    peak_past_path_m: the largest excursion to the other side of the path (includes a static
    error on that side);
    steady_state_error_m: mean |e| over the last ``settle_window`` s;
    yaw_rate_overshoot_radps: peak of r beyond its settled value, in the turn's direction.
    """
    e, r, t = trace.lateral_error, trace.yaw_rate, trace.time
    side = math.copysign(1.0, e[0]) if e.size and e[0] != 0.0 else 1.0
    tail = t >= t[-1] - settle_window
    e_ss = float(np.mean(e[tail]))
    r_ss = float(np.mean(r[tail]))
    turn = math.copysign(1.0, r_ss) if r_ss != 0.0 else 1.0
    out = {
        "overshoot_m": float(max(0.0, np.max(-side * (e - e_ss)))),
        "peak_past_path_m": float(max(0.0, np.max(-side * e))),
        "steady_state_error_m": float(np.mean(np.abs(e[tail]))),
        "yaw_rate_overshoot_radps": float(max(0.0, np.max(turn * r) - turn * r_ss)),
        "completed": trace.end_reason == "completed",
        "settled_lateral_error_m": e_ss,
        "max_sideslip_rad": float(np.max(np.abs(trace.sideslip))),
    }
    out.update(speed_and_grip_metrics(trace))
    if qp_status_counts is not None:
        out["qp_status_counts"] = dict(sorted(qp_status_counts.items()))
    return out


def merge_counts(counts: Sequence[dict]) -> dict:
    out: dict = {}
    for c in counts:
        for k, v in c.items():
            out[k] = out.get(k, 0) + v
    return out
