# lfo feature spec: how the messages of a bag become the discrete features x_t and actions y_t of a trace.
#
# This default reproduces the paper's vacuum world (4-beam /lfo/scan, 5 actions on /lfo/cmd_vel). To learn
# from another robot's bag, copy this file, change topics, types, field paths and rules, and pass it with
# `lfo train --feature-spec my_robot.yaml` (the learner node: -p feature_spec:=my_robot.yaml). No code needed.
#
# perception.topic / .type   the topic whose messages give x_t, and its ROS type (checked against the bag)
# perception.stamp           field path of the stamp that pairs perception and action (builtin_interfaces/Time)
# features[]                 one discrete feature each, in this order:
#   name                     column name (free text, unique)
#   field                    field path into the message: `a.b.c`, `ranges[0]` (negative index counts from the end)
#   one rule:
#     threshold: {op: ">=", value: 0.5}   -> 1 if (field op value) else 0      (ops: >= > <= < == !=)
#     bins: [b1, b2, ...]                 -> 0 if v < b1, 1 if b1 <= v < b2, ..., len(bins) if v >= last
#     values: [v0, v1, ...]               -> index of the value that equals v (unknown value: error)
# action.topic / .type / .stamp  as for perception, for the topic whose messages give y_t
# action.rule                planar_twist: the 5 vacuum actions from a planar velocity (fields x, y below):
#                              |vx|,|vy| < 0.5 -> stand; else the dominant axis: +x right, -x left, +y up, -y down
#                            discrete: the action is field `field`; `mapping` maps raw values to action names
#                              (or, without mapping, the raw integer value is the action index)
# action.names               action names in index order (planar_twist requires up, down, left, right, stand)
# pairing.by                 stamp: a perception and an action with the same stamp form one step
# expert_state (optional)    topic with the expert's true state (std_msgs/String JSON with stamp_ns, probs):
#                            gives Trace.oracle_probs and Trace.expert_state when present in the bag
# episodes (optional)        topic with the episode descriptions (std_msgs/String JSON) used to split traces
# label (optional)           teacher mode: topic with the expert's label of each step (the action topic's type and
#                            stamps) while another node drove; where recorded, y_t is the label (emission target)
#                            and the action topic gives the executed action (the transition's; docs/teacher_mode.md)
#
# version: 2 adds, for robots whose topics share no stamps (see README.md next to this file and turtlebot3.yaml):
# several perception topics, per-topic time source (`time: log` for headerless types) and `max_age`; pairing by
# time (a step clock per topic message or period; `stale: drop|hold|error`; the command in force over the step);
# reduced slices (`field: "ranges[350:10]"`, `reduce: min|max|mean|median|percentile`, inf/NaN/0 handling);
# learned bins (`bins: {quantiles: 3}`); action rules `bins` (per-axis bins, named actions) and `kmeans`; the
# planar_twist `threshold`.
name: vacuum-4beam
description: "The paper's 8 binary perception features (per beam right, up, left, down: sees dirt, is adjacent)
  and its 5 actions."
version: 1

perception:
  topic: /lfo/scan
  type: sensor_msgs/msg/LaserScan
  stamp: header.stamp

features:
  - {name: right_dirt, field: "intensities[0]", threshold: {op: ">=", value: 0.5}}
  - {name: right_near, field: "ranges[0]", threshold: {op: "<=", value: 1.5}}
  - {name: up_dirt, field: "intensities[1]", threshold: {op: ">=", value: 0.5}}
  - {name: up_near, field: "ranges[1]", threshold: {op: "<=", value: 1.5}}
  - {name: left_dirt, field: "intensities[2]", threshold: {op: ">=", value: 0.5}}
  - {name: left_near, field: "ranges[2]", threshold: {op: "<=", value: 1.5}}
  - {name: down_dirt, field: "intensities[3]", threshold: {op: ">=", value: 0.5}}
  - {name: down_near, field: "ranges[3]", threshold: {op: "<=", value: 1.5}}

action:
  topic: /lfo/cmd_vel
  type: geometry_msgs/msg/TwistStamped
  stamp: header.stamp
  rule: planar_twist
  x: twist.linear.x
  y: twist.linear.y
  names: [up, down, left, right, stand]

pairing:
  by: stamp

expert_state:
  topic: /lfo/expert/state

episodes:
  topic: /lfo/episode

label:
  topic: /lfo/expert/label
