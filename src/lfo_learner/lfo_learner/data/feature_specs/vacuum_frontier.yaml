# lfo feature spec: the paper's vacuum world (feature_specs/default.yaml) plus history features dead-reckoned
# from its perception and its executed actions: the frontier, the way to the nearest cell not yet covered in
# this episode (docs/feature_cpts.md, "The frontier").
#
# A history feature set is `{name, coverage: {moves: {ACTION: [dx, dy]}, blocked: {ACTION: {when: F,
# unless: G}}, output: covered | frontier}}`: F and G are message features (non-zero = true). It needs
# `version: 2`.
name: vacuum-frontier
description: "The paper's 8 binary perception features (per beam right, up, left, down: sees dirt, is adjacent),
  4 history features (per move: is it the first step toward the nearest cell not yet covered in this
  episode?), and the paper's 5 actions."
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

# History features are computed from the episode so far, after every other feature in x_t. `coverage` dead-
# reckons the vacuum's cell along the executed actions: each move has its displacement, and a move the step's
# perception shows blocked (the beam is adjacent and is not dirt, exactly the world's rule) leaves the cell.
# With `output: frontier`, `frontier_<move>` is 1 where the move is the first step of a shortest way to the
# nearest cell not yet occupied (found through the occupied cells; the way may cross cells not yet seen, taken
# to be open; ties in the moves' order below, which is the explorer's; the target is kept until reached), and
# all 0 once every cell next to the covered ones is covered or a wall. It adds nothing the stream did not show;
# it hands the model the way out of the map of where it has been, which the explorer (EXP) plans on and |C|
# hidden states cannot hold on a 32x32 map. (`output: covered`, vacuum_coverage.yaml, adds nothing beside it on
# the development maps.)
history:
  - name: frontier
    coverage:
      output: frontier
      moves: {up: [0, 1], down: [0, -1], left: [-1, 0], right: [1, 0]}
      blocked:
        up: {when: up_near, unless: up_dirt}
        down: {when: down_near, unless: down_dirt}
        left: {when: left_near, unless: left_dirt}
        right: {when: right_near, unless: right_dirt}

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
