<?xml version="1.0"?>
<!-- Record demonstrations: simulator + expert + recorder (what `lfo dataset record` runs for one expert).

  ros2 launch lfo_learner record.launch.xml expert:=zz map:=8x8,8x8-2 episodes:=2 output_dir:=bags
  ros2 launch lfo_learner record.launch.xml namespace:=/robot2     # a second world beside the first

The recorder takes the world's contract topics (and /tf, /tf_static) with /clock as the log time, so each bag
lasts its sim time. Who waits for whom: the simulator starts once its two scan readers (expert, recorder) are
matched; the expert acts once its cmd_vel readers (simulator, recorder) and its state reader (recorder) are. -->
<launch>
  <arg name="namespace" default="/" description="ROS namespace of the whole world (topics are relative)"/>
  <arg name="expert" default="zz" description="rnd, str, zz, seq, exp"/>
  <arg name="map" default="8x8" description="map name or path; a comma-separated list cycles over episodes"/>
  <arg name="episodes" default="1"/>
  <arg name="steps" default="1000"/>
  <arg name="seed" default="0"/>
  <arg name="output_dir" default="bags"/>
  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="lfo_learner" exec="recorder" name="recorder" output="screen">
      <param name="output_dir" value="$(var output_dir)"/>
      <param name="log_time" value="sim"/>
    </node>
    <node pkg="lfo_sim" exec="expert" name="expert" output="screen">
      <param name="expert" value="$(var expert)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="min_subscribers" value="2"/>
      <param name="min_state_subscribers" value="1"/>
    </node>
    <node pkg="lfo_sim" exec="simulator" name="simulator" output="screen">
      <param name="map" value="$(var map)"/>
      <param name="episodes" value="$(var episodes)"/>
      <param name="steps" value="$(var steps)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="expert" value="$(var expert)"/>
      <param name="min_subscribers" value="2"/>
    </node>
  </group>
</launch>
