<?xml version="1.0"?>
<!-- Control: the learned model drives the vacuum. Simulator + learner (control mode) + recorder.

  ros2 launch lfo_learner control.launch.xml model_path:=zz.npz map:=8x8-4

The learner publishes /lfo/cmd_vel itself (control_policy: sample from the predicted distribution, or argmax);
the simulator follows it in lock-step once its two scan readers (learner, recorder) are matched. -->
<launch>
  <arg name="namespace" default="/" description="ROS namespace of the whole world (topics are relative)"/>
  <arg name="model_path" description="model file written by lfo train"/>
  <arg name="control_policy" default="sample"/>
  <arg name="map" default="8x8-4"/>
  <arg name="steps" default="1000"/>
  <arg name="seed" default="0"/>
  <arg name="output_dir" default="runs/control/bags"/>
  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="lfo_learner" exec="recorder" name="recorder" output="screen">
      <param name="output_dir" value="$(var output_dir)"/>
      <param name="topics" value-sep=","
             value="/clock,lfo/scan,lfo/cmd_vel,lfo/pose,lfo/map,lfo/dirt,lfo/episode,tf,lfo/predicted/cmd_vel,lfo/predicted/action_probs,lfo/predicted/belief"/>
    </node>
    <node pkg="lfo_learner" exec="learner" name="learner" output="screen">
      <param name="model_path" value="$(var model_path)"/>
      <param name="mode" value="control"/>
      <param name="control_policy" value="$(var control_policy)"/>
      <param name="seed" value="$(var seed)"/>
    </node>
    <node pkg="lfo_sim" exec="simulator" name="simulator" output="screen">
      <param name="map" value="$(var map)"/>
      <param name="steps" value="$(var steps)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="expert" value="learner"/>
      <param name="min_subscribers" value="2"/>
    </node>
  </group>
</launch>
