<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>isolation_monitor</name>
  <version>0.1.0</version>
  <description>
    Watches the vibration-isolation system of a spacecraft test facility: rigid-body model of the
    spring-supported block, automatic operational modal identification from accelerometers, and
    comparison against the model published as diagnostics with an interlock signal.
  </description>
  <maintainer email="isolation-monitor@example.org">isolation_monitor developers</maintainer>
  <license>Apache-2.0</license>

  <!-- exactly what the code imports and the launch file starts (test/test_package.py compares them) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- /tf_static where a ROS install has it (ros/markers.py; the import is guarded: not on PyPI) -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>diagnostic_aggregator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosbags is on PyPI only: rosdep installs it with pip; on Ubuntu Noble (PEP 668) that needs
       PIP_BREAK_SYSTEM_PACKAGES=1, or a virtual environment (README, "colcon route") -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
