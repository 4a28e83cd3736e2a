"""The process stack: one scenario launched as separate node processes over DDS
(``launcher``), the child processes, DDS domains and scheduling under it (``processes``), and
the node table both ``ptmpc launch`` and ``launch/stack.launch.py`` start from (``node_table``,
no rclpy).
"""
