# lfo feature spec for a TurtleBot3-style robot (LDS-01/02 lidar, 360 beams at 5 Hz; unstamped /cmd_vel Twist).
#
# Keys are documented in README.md next to this file. Choices, and why:
# - the step clock is /scan: one step per scan (5 Hz), the rate at which the robot perceives anything new;
# - perception: what is ahead, then 7 sectors of 45 degrees (beam 0 = straight ahead, counter-clockwise).
#   `ahead` is the corridor distance: the nearest return inside the strip |y| < 0.135 m that driving straight
#   sweeps (the robot's half width with a margin; set your own), from the front half of the scan. Why not the
#   front sector's minimum: a sector is too narrow near and too wide far, and what the robot will hit is what
#   a driver decides on; on the development rooms it took LfODBN's change-point accuracy from 48.5 % to 50.9 %
#   (docs/feature_cpts.md, "The corridor ahead"). The sectors are reduced to their minimum range. Each feature
#   is cut into 3 bins whose 2 edges are learned from the demonstrations (supervised bins, README.md): of its
#   95 quantile edges, those that best tell when the demonstrator changes its action. Hand-set edges (near
#   < 0.35 m, far >= 1.0 m) put a turn's onset inside a bin: on the development rooms the learned edges took
#   LfODBN's change-point accuracy from 34 % to 48 % on average (docs/feature_cpts.md, "Supervised bins");
#   write `bins: [0.35, 1.0]` for fixed ones. inf (no return), 0 (no return on some LDS firmware) and values
#   below range_min count as range_max (no return: in a corridor, nothing to hit); NaN beams are ignored.
#   3^8 = 6561 joint perceptions is the most a few minutes of teleoperation can fill; drop to 4 features
#   (ahead/left/back/right) for less data;
# - actions: linear.x and angular.z of /cmd_vel in bins (|v| < 0.01 m/s still, |w| < 0.1 rad/s straight:
#   turtlebot3_teleop's smallest steps) and 4 named actions; reversing is in no action's bins (add one if
#   your robot backs up). /cmd_vel is geometry_msgs/Twist without a header, so its time is the bag's log time;
#   the step's action is the first command of [scan, next scan) (the one decided at the scan), else the
#   command in force (teleop publishes on key presses only and the base keeps the last command).
name: turtlebot3-lds
description: "TurtleBot3 with a 360-beam LDS: the corridor ahead and 7 sector minima in 3 learned range bins; forward / turn_left / turn_right /
  stop from /cmd_vel (Twist, log time). One step per /scan."
version: 2

perception:
  topic: /scan
  type: sensor_msgs/msg/LaserScan
  stamp: header.stamp

features:
  - {name: ahead, field: "ranges[270:90]", reduce: corridor, half_width: 0.135,
     bins: {quantiles: 96, supervised: 3}}
  - {name: front_left, field: "ranges[23:68]", reduce: min, bins: {quantiles: 96, supervised: 3}}
  - {name: left, field: "ranges[68:113]", reduce: min, bins: {quantiles: 96, supervised: 3}}
  - {name: back_left, field: "ranges[113:158]", reduce: min, bins: {quantiles: 96, supervised: 3}}
  - {name: back, field: "ranges[158:203]", reduce: min, bins: {quantiles: 96, supervised: 3}}
  - {name: back_right, field: "ranges[203:248]", reduce: min, bins: {quantiles: 96, supervised: 3}}
  - {name: right, field: "ranges[248:293]", reduce: min, bins: {quantiles: 96, supervised: 3}}
  - {name: front_right, field: "ranges[293:338]", reduce: min, bins: {quantiles: 96, supervised: 3}}

action:
  topic: /cmd_vel
  type: geometry_msgs/msg/Twist
  time: log
  rule: bins
  axes:
    - {name: v, field: linear.x, bins: [-0.01, 0.01], labels: [back, still, ahead]}
    - {name: w, field: angular.z, bins: [-0.1, 0.1], labels: [right, straight, left]}
  actions:
    - {name: forward, v: ahead, w: straight}
    - {name: turn_left, v: [still, ahead], w: left}
    - {name: turn_right, v: [still, ahead], w: right}
    - {name: stop, v: still, w: straight}

pairing:
  by: time
  clock: {topic: /scan, period: 0.25}
  stale: drop
  action: {select: first, fallback: hold}  # the command decided at the scan (the expert state of that tick)

# our robot world records the demonstrator's true state and its episodes (a real robot's bag has neither: both
# are optional, and a bag without them loads the same)
expert_state:
  topic: /lfo/expert/state

episodes:
  topic: /lfo/episode
