<?xml version="1.0"?>
<!-- A world and its demonstrator: simulator + expert (nothing recorded; add readers with min_subscribers).

  ros2 launch lfo_sim world.launch.xml expert:=exp map:=32x32
  ros2 launch lfo_sim world.launch.xml world:=diffdrive expert:=alternating room:=box-3x3 namespace:=/robot2 -->
<launch>
  <arg name="namespace" default="/" description="ROS namespace of the whole world (topics are relative)"/>
  <arg name="world" default="grid" description="grid or diffdrive"/>
  <arg name="expert" default="zz"/>
  <arg name="map" default="8x8"/>
  <arg name="room" default="box-3x3"/>
  <arg name="episodes" default="1"/>
  <arg name="steps" default="1000"/>
  <arg name="seconds" default="60.0"/>
  <arg name="seed" default="0"/>
  <arg name="min_subscribers" default="1" description="scan readers the simulator waits for"/>
  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="lfo_sim" exec="expert" name="expert" output="screen">
      <param name="world" value="$(var world)"/>
      <param name="expert" value="$(var expert)"/>
      <param name="seed" value="$(var seed)"/>
    </node>
    <node pkg="lfo_sim" exec="simulator" name="simulator" output="screen">
      <param name="world" value="$(var world)"/>
      <param name="map" value="$(var map)"/>
      <param name="room" value="$(var room)"/>
      <param name="episodes" value="$(var episodes)"/>
      <param name="steps" value="$(var steps)"/>
      <param name="seconds" value="$(var seconds)"/>
      <param name="seed" value="$(var seed)"/>
      <param name="expert" value="$(var expert)"/>
      <param name="min_subscribers" value="$(var min_subscribers)"/>
    </node>
  </group>
</launch>
