"""The plan of a robot-world simulator session, as plain data: which rooms, which ticks, which stamps.

Pure Python (no rclpy), shared by the simulator node, the demonstrator node (which rebuilds the room and the
rates from the announced :class:`~lfo_msgs_py.episode.Episode`) and tests that replay a session in the core.

Time: an episode's step is one *base tick* (``step_period`` = 1 / ``tick_hz``, 0.05 s by default), so every
message of the episode (odometry each tick, scans every 4th, commands every 2nd) has a stamp the episode holds.
Ticks are numbered from 1 across the session (stamp 0 means "unstamped" to a recorder), so stamps never repeat.

Extra fields of the description (``Episode.extra``): ``world`` = ``diffdrive``, ``room``, ``demonstrator``,
``rates`` (tick/scan/odom/cmd Hz), ``seconds``, ``commands`` (control ticks in the episode) and ``counts``
(``{cmd_vel topic: commands}``: how many unstamped commands belong to the episode, so a recorder can route
them by order; see ``lfo_learner.bag.routing``). ``map`` holds the room name, ``map_text`` the room file text.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lfo_msgs_py.codecs import step_stamp_ns
from lfo_msgs_py.episode import Episode
from lfo_sim.diffdrive.rooms import RoomSpec, format_room, load_room, parse_room
from lfo_sim.diffdrive.world import Rates

WORLD = "diffdrive"


def command_ticks(ticks: int, rates: Rates) -> int:
    """How many control ticks (commands) ``ticks`` base ticks hold (tick 0 is one)."""
    return -(-int(ticks) // rates.cmd_every)


@dataclass(frozen=True)
class RobotEpisodePlan:
    """One episode of a robot session: its room, its ticks and stamps, and the :class:`Episode` announcing it."""

    index: int
    room: RoomSpec
    ticks: int
    first_tick: int  # session-wide number of this episode's tick 0
    rates: Rates
    description: Episode

    def stamp_ns(self, k: int) -> int:
        """Stamp of base tick ``k`` (0-based) of this episode."""
        return step_stamp_ns(self.first_tick + k, self.rates.dt)

    @property
    def commands(self) -> int:
        return command_ticks(self.ticks, self.rates)


def plan_robot_session(rooms: list[str], *, episodes: int, seconds: float, seed: int, demonstrator: str = "unknown",
                       rates: Rates | None = None, cmd_topic: str = "/cmd_vel") -> list[RobotEpisodePlan]:
    """Episodes cycle through ``rooms`` (names or paths), ``seconds`` of sim time each."""
    rates = rates or Rates()
    specs = [load_room(r) for r in rooms]
    ticks = int(round(float(seconds) * rates.tick_hz))
    if ticks < 1:
        raise ValueError(f"an episode of {seconds} s has no tick at {rates.tick_hz} Hz")
    plans = []
    for i in range(int(episodes)):
        spec = specs[i % len(specs)]
        first = 1 + i * (ticks + 1)  # one spare tick: the closing /clock of an episode is not the next one's
        desc = robot_episode_description(spec, demonstrator, seed, i, ticks, rates, first, cmd_topic)
        plans.append(RobotEpisodePlan(i, spec, ticks, first, rates, desc))
    return plans


def robot_episode_description(spec: RoomSpec, demonstrator: str, seed: int, index: int, ticks: int, rates: Rates,
                              first_tick: int = 1, cmd_topic: str = "/cmd_vel") -> Episode:
    """What the robot simulator announces on /lfo/episode (one definition: the session plans and the closed
    loop's :meth:`lfo_sim.diffdrive.env.DiffDriveEnv.episode` both build it here)."""
    n_cmd = command_ticks(ticks, rates)
    extra: dict[str, Any] = {
        "world": WORLD, "room": spec.name, "demonstrator": demonstrator, "seconds": ticks * rates.dt,
        "rates": {"tick_hz": rates.tick_hz, "scan_hz": rates.scan_hz, "odom_hz": rates.odom_hz,
                  "cmd_hz": rates.cmd_hz},
        "commands": n_cmd, "counts": {cmd_topic: n_cmd},
    }
    return Episode(id=f"{demonstrator}-{spec.name}-{seed}-{index}", index=index, map=spec.name,
                   map_text=format_room(spec), expert=demonstrator, seed=seed, steps=ticks,
                   step_period=rates.dt, start_stamp_ns=step_stamp_ns(first_tick, rates.dt), extra=extra)


def episode_room(desc: Episode) -> RoomSpec:
    """The room of an announced robot episode, rebuilt from its ``map_text`` (RoomError if malformed)."""
    return parse_room(desc.map_text, desc.map or "?")


def episode_rates(desc: Episode) -> Rates:
    """The rates of an announced robot episode (ValueError if malformed)."""
    r = desc.extra.get("rates") or {}
    if not isinstance(r, dict):
        raise ValueError(f"episode {desc.id!r}: rates is not an object")
    return Rates(**{k: float(v) for k, v in r.items() if k in ("tick_hz", "scan_hz", "odom_hz", "cmd_hz")})


def is_robot_episode(desc: Episode) -> bool:
    return desc.extra.get("world") == WORLD
