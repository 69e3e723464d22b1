<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lfo_learner</name>
  <version>0.1.0</version>
  <description>Learning from observation: MCAP traces, LfODBN/IOHMM by EM, baselines, and the recorder, player and learner nodes.</description>
  <maintainer email="lfo@example.com">lfo developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every import of the package's modules has an entry here, or a comment saying why not;
       tests/test_manifests.py checks it. -->
  <exec_depend>lfo_msgs_py</exec_depend>
  <!-- Never imported (the learner learns from bags and topics only), but `lfo demo`, `lfo dataset record`
       and `lfo bench lockstep` start its simulator and expert executables. -->
  <exec_depend>lfo_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- The recorder and player resolve every recorded contract type by name at run time (/lfo/map, /lfo/dirt). -->
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- No rosdep key in rosdistro's rosdep/python.yaml (neither a system nor a -pip key), so none is declared
       for: mcap, rosbags, rich, hmmlearn (`lfo bench em`), zstandard and lz4 (MCAP chunk compression).
       numba has a key, python3-numba, but it resolves only on Debian and Ubuntu bionic/focal, not on Jazzy's
       noble, where `rosdep install` would fail on it. All of these are in setup.py's install_requires and
       pinned in requirements.txt (pip). Optional, imported only when present: torch (GRU baseline,
       extras "gru") and threadpoolctl (a scikit-learn dependency). -->

  <exec_depend>lfo_interfaces</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
