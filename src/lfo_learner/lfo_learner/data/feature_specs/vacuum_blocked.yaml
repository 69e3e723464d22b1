# lfo feature spec: the paper's vacuum world (feature_specs/default.yaml) with each beam's "adjacent" bit
# replaced by "blocked", the world's own rule for a move that cannot be made: the beam is adjacent and does not
# see dirt (docs/feature_cpts.md, "Blocked").
#
# Why: a log-linear CPT has one weight per feature value and cannot form "adjacent and not dirt". With the
# paper's bits, dirt next to the vacuum reads as a wall next to it plus dirt in view, and the wall's weight
# cancels the dirt's. Here dirt next to the vacuum is "dirt in view, not blocked", like dirt further on, and a
# wall is "blocked". What is lost is only whether visible dirt is next to the vacuum or further on.
#
# A feature with `helper: true` is read by derived features and left out of x_t. A derived feature is
# `{name, all: [F...], none: [G...]}`: 1 where every F is non-zero and no G is (F, G: message features of
# fixed rules). x_t lists the message features that are not helpers, then the derived ones. Needs `version: 3`
# (a version-2 reader would ignore these keys and misread x_t).
name: vacuum-blocked
description: "Per beam right, up, left, down: sees dirt, and is blocked (adjacent, no dirt): 8 binary features
  from the paper's scan, and the paper's 5 actions."
version: 3

perception:
  topic: /lfo/scan
  type: sensor_msgs/msg/LaserScan
  stamp: header.stamp

features:
  - {name: right_dirt, field: "intensities[0]", threshold: {op: ">=", value: 0.5}}
  - {name: right_near, field: "ranges[0]", threshold: {op: "<=", value: 1.5}, helper: true}
  - {name: up_dirt, field: "intensities[1]", threshold: {op: ">=", value: 0.5}}
  - {name: up_near, field: "ranges[1]", threshold: {op: "<=", value: 1.5}, helper: true}
  - {name: left_dirt, field: "intensities[2]", threshold: {op: ">=", value: 0.5}}
  - {name: left_near, field: "ranges[2]", threshold: {op: "<=", value: 1.5}, helper: true}
  - {name: down_dirt, field: "intensities[3]", threshold: {op: ">=", value: 0.5}}
  - {name: down_near, field: "ranges[3]", threshold: {op: "<=", value: 1.5}, helper: true}

derived:
  - {name: right_blocked, all: [right_near], none: [right_dirt]}
  - {name: up_blocked, all: [up_near], none: [up_dirt]}
  - {name: left_blocked, all: [left_near], none: [left_dirt]}
  - {name: down_blocked, all: [down_near], none: [down_dirt]}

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
