"""The ROS side of the stack, below the nodes: topic names, types and QoS (``interface``),
message conversions and serialized encoders (``codecs``, ``cdr``), the lockstep gate
(``lockstep``), running a node (``node``), parameters and live tuning (``params``) and
/diagnostics (``diagnostics``). rclpy is imported where a function needs it, so the bag
analysis uses the interface and codecs without a ROS graph.
"""
