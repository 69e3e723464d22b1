# lfo feature spec: the paper's vacuum world (feature_specs/default.yaml) plus one episode feature, the
# vacuum's own size, read from the episode description on /lfo/episode (`vacuum_size`: 1 for the 1x1 vacuum,
# 2 for the 2x2 one). The vacuum's perception is the same for both sizes, but a ZZ row change is `vacuum_size`
# steps long: without the size, the first row change of a run cannot tell them apart (docs/feature_cpts.md,
# "The vacuum's size, an episode feature").
#
# An episode feature is `{name, episode: KEY, threshold|bins|values, default?}`: KEY is a dotted path into the
# episode description (std_msgs/String JSON); every step of the episode gets its value, after the message
# features in x_t. `default` stands in where a description lacks the key (a bag recorded before it existed).
# Episode features need `version: 2` and the `episodes` topic.
name: vacuum-size
description: "The paper's 8 binary perception features (per beam right, up, left, down: sees dirt, is adjacent),
  the vacuum's size from the episode description, and the paper's 5 actions."
version: 2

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
  - {name: big_vacuum, episode: vacuum_size, threshold: {op: ">=", value: 2}, default: 1}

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
