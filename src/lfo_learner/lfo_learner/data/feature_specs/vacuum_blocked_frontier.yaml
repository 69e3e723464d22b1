# lfo feature spec: vacuum_blocked.yaml (per beam: sees dirt, is blocked) plus the frontier of
# vacuum_frontier.yaml, dead-reckoned with the derived blocked bits (docs/feature_cpts.md, "Blocked" and "The
# frontier"). The frontier's bits are vacuum_frontier's, step for step; only the perception is re-encoded.
#
# A feature with `helper: true` is read by derived features and left out of x_t. A derived feature is
# `{name, all: [F...], none: [G...]}`: 1 where every F is non-zero and no G is. History rules name features of
# x_t (here the derived ones). Needs `version: 3` (a version-2 reader would ignore these keys and misread x_t).
name: vacuum-blocked-frontier
description: "Per beam right, up, left, down: sees dirt, and is blocked (adjacent, no dirt): 8 binary features
  from the paper's scan; 4 history features (per move: is it the first step toward the nearest cell not yet
  covered in this episode?); and the paper's 5 actions."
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

history:
  - name: frontier
    coverage:
      output: frontier
      moves: {up: [0, 1], down: [0, -1], left: [-1, 0], right: [1, 0]}
      blocked:
        up: {when: up_blocked}
        down: {when: down_blocked}
        left: {when: left_blocked}
        right: {when: right_blocked}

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
