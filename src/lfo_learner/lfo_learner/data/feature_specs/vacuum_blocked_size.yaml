# lfo feature spec: vacuum_blocked.yaml (per beam: sees dirt, is blocked) plus the vacuum's own size, an
# episode feature read from the episode description on /lfo/episode (as in vacuum_size.yaml). The spec ZZ drives
# with (docs/feature_cpts.md, "Blocked" and "Which spec each behaviour drives with"): ZZ's row change is the
# vacuum's size, which nothing in the scan tells.
#
# A feature with `helper: true` is read by derived features and left out of x_t. A derived feature is
# `{name, all: [F...], none: [G...]}`: 1 where every F is non-zero and no G is. An episode feature is
# `{name, episode: KEY, threshold|bins|values, default?}`. Needs `version: 3` (a version-2 reader would ignore
# the derived keys and misread x_t) and the `episodes` topic.
name: vacuum-blocked-size
description: "Per beam right, up, left, down: sees dirt, and is blocked (adjacent, no dirt): 8 binary features
  from the paper's scan; the vacuum's size from the episode description; and the paper's 5 actions."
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
  - {name: big_vacuum, episode: vacuum_size, threshold: {op: ">=", value: 2}, default: 1}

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
