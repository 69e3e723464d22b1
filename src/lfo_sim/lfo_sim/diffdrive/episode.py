"""Run one demonstrator in one room in pure Python: the reference loop a DDS run is compared with.

The order of operations of a base tick k = 0..ticks-1 (time ``t_k = k * dt``) is the contract; the simulator and
demonstrator nodes reproduce it over DDS::

    world.reset(); demo.reset(room, episode_index)
    for k in range(ticks):
        if k % odom_every == 0: odom  = world.odometry(t_k)     # /odom      (true pose + noise)
        if k % scan_every == 0: scan  = world.scan(t_k)         # /scan      (from the pose at t_k)
        if k % cmd_every  == 0:                                 # decide on the latest scan and odometry
            state_k        = demo.state()                       #   true state before deciding
            y_k, probs_k   = demo.act(Observation(*as_received(scan, odom), t_k))   # as a node receives them
            command        = COMMANDS[y_k]                      # /cmd_vel   (in force until the next decision)
        world.step(*command, dt)                                # unicycle arc, stopped at contact (bump)

With the default rates (tick 20 Hz, odometry 20 Hz, command 10 Hz, scan 5 Hz) every scan tick is also a command
and an odometry tick, so a decision sees the scan taken at the same instant, and every other decision reuses it.

Seeds: ``seed`` drives the sensor noise (:class:`~lfo_sim.diffdrive.world.DiffDriveWorld`); the demonstrator
draws from its own seed (given when it is made, as the vacuum experts), reseeded per ``episode_index``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lfo_sim.diffdrive.demonstrators import ACTIONS, COMMANDS, N_ACTIONS, Demonstrator
from lfo_sim.diffdrive.kinematics import RobotConfig
from lfo_sim.diffdrive.lidar import LidarConfig
from lfo_sim.diffdrive.perception import Observation, as_received
from lfo_sim.diffdrive.registry import make_demonstrator
from lfo_sim.diffdrive.rooms import RoomSpec, load_room
from lfo_sim.diffdrive.world import DiffDriveWorld, OdomNoise, Rates


@dataclass
class DiffDriveRecord:
    """Everything of one episode, stream by stream (each with its tick indices and times), plus the truth.

    * per base tick (T): ``pose`` (true, at t_k before moving), ``velocity`` (average over the tick), ``bumped``;
    * scans (S): ``scan_tick``, ``scan_time``, ``ranges`` (S, beams) float32 as published;
    * odometry (O): ``odom_tick``, ``odom_time``, ``odom_pose`` (O, 3), ``odom_twist`` (O, 2) as published;
    * commands (C): ``cmd_tick``, ``cmd_time``, ``actions``, ``commands`` (C, 2) linear.x / angular.z,
      ``probs`` (C, 4) the demonstrator's distribution, ``states`` (true state before deciding),
      ``cmd_scan`` / ``cmd_odom`` the index of the scan / odometry reading the decision used.
    """

    room: str
    demonstrator: str
    seed: int
    demonstrator_seed: int
    episode_index: int
    params: dict[str, Any]
    dt: float
    rates: dict[str, float]
    pose: np.ndarray
    velocity: np.ndarray
    bumped: np.ndarray
    scan_tick: np.ndarray
    scan_time: np.ndarray
    ranges: np.ndarray
    odom_tick: np.ndarray
    odom_time: np.ndarray
    odom_pose: np.ndarray
    odom_twist: np.ndarray
    cmd_tick: np.ndarray
    cmd_time: np.ndarray
    actions: np.ndarray
    commands: np.ndarray
    probs: np.ndarray
    states: list[dict]
    cmd_scan: np.ndarray
    cmd_odom: np.ndarray
    final_pose: tuple[float, float, float]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def ticks(self) -> int:
        return len(self.bumped)

    @property
    def bumps(self) -> int:
        return int(self.bumped.sum())

    def summary(self) -> dict:
        """Small JSON-able figures of the episode."""
        dist = float(np.abs(self.velocity[:, 0]).sum() * self.dt)
        counts = np.bincount(self.actions, minlength=N_ACTIONS)
        return {"ticks": self.ticks, "seconds": self.ticks * self.dt, "scans": len(self.scan_tick),
                "commands": len(self.cmd_tick), "bumps": self.bumps, "distance_m": dist,
                "actions": {a: int(c) for a, c in zip(ACTIONS, counts)},
                "oracle_expected_accuracy": float(self.probs.max(axis=1).mean()) if len(self.probs) else float("nan")}

    def to_dict(self) -> dict:
        """JSON-able form (lists; ``inf`` ranges stay floats, so dump with ``allow_nan=True``)."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            out[k] = v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple) else v
        return out


