<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>path_tracking_mpc</name>
  <version>0.1.0</version>
  <description>Path-tracking MPC with a switched tracking error chosen by a fuzzy condition classifier, a double-track plant simulator, and rosbag2 MCAP logging.</description>
  <maintainer email="dev@path-tracking-mpc.invalid">path_tracking_mpc developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- Every ROS package the code imports (test/lint/test_package_files.py checks the list). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- message classes by name in the bag reader (the PyPI wheels lack it; it falls back to imports) -->
  <exec_depend>rosidl_runtime_py</exec_depend>
  <!-- launch/stack.launch.py and launch/plant.launch.py (ros2 launch path_tracking_mpc ...) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- osqp, daqp and mcap have no rosdep key: `pip install osqp daqp mcap` (see README, "Ways in") -->
  <!-- optional, no rosdep key: numba compiles the plant's RK4 (plant.compiled: true, ~15x faster);
       `pip install numba`. Without it the plant runs in pure Python after a warning. -->
  <!-- optional (pip): tqdm (progress bars), zstandard and lz4 (reading compressed bags),
       foxglove (foxglove-sdk: the live Foxglove bridge), distributed (dask[distributed]: sweeps on a
       Dask scheduler), cvxpy (ptmpc bench), rosbags (ptmpc faults' second bag reader) -->

  <test_depend>python3-pytest</test_depend>
  <!-- tests, no rosdep key (pip, requirements-dev.txt): rosbags (the independent bag reader), mcap,
       daqp, distributed; ruff for test/lint (the lint, instead of ament_flake8) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
