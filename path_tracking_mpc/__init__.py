"""path_tracking_mpc: switched-tracking-error MPC path tracking (ROS-free core).

Public API::

    from path_tracking_mpc import load_scenario_params, Scenario, PathTrackingController, Measurement

The names load on first use (PEP 562): a node that needs only part of the core does not pay for
importing the rest (scipy's LP, the QP solvers) at start-up.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Condition": "classifier", "ConditionClassifier": "classifier",
    "ConfigError": "config", "load_params": "config", "load_scenario_params": "config",
    "MODES": "controller", "ControlCommand": "controller", "PathTrackingController": "controller",
    "Measurement": "measurement", "PathTrackingMPC": "mpc", "Scenario": "scenario",
    "SpeedProfile": "speed_profile", "compute_speed_profile": "speed_profile", "Track": "track",
}

__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_EXPORTS])
