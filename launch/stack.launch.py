"""``ros2 launch path_tracking_mpc stack.launch.py``: the stack of ``ptmpc launch``, for a full
ROS 2 Jazzy install (``launch`` and ``launch_ros``; the PyPI wheels have neither).

    ros2 launch path_tracking_mpc stack.launch.py scenario:=aggressive controller:=switched out:=runs/agg
    ros2 launch path_tracking_mpc stack.launch.py namespace:=car1 out:=runs/car1  # /car1/vehicle/...

The same five nodes as ``ptmpc launch`` from the same table
(:mod:`path_tracking_mpc.stack.node_table`): the same executables, the run's parameters merged
into the same ``OUT/params.yaml``, the same node-local parameters, the bag in ``OUT/bag``. What
differs: the plant starts by itself once its readers matched (``autostart:=true``; ``ptmpc
launch`` calls /plant/start), and ``ros2 launch`` does not supervise - it picks no domain id
(set ``ROS_DOMAIN_ID``), applies no SCHED_FIFO or niceness, does not stop the nodes when the
plant says ``finished`` (Ctrl-C) and scores nothing (``ptmpc analyze OUT/bag`` does). Fault
tests (``--link-drop``), ``--compose`` and ``--foxglove`` stay with ``ptmpc launch``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from path_tracking_mpc.stack import node_table

#: (name, default, description) of the launch arguments
ARGUMENTS = (
    ("scenario", "circle", "circle | normal | aggressive (config/scenarios)"),
    ("controller", "", "mpc.mode: an MPC or a baseline (empty: the scenario's)"),
    ("plant", "", "bicycle | double_track (empty: the scenario's)"),
    ("duration", "", "scenario.duration override, s (empty: the scenario's)"),
    ("realtime", "false", "true: real-time plant instead of lockstep"),
    ("autostart", "true", "the plant starts once its readers matched (false: call /plant/start)"),
    ("out", "runs/ros2_launch", "run directory: params.yaml and bag/"),
    ("namespace", "", "ROS namespace of every node, like ptmpc launch --namespace (empty: none)"),
)


def _text(context, name: str) -> str:
    return LaunchConfiguration(name).perform(context).strip()


def _flag(context, name: str) -> bool:
    return _text(context, name).lower() in ("1", "true", "yes", "on")


def nodes(context, only=None):
    """The launch_ros Nodes of the launch arguments' run (``only``: these nodes of the table)."""
    duration = _text(context, "duration")
    table = node_table.ros2_launch_nodes(
        _text(context, "scenario"), _text(context, "controller") or None, _text(context, "plant") or None,
        _text(context, "out"), realtime=_flag(context, "realtime"),
        duration=float(duration) if duration else None, autostart=_flag(context, "autostart"), only=only)
    namespace = _text(context, "namespace").strip("/")
    where = {"namespace": "/" + namespace} if namespace else {}
    return [Node(package=node_table.PACKAGE, executable=n.executable, name=n.name, **where,
                 parameters=[str(n.params_file), n.parameters], output="screen", emulate_tty=True)
            for n in table]


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, default, text in ARGUMENTS),
        OpaqueFunction(function=nodes),
    ])
