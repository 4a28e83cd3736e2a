"""One import for the ROS interface of the stack: :mod:`~path_tracking_mpc.ros_interface` (topic
names, types, QoS, labels, code tables and the lockstep protocol) and
:mod:`~path_tracking_mpc.ros_codecs` (the message conversions). Neither imports rclpy at import
time, so the bag analysis uses this module too. The node side lives in
:mod:`~path_tracking_mpc.ros_lockstep` (the lockstep gate), :mod:`~path_tracking_mpc.ros_node`
(running a node), :mod:`~path_tracking_mpc.ros_diagnostics` (/diagnostics) and
:mod:`~path_tracking_mpc.ros_params` (parameters, live tuning).
"""

from .ros_codecs import *  # noqa: F401,F403
from .ros_codecs import _header  # noqa: F401
from .ros_interface import *  # noqa: F401,F403
