"""``loop_container``: the control loop's three nodes composed in one process.

The plant simulator, the condition classifier and the MPC controller, each the same rclpy node
as its own console script (same names, parameters, topics, QoS and lockstep gate), built in this
order and spun by one executor: what ``rclcpp_components``' component container does for C++
nodes. They still talk over DDS topics; Fast DDS delivers between them inside the process
(intraprocess delivery: no shared-memory transport, no wake-up of another process), and every
other process (the recorder, ``ros2 topic echo``) sees the same topics as with one process per
node.

Why: on 2 cores, the loop's step is mostly the cost of crossing processes. Measured on the
aggressive lockstep lap with no recorder, the three nodes composed ran at about 20x real time,
against about 10x for one process per node with the recorder (README, Speed). In real time
the time from a measurement to its command shrinks too, so a host stall has less time to land
in it.

Run: ``ros2 run path_tracking_mpc loop_container [--ros-args --params-file F ...]`` (with no
arguments every node starts with the shipped parameters, as its own script does); ``-p NAME:=V``
sets a parameter on all three, ``-p NODE:NAME:=V`` on one (e.g.
``-p plant_simulator:lockstep:=false``). ``ptmpc launch --compose`` starts it instead of the
three processes. Exit code 0, or 2 for a configuration error of any of the nodes.
"""

from __future__ import annotations

import sys

from ..ros.node import spin
from .condition_classifier import ConditionClassifierNode
from .mpc_controller import MpcControllerNode
from .plant_simulator import PlantNode

NODE_NAME = "loop_container"

#: the composed nodes in build order (the plant last, as the launcher starts them: its first
#: measurement then finds the classifier and the controller already subscribed)
COMPOSED = (ConditionClassifierNode, MpcControllerNode, PlantNode)


def main(args=None) -> int:
    return spin(COMPOSED, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
