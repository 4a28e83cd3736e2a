"""path_tracking_mpc: switched-tracking-error MPC path tracking (ROS-free core).

Public API::

    from path_tracking_mpc import load_scenario_params, Scenario, PathTrackingController, Measurement
"""

from .classifier import Condition, ConditionClassifier
from .config import ConfigError, load_params, load_scenario_params
from .controller import MODES, ControlCommand, PathTrackingController
from .measurement import Measurement
from .mpc import PathTrackingMPC
from .scenario import Scenario
from .speed_profile import SpeedProfile, compute_speed_profile
from .track import Track

__all__ = ["Condition", "ConditionClassifier", "ConfigError", "ControlCommand", "MODES", "Measurement",
           "PathTrackingController", "PathTrackingMPC", "Scenario", "SpeedProfile", "Track",
           "compute_speed_profile", "load_params", "load_scenario_params"]
__version__ = "0.1.0"
