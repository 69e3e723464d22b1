<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lfo_msgs_py</name>
  <version>0.1.0</version>
  <description>The lfo ROS 2 contract: topic names, message types, QoS profiles and codecs.</description>
  <maintainer email="lfo@example.com">lfo developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every import of the package's modules has an entry here; tests/test_manifests.py checks it. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- The package of every contract topic type (contract.py names them, codecs.py builds them). -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>lfo_interfaces</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
