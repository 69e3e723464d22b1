"""The differential-drive world: a room, the robot's true state, and its sensors at their rates.

Why the rates are integer divisors of one base tick: simulated time then advances in exact steps
(``t_k = k / tick_hz``), every sensor fires on a known subset of ticks, and a DDS run can stamp its messages from
the tick index alone and be compared with the pure core message by message.

Randomness: the lidar and the odometry each draw from their own stream, seeded with
``[seed, episode_index, stream]``, and each draws a fixed amount per reading; changing one sensor's noise level
never shifts the other's numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lfo_sim.diffdrive.geometry import clearance
from lfo_sim.diffdrive.kinematics import Motion, Pose, RobotConfig, move, wrap
from lfo_sim.diffdrive.lidar import Lidar, LidarConfig
from lfo_sim.diffdrive.perception import Odometry, Scan
from lfo_sim.diffdrive.rooms import RoomSpec

LIDAR_STREAM, ODOM_STREAM = 1, 2
#: Where the lidar sits on the robot, (x, z) in ``base_link`` (``base_link -> base_scan`` on /tf_static). The rays
#: are cast from the robot's centre, so x is 0; z (a TurtleBot3's lidar height) only places the scan for viewers.
LIDAR_MOUNT: tuple[float, float] = (0.0, 0.17)


@dataclass(frozen=True)
class Rates:
    """Base tick and sensor/command rates in Hz; each rate must divide ``tick_hz``."""

    tick_hz: float = 20.0
    scan_hz: float = 5.0
    odom_hz: float = 20.0
    cmd_hz: float = 10.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tick_hz) and self.tick_hz > 0):
            raise ValueError(f"tick_hz must be a positive number, got {self.tick_hz}")
        for k in ("scan_hz", "odom_hz", "cmd_hz"):
            v = getattr(self, k)
            every = self.tick_hz / v if (math.isfinite(v) and v > 0) else 0.0
            if every < 1 or abs(every - round(every)) > 1e-9:
                raise ValueError(f"{k}={v} must be tick_hz ({self.tick_hz}) divided by a whole number")

    @property
    def dt(self) -> float:
        return 1.0 / self.tick_hz

    def every(self, hz: float) -> int:
        return int(round(self.tick_hz / hz))

    @property
    def scan_every(self) -> int:
        return self.every(self.scan_hz)

    @property
    def odom_every(self) -> int:
        return self.every(self.odom_hz)

    @property
    def cmd_every(self) -> int:
        return self.every(self.cmd_hz)


@dataclass(frozen=True)
class OdomNoise:
    """Per-reading Gaussian noise on odometry (standard deviations; all 0 = the true state)."""

    xy_std: float = 0.0
    theta_std: float = 0.0
    linear_std: float = 0.0
    angular_std: float = 0.0

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"odometry noise {k} must be >= 0, got {v}")


class DiffDriveWorld:
    """One room, one robot: true pose and velocity, bumps, and the scan / odometry it would publish."""

    def __init__(self, room: RoomSpec, robot: RobotConfig | None = None, lidar: LidarConfig | None = None,
                 odom_noise: OdomNoise | None = None, seed: int = 0, episode_index: int = 0):
        self.room = room
        self.robot = robot or RobotConfig()
        self.lidar = Lidar(room.segments, lidar)
        self.odom_noise = odom_noise or OdomNoise()
        self.seed, self.episode_index = int(seed), int(episode_index)
        start_clear = clearance(room.start[:2], room.segments)
        if start_clear < self.robot.radius:
            raise ValueError(f"room {room.name!r}: the start is {start_clear:.3f} m from an obstacle, less than the "
                             f"robot radius {self.robot.radius} m")
        self.reset()

    def reset(self) -> None:
        """Back to the room's start pose, at rest, with fresh noise streams."""
        self.pose: Pose = self.room.start
        self.v, self.w = 0.0, 0.0
        self.bumps = 0
        self.distance = 0.0
        self.lidar_rng = np.random.default_rng([self.seed, self.episode_index, LIDAR_STREAM])
        self.odom_rng = np.random.default_rng([self.seed, self.episode_index, ODOM_STREAM])

    def step(self, v: float, w: float, dt: float) -> Motion:
        """Execute the command (saturated at the robot's limits) for ``dt``; stops at contact (a bump)."""
        v, w = self.robot.clip(v, w)
        m = move(self.pose, v, w, dt, self.room.segments, self.robot.radius)
        self.distance += abs(m.v) * dt
        self.pose, self.v, self.w = m.pose, m.v, m.w
        self.bumps += int(m.bumped)
        return m

    def clearance(self) -> float:
        """Distance from the robot's centre to the nearest obstacle (>= radius always)."""
        return clearance(self.pose[:2], self.room.segments)

    def scan(self, time: float) -> Scan:
        """The scan the lidar publishes now (one draw of the lidar stream)."""
        c = self.lidar.config
        return Scan(self.lidar.scan(self.pose, self.lidar_rng), c.angle_min, c.angle_increment, c.range_min,
                    c.range_max, time)

    def odometry(self, time: float) -> Odometry:
        """Odometry now: the true pose and the last tick's average twist, plus the configured noise."""
        n = self.odom_noise
        z = self.odom_rng.standard_normal(5)
        x, y, th = self.pose
        return Odometry((x + n.xy_std * float(z[0]), y + n.xy_std * float(z[1]), wrap(th + n.theta_std * float(z[2]))),
                        (self.v + n.linear_std * float(z[3]), self.w + n.angular_std * float(z[4])), time)