def run_diffdrive_episode(room: RoomSpec | str, demonstrator: Demonstrator | str, ticks: int | None = None,
                          seconds: float | None = None, seed: int = 0, episode_index: int = 0,
                          rates: Rates | None = None, robot: RobotConfig | None = None,
                          lidar: LidarConfig | None = None, odom_noise: OdomNoise | None = None) -> DiffDriveRecord:
    """Run ``demonstrator`` in ``room`` for ``ticks`` base ticks (or ``seconds``; default 60 s); the loop is in
    the module docstring. Names are accepted for both (a demonstrator by name is made with ``seed``).
    """
    rates = rates or Rates()
    if ticks is not None and seconds is not None:
        raise ValueError("give ticks or seconds, not both")
    n = int(ticks) if ticks is not None else int(round((60.0 if seconds is None else float(seconds)) * rates.tick_hz))
    if n < 0:
        raise ValueError(f"ticks must be >= 0, got {n}")
    spec = load_room(room) if isinstance(room, str) else room
    demo = make_demonstrator(demonstrator, seed=seed) if isinstance(demonstrator, str) else demonstrator
    world = DiffDriveWorld(spec, robot=robot, lidar=lidar, odom_noise=odom_noise, seed=seed,
                           episode_index=episode_index)
    demo.reset(spec, episode_index)
    dt = rates.dt
    s_every, o_every, c_every = rates.scan_every, rates.odom_every, rates.cmd_every
    pose_l, vel_l, bump_l = [], [], []
    scan_t, scan_l, odom_t, odom_p, odom_v = [], [], [], [], []
    cmd_t, act_l, cmdv_l, prob_l, state_l, cmd_s, cmd_o = [], [], [], [], [], [], []
    scan = odom = None
    command = COMMANDS[3]
    for k in range(n):
        t = k * dt
        if k % o_every == 0:
            odom = world.odometry(t)
            odom_t.append(k)
            odom_p.append(odom.pose)
            odom_v.append(odom.twist)
        if k % s_every == 0:
            scan = world.scan(t)
            scan_t.append(k)
            scan_l.append(scan.ranges)
        if k % c_every == 0:
            if scan is None or odom is None:
                raise ValueError("the first command tick comes before the first scan/odometry: rates must make "
                                 "tick 0 a scan and odometry tick (they do when each divides tick_hz)")
            state_l.append(demo.state())
            action, probs = demo.act(Observation(*as_received(scan, odom), t))
            command = COMMANDS[action]
            cmd_t.append(k)
            act_l.append(action)
            cmdv_l.append(command)
            prob_l.append(probs)
            cmd_s.append(len(scan_t) - 1)
            cmd_o.append(len(odom_t) - 1)
        pose_l.append(world.pose)
        m = world.step(command[0], command[1], dt)
        vel_l.append((m.v, m.w))
        bump_l.append(m.bumped)

    beams = world.lidar.config.beams

    def arr(x: list, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        return np.array(x, dtype=dtype).reshape(shape)

    si, oi, ci = (np.array(x, dtype=np.int64) for x in (scan_t, odom_t, cmd_t))
    return DiffDriveRecord(
        room=spec.name, demonstrator=demo.name, seed=int(seed), demonstrator_seed=demo.seed,
        episode_index=int(episode_index), params=dict(demo.params), dt=dt,
        rates={"tick_hz": rates.tick_hz, "scan_hz": rates.scan_hz, "odom_hz": rates.odom_hz, "cmd_hz": rates.cmd_hz},
        pose=arr(pose_l, (n, 3), np.float64), velocity=arr(vel_l, (n, 2), np.float64),
        bumped=arr(bump_l, (n,), bool),
        scan_tick=si, scan_time=si * dt, ranges=arr(scan_l, (len(scan_l), beams), np.float32),
        odom_tick=oi, odom_time=oi * dt, odom_pose=arr(odom_p, (len(odom_p), 3), np.float64),
        odom_twist=arr(odom_v, (len(odom_v), 2), np.float64),
        cmd_tick=ci, cmd_time=ci * dt, actions=np.array(act_l, dtype=np.int64),
        commands=arr(cmdv_l, (len(cmdv_l), 2), np.float64), probs=arr(prob_l, (len(prob_l), N_ACTIONS), np.float64),
        states=state_l, cmd_scan=np.array(cmd_s, dtype=np.int64), cmd_odom=np.array(cmd_o, dtype=np.int64),
        final_pose=world.pose,
    )
