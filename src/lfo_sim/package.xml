<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lfo_sim</name>
  <version>0.1.0</version>
  <description>The vacuum-cleaner grid world, its five experts, and the simulator and expert nodes.</description>
  <maintainer email="lfo@example.com">lfo developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every import of the package's modules has an entry here; tests/test_manifests.py checks it. -->
  <exec_depend>lfo_msgs_py</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- The simulator publishes /lfo/map and /lfo/dirt, resolving their message classes from the contract's
       type names at run time (no import statement names these two packages). -->
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
