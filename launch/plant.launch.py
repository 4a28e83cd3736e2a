"""``ros2 launch path_tracking_mpc plant.launch.py``: one node, the plant simulator, from the
same node table as ``ptmpc launch`` and ``stack.launch.py`` (a template for launching part of the
stack). Nothing answers it: lockstep it resends its first measurement every second; with
``realtime:=true`` it drives on and its watchdog brakes the car.

    ros2 launch path_tracking_mpc plant.launch.py scenario:=normal realtime:=true
    ros2 topic echo /vehicle/steering
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from path_tracking_mpc.stack import node_table


def nodes(context):
    def arg(name):
        return LaunchConfiguration(name).perform(context).strip()

    plant = node_table.ros2_launch_nodes(
        arg("scenario"), None, arg("plant") or None, arg("out"),
        realtime=arg("realtime").lower() == "true", autostart=True, only=("plant_simulator",),
        # alone: no reader to wait for (in the stack it waits for recorder, classifier, controller)
        extra={"plant_simulator": ["min_subscribers:=0"]})[0]
    return [Node(package=node_table.PACKAGE, executable=plant.executable, name=plant.name,
                 parameters=[str(plant.params_file), plant.parameters], output="screen", emulate_tty=True)]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="circle", description="config/scenarios"),
        DeclareLaunchArgument("plant", default_value="", description="bicycle | double_track"),
        DeclareLaunchArgument("realtime", default_value="false", description="real-time plant"),
        DeclareLaunchArgument("out", default_value="runs/ros2_plant", description="params.yaml goes here"),
        OpaqueFunction(function=nodes),
    ])
