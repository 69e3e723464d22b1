<?xml version="1.0"?>
<!-- Predict live: simulator + expert + learner (predict mode) + recorder, the belief recorded with the world.

  ros2 launch lfo_learner predict.launch.xml model_path:=zz.npz map:=8x8-4 expert:=zz

The learner watches the expert (scan and cmd_vel) and publishes /lfo/predicted/{cmd_vel,action_probs,belief}
and /lfo/learner/status; the recorder keeps the world's topics and the predictions (types as the learner
offers them). The simulator waits for three scan readers (expert, learner, recorder). -->
<launch>
  <arg name="namespace" default="/" description="ROS namespace of the whole world (topics are relative)"/>
  <arg name="model_path" description="model file written by lfo train"/>
  <arg name="expert" default="zz"/>
  <arg name="map" default="8x8-4"/>
  <arg name="steps" default="1000"/>
  <arg name="seed" default="0"/>
  <arg name="output_dir" default="runs/predict/bags"/>
  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="lfo_learner" exec="recorder" name="recorder" output="screen">
      <param name="output_dir" value="$(var output_dir)"/>
      <param name="topics" value-sep=","
             value="/clock,lfo/scan,lfo/cmd_vel,lfo/pose,lfo/map,lfo/dirt,lfo/episode,lfo/expert/state,tf,tf_static,lfo/predicted/cmd_vel,lfo/predicted/action_probs,lfo/predicted/belief"/>
    </node>
    <node pkg="lfo_learner" exec="learner" name="learner" output="screen">
      <param name="model_path" value="$(var model_path)"/>
      <param name="mode" value="predict"/>
    </node>
    <node pkg="lfo_sim" exec="expert" name="expert" output="screen">
      <param name="expert" value="$(var expert)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="min_subscribers" value="3"/>
      <param name="min_state_subscribers" value="1"/>
    </node>
    <node pkg="lfo_sim" exec="simulator" name="simulator" output="screen">
      <param name="map" value="$(var map)"/>
      <param name="steps" value="$(var steps)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="expert" value="$(var expert)"/>
      <param name="min_subscribers" value="3"/>
    </node>
  </group>
</launch>
