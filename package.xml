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
    Also needed at run time, but pip-only: the Python packages `mcap` and `rosbags` (bag writing
    and reading without rosbag2). rosdistro's rosdep/python.yaml has no key for either (no
    python3-mcap, python3-rosbags or *-pip key), so they are not listed here: rosdep would reject
    an unknown key. Install them with `pip install mcap rosbags` (setup.py's install_requires
    does it for pip installs), or add a local rosdep rule with a pip entry for each.
  -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
