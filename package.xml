<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>exo_afoftsmc</name>
  <version>0.1.0</version>
  <description>
    ROS 2 node suite for rehabilitation-exoskeleton gait tracking with adaptive fractional-order
    terminal sliding mode control (after Zhou et al. 2023): gait reference, simulated 2-DOF leg,
    AFOFTSMC/CSMC/FTSMC controller, and rosbag2 (MCAP) record, replay and analysis tools.
  </description>
  <maintainer email="exo-afoftsmc@example.com">exo_afoftsmc team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!--
    The bag libraries are pip packages; rosdistro's rosdep/python.yaml has pip keys for them:
    python3-rosbags-pip (rosbags) and mcap-ros2-support, which installs `mcap` (what
    exo_afoftsmc/bags/reader.py and repair.py import) as its dependency. reader.py also imports
    `zstandard`: rosdep has no key for that Python module, and it comes with mcap. setup.py's
    install_requires lists all of them for pip installs.
  -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- exo_foxglove imports `foxglove` (PyPI foxglove-sdk), which has no rosdep key: setup.py's
       install_requires brings it for pip installs; on a colcon install, pip install it.
       The same holds for `numba` (the batched offline core's compiled RK4; optional: without
       it the Monte-Carlo study integrates in numpy, with the same results). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <!-- pytest-rerunfailures (the `flaky` marker) has no rosdep key: setup.py's `test` extra. -->
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
