"""The recording session (``lfo_learner.bag.routing``): messages routed to one file per episode by stamp,
under DDS-like cross-topic reordering, late messages, bounded buffers and name collisions; CDR stamps."""

from __future__ import annotations

import json
import os
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from bagutil import NS, TS, make_vacuum_traces, random_message, serialize

from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.routing import RecordingSession, stamp_from_cdr
from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.errors import UnpairedStepsError
from lfo_msgs_py import contract as C


def _episode_msg(ep: dict) -> bytes:
    return serialize(TS.types["std_msgs/msg/String"](data=json.dumps(ep)), "std_msgs/msg/String")


def _session_stream(n_eps: int = 3, steps: int = 20, period: float = 0.1, seed: int = 0):
    """Messages of a simulated run as (topic, type, data, receive_ns), with DDS-like cross-topic reordering:
    the first scan of episode k+1 arrives before its /lfo/episode message, the last cmd_vel of episode k after."""
    traces = make_vacuum_traces(n_eps, steps, seed)
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"lfo-src-{os.getpid()}-{seed}.mcap"
    tmp.unlink(missing_ok=True)
    write_bag(tmp, traces, step_period=period)
    with BagReader(tmp) as r:
        msgs = [(m.topic, m.type, m.data, m.log_time_ns) for m in r.messages()]
    tmp.unlink()
    grid = TS.types["nav_msgs/msg/OccupancyGrid"]
    stream = []
    recv = 0
    ep_idx = -1
    for topic, typ, data, _log in msgs:
        if topic == C.TOPIC_EPISODE and ep_idx < 0:  # one latched map, published before the first episode
            ep_idx += 1
            start = json.loads(TS.deserialize_cdr(data, typ).data)["start_stamp_ns"]
            # the map of the episode (latched), stamped with the episode start
            hdr = TS.types["std_msgs/msg/Header"](
                stamp=TS.types["builtin_interfaces/msg/Time"](sec=start // NS, nanosec=start % NS), frame_id="map"
            )
            m = random_message("nav_msgs/msg/OccupancyGrid", np.random.default_rng(ep_idx))
            m = grid(header=hdr, info=m.info, data=np.zeros(4, dtype=np.int8))
            stream.append([C.TOPIC_MAP, "nav_msgs/msg/OccupancyGrid", serialize(m, "nav_msgs/msg/OccupancyGrid")])
        stream.append([topic, typ, data])
    # reorder: each episode message (but the first) moves after the first scan of its episode, and the
    # last cmd_vel of the previous episode moves after that episode message
    keys = [float(i) for i in range(len(stream))]
    ep_pos = [i for i, s in enumerate(stream) if s[0] == C.TOPIC_EPISODE]
    for k in ep_pos[1:]:
        j = next(i for i in range(k + 1, len(stream)) if stream[i][0] == C.TOPIC_SCAN)
        c = max(i for i in range(k) if stream[i][0] == C.TOPIC_CMD_VEL)
        keys[k], keys[c] = j + 0.5, j + 0.6
    stream = [s for _k, s in sorted(zip(keys, stream), key=lambda ks: ks[0])]
    for s in stream:
        recv += 1000
        s.append(recv)
    return traces, [tuple(s) for s in stream]


def _feed(session: RecordingSession, stream) -> None:
    for topic, typ, data, recv in stream:
        qos = C.TOPICS[topic].qos.to_rosbag2() if topic in C.TOPICS else None
        session.on_message(topic, typ, qos, data, recv, recv - 7)


def test_recording_routes_by_stamp_one_file_per_episode(tmp_path):
    traces, stream = _session_stream()
    session = RecordingSession(tmp_path, split="episode")
    _feed(session, stream)
    stats = session.close()
    files = [Path(f) for f in stats["files"]]
    assert [f.name for f in files] == ["zz-map0-0.mcap", "zz-map1-1.mcap", "zz-map0-2.mcap"]
    assert stats["not_yet_written"] == {} and stats["pending"] == 0
    assert stats["received"] == stats["written"]
    assert stats["topics"][C.TOPIC_SCAN] == {"received": 60, "written": 60, "rewritten": 0}
    assert stats["rewritten"][C.TOPIC_MAP] == 2  # the latched map repeated in files 2 and 3
    for f, tr in zip(files, traces):
        (got,) = load_traces(f)  # strict: every scan has its cmd_vel in the same file
        assert (got.x == tr.x).all() and (got.y == tr.y).all() and got.meta["id"] == tr.meta["id"]
        np.testing.assert_allclose(got.oracle_probs, tr.oracle_probs)
        with BagReader(f) as r:
            assert C.TOPIC_MAP in r.topics and r.topics[C.TOPIC_EPISODE].count == 1
            assert [e["id"] for e in r.episodes] == [tr.meta["id"]]
            m = next(r.messages([C.TOPIC_SCAN]))
            assert m.publish_time_ns == m.log_time_ns - 7  # source time = publish time, receive = log time
            assert r.topics[C.TOPIC_MAP].qos_profiles[0]["durability"] == "transient_local"


def test_recording_session_split_and_name_collisions(tmp_path):
    traces, stream = _session_stream(seed=1)
    (tmp_path / "zz-map0-1.mcap").write_bytes(b"exists")
    s = RecordingSession(tmp_path / "ep", split="episode", name_pattern="{expert}/{map}:{seed}")
    _feed(s, stream)
    names = [Path(f).name for f in s.close()["files"]]
    assert names == ["zz_map0_1.mcap", "zz_map1_2.mcap", "zz_map0_3.mcap"]
    s2 = RecordingSession(tmp_path / "ep", split="episode", name_pattern="{expert}/{map}:{seed}")
    _feed(s2, stream[:5])
    assert Path(s2.close()["files"][0]).name == "zz_map0_1-1.mcap"  # counter when the name exists

    sess = RecordingSession(tmp_path / "sess", split="session", session_pattern="run-{start}.mcap")
    _feed(sess, stream)
    stats = sess.close()
    (f,) = stats["files"]
    assert Path(f).name.startswith("run-") and stats["received"] == stats["written"]
    got = load_traces(f)
    assert [len(t) for t in got] == [len(t) for t in traces]
    assert all((a.x == b.x).all() and (a.y == b.y).all() for a, b in zip(got, traces))
    with pytest.raises(ValueError):
        RecordingSession(tmp_path, split="daily")


def test_recording_buffer_is_bounded_and_close_writes_everything(tmp_path):
    _traces, stream = _session_stream(n_eps=1, steps=30, seed=2)
    no_episode = [s for s in stream if s[0] != C.TOPIC_EPISODE]
    s = RecordingSession(tmp_path, split="episode", max_pending=10)
    _feed(s, no_episode)  # stamps never get an episode: the buffer stays bounded
    assert s.stats()["pending"] <= 10 and s.stats()["overflow"] > 0
    stats = s.close()
    assert stats["not_yet_written"] == {} and stats["unassigned"] <= 10
    assert sum(stats["written"].values()) == len(no_episode)


def test_recording_keeps_files_open_until_every_stream_has_passed_them(tmp_path):
    """A cmd_vel arriving after the next episode began still lands in its own episode's file."""
    traces, stream = _session_stream(seed=3)
    s = RecordingSession(tmp_path, split="episode", max_open_files=1)
    _feed(s, stream)
    stats = s.close()
    assert stats["late"] == 0
    assert stats["received"] == stats["written"] and stats["not_yet_written"] == {}
    for f, tr in zip(stats["files"], traces):
        (got,) = load_traces(f)
        assert (got.y == tr.y).all()


def test_recording_absorbs_a_backlog_behind_the_announcements(tmp_path):
    """Announcements (their own, quiet topic) overtake a long backlog of steps: nothing is misfiled."""
    traces, stream = _session_stream(n_eps=4, steps=150, seed=4)
    announcements = [m for m in stream if m[0] in (C.TOPIC_EPISODE, C.TOPIC_MAP)]
    steps = [m for m in stream if m[0] not in (C.TOPIC_EPISODE, C.TOPIC_MAP)]
    s = RecordingSession(tmp_path, split="episode", max_open_files=2)
    _feed(s, announcements + steps)
    stats = s.close()
    assert stats["late"] == 0 and stats["received"] == stats["written"]
    for f, tr in zip(stats["files"], traces):
        (got,) = load_traces(f)
        assert len(got) == len(tr) and (got.y == tr.y).all() and got.meta["id"] == tr.meta["id"]


def test_recording_late_messages_go_to_an_open_file_and_are_counted(tmp_path):
    """Truly late (its episode's file already closed, streams long past it): kept and counted."""
    traces, stream = _session_stream(n_eps=3, steps=150, seed=5)
    first_ep_cmd = next(i for i, m in enumerate(stream) if m[0] == C.TOPIC_CMD_VEL)
    late = stream[first_ep_cmd]
    s = RecordingSession(tmp_path, split="episode", max_open_files=1)
    _feed(s, stream[:first_ep_cmd] + stream[first_ep_cmd + 1:] + [late])
    stats = s.close()
    assert stats["late"] == 1
    assert stats["received"] == stats["written"] and stats["not_yet_written"] == {}
    with pytest.raises(UnpairedStepsError):  # ... so episode 0's file misses that action
        load_traces(stats["files"][0])


def test_stamp_from_cdr_reads_both_endiannesses():
    hdr = TS.types["std_msgs/msg/Header"](
        stamp=TS.types["builtin_interfaces/msg/Time"](sec=12, nanosec=34), frame_id="f"
    )
    pose = TS.types["geometry_msgs/msg/PoseStamped"](
        header=hdr, pose=random_message("geometry_msgs/msg/Pose", np.random.default_rng(0))
    )
    for little in (True, False):
        data = bytes(TS.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped", little_endian=little))
        assert stamp_from_cdr(data) == 12 * NS + 34
    assert stamp_from_cdr(b"\x00\x01") is None


def _robot_stream(n_eps: int = 3, n_cmd: int = 10, dt: float = 0.05, cmd_every: int = 2, counts: bool = True):
    """A robot-world run: /clock every tick (stamped), one unstamped Twist per control tick (linear.x = its
    session-wide number), with DDS-like cross-topic reordering (one topic's order kept): at odd boundaries
    episode k's last Twist arrives after episode k+1's announcement, at even ones episode k+1's first Twist
    (and k's last) before it."""
    clock_t, twist_t = TS.types["rosgraph_msgs/msg/Clock"], TS.types["geometry_msgs/msg/Twist"]
    vec = TS.types["geometry_msgs/msg/Vector3"]
    time_t = TS.types["builtin_interfaces/msg/Time"]
    ticks = n_cmd * cmd_every
    per_ep: list[list[list]] = []
    n = 0
    for i in range(n_eps):
        first = 1 + i * (ticks + 1)
        start = int(round(first * dt * NS))
        ep = {"id": f"patrol-box-0-{i}", "index": i, "map": "box", "expert": "patrol", "seed": 0, "steps": ticks,
              "step_period": dt, "start_stamp_ns": start, "world": "diffdrive"}
        if counts:
            ep["counts"] = {"/cmd_vel": n_cmd}
        msgs = [[C.TOPIC_EPISODE, "std_msgs/msg/String", _episode_msg(ep)]]
        for k in range(ticks):
            ns = int(round((first + k) * dt * NS))
            msgs.append([C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock",
                         serialize(clock_t(clock=time_t(sec=ns // NS, nanosec=ns % NS)), "rosgraph_msgs/msg/Clock")])
            if k % cmd_every == 0:
                tw = twist_t(linear=vec(x=float(n), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0))
                twist = "geometry_msgs/msg/Twist"
                msgs.append([C.TOPIC_ROBOT_CMD_VEL, twist, serialize(tw, twist)])
                n += 1
        per_ep.append(msgs)
    stream: list[list] = []
    for i, msgs in enumerate(per_ep):
        if i == 0:
            stream += msgs
            continue
        last = max(j for j, m in enumerate(stream) if m[0] == C.TOPIC_ROBOT_CMD_VEL)
        late = stream.pop(last)
        first_cmd = next(j for j, m in enumerate(msgs) if m[0] == C.TOPIC_ROBOT_CMD_VEL)
        early = msgs.pop(first_cmd)
        stream += ([msgs[0], late, early] if i % 2 else [late, early, msgs[0]]) + msgs[1:]
    return [(t, typ, d, 1000 * (j + 1)) for j, (t, typ, d) in enumerate(stream)]


def test_unstamped_commands_land_in_their_episodes_file_by_count(tmp_path):
    """Every episode file holds all of its episode's Twist commands, in order, though they cross announcements."""
    n_eps, n_cmd = 3, 10
    stream = _robot_stream(n_eps, n_cmd)
    session = RecordingSession(tmp_path, split="episode", max_open_files=1)
    _feed(session, stream)
    stats = session.close()
    assert stats["not_yet_written"] == {} and stats["late"] == 0 and stats["pending"] == 0
    files = [Path(f) for f in stats["files"]]
    assert len(files) == n_eps
    for i, f in enumerate(files):
        with BagReader(f) as r:
            got = [TS.deserialize_cdr(m.data, m.type).linear.x for m in r.messages([C.TOPIC_ROBOT_CMD_VEL])]
            assert [e["id"] for e in r.episodes] == [f"patrol-box-0-{i}"]
        assert got == [float(v) for v in range(i * n_cmd, (i + 1) * n_cmd)], f.name


def test_unstamped_topics_without_counts_still_go_to_the_newest_file(tmp_path):
    stream = _robot_stream(2, 4, counts=False)
    session = RecordingSession(tmp_path, split="episode")
    _feed(session, stream)
    stats = session.close()
    with BagReader(Path(stats["files"][1])) as r:
        assert r.topics[C.TOPIC_ROBOT_CMD_VEL].count == 5  # its 4 + the previous episode's late one (no counts)


def test_sim_log_time_is_the_newest_clock_and_a_bag_lasts_its_sim_time(tmp_path):
    """``log_time="sim"``, messages delivered in publish order (source times rise with receive times): every
    message's log time is the newest /clock received before it (0 before the first), which is then the /clock
    in force at its source time, as ``ros2 bag record --use-sim-time`` writes; the file's duration is the
    episode's sim time."""
    from lfo_learner.bag.info import bag_info

    traces, stream = _session_stream(1, 20)
    session = RecordingSession(tmp_path, split="episode", log_time="sim")
    _feed(session, stream)
    (f,) = [Path(p) for p in session.close()["files"]]
    clock, expected = 0, []
    for topic, _typ, data, _recv in stream:
        if topic == C.TOPIC_CLOCK:
            clock = max(clock, stamp_from_cdr(data) or 0)
        expected.append((topic, clock))
    with BagReader(f) as r:
        got = [(m.topic, m.log_time_ns) for m in r.messages()]
        scans = [(m.log_time_ns, stamp_from_cdr(m.data)) for m in r.messages([C.TOPIC_SCAN])]
    assert sorted(got) == sorted(expected)
    assert all(log == stamp for log, stamp in scans)  # the clock of a step goes out before its scan
    first, last = scans[0][1], scans[-1][1]
    assert bag_info(f)["duration_ns"] == last  # from 0 (before the first /clock) to the last step
    assert last - first == 19 * 100_000_000
    (got_trace,) = load_traces(f)
    assert (got_trace.x == traces[0].x).all()


def test_sim_log_time_without_a_recorded_clock_follows_on_clock(tmp_path):
    session = RecordingSession(tmp_path, split="session", log_time="sim")
    data = _episode_msg({"id": "e", "start_stamp_ns": 0, "steps": 1, "step_period": 0.1})
    session.on_clock(5 * NS)
    session.on_message("/x", "std_msgs/msg/String", None, data, 123, 123)
    session.on_clock(3 * NS)  # never backwards
    session.on_message("/x", "std_msgs/msg/String", None, data, 456, 456)
    (f,) = session.close()["files"]
    with BagReader(f) as r:
        assert [m.log_time_ns for m in r.messages()] == [5 * NS, 5 * NS]
    with pytest.raises(ValueError, match="log_time"):
        RecordingSession(tmp_path, log_time="wall")


def test_tf_messages_are_routed_by_their_first_transform_stamp(tmp_path):
    from lfo_learner.bag.routing import stamp_from_tf_cdr

    T = TS.types
    stamp = T["builtin_interfaces/msg/Time"](sec=12, nanosec=345)
    tf = T["geometry_msgs/msg/TransformStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="map"), child_frame_id="base_link",
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=0.0),
                                                  rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                                            w=1.0)))
    data = serialize(T["tf2_msgs/msg/TFMessage"](transforms=[tf]), "tf2_msgs/msg/TFMessage")
    assert stamp_from_tf_cdr(data) == 12 * NS + 345
    empty = serialize(T["tf2_msgs/msg/TFMessage"](transforms=[]), "tf2_msgs/msg/TFMessage")
    assert stamp_from_tf_cdr(empty) is None


# --- sim log times: the /clock in force at each message's source time ------------------------------------------
_WALL0 = 1_700_000_000 * NS  # source (publish) times are on the publishers' wall clock, not sim time


def _clock_msg(ns: int) -> bytes:
    T = TS.types
    clock = T["rosgraph_msgs/msg/Clock"](clock=T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS))
    return serialize(clock, "rosgraph_msgs/msg/Clock")


def _published_robot_run(n_eps: int = 3, n_cmd: int = 60, cmd_every: int = 2, scan_every: int = 4,
                         dt: float = 0.05, wall_tick: float = 0.01):
    """A robot-world run in publish order, as (topic, type, data, source_ns): per tick a /clock, then a stamped
    scan every ``scan_every`` ticks, then an unstamped Twist (counted; linear.x = its session-wide number) every
    ``cmd_every`` ticks (the last tick of an episode has one); each episode announced (latched) before its
    first tick. Sim time runs ``dt`` a tick, the publishers' clock ``wall_tick`` (a simulator faster than
    real time)."""
    T = TS.types
    twist_t, vec = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    ticks, out, n = n_cmd * cmd_every, [], 0
    for i in range(n_eps):
        first = 1 + i * (ticks + 1)
        start = int(round(first * dt * NS))
        ep = {"id": f"patrol-box-0-{i}", "index": i, "map": "box", "expert": "patrol", "seed": 0, "steps": ticks,
              "step_period": dt, "start_stamp_ns": start, "world": "diffdrive", "counts": {"/cmd_vel": n_cmd}}
        wall = _WALL0 + int(round(first * wall_tick * NS))
        out.append((C.TOPIC_EPISODE, "std_msgs/msg/String", _episode_msg(ep), wall - 50_000))
        for k in range(ticks):
            ns, wall = int(round((first + k) * dt * NS)), _WALL0 + int(round((first + k) * wall_tick * NS))
            out.append((C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", _clock_msg(ns), wall))
            if k % scan_every == 0:
                hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS),
                                               frame_id="base_scan")
                scan = T["sensor_msgs/msg/LaserScan"](
                    header=hdr, angle_min=0.0, angle_max=6.28, angle_increment=2.09, time_increment=0.0,
                    scan_time=0.0, range_min=0.1, range_max=3.5, ranges=np.full(3, 1.0, dtype=np.float32),
                    intensities=np.zeros(3, dtype=np.float32))
                out.append((C.TOPIC_ROBOT_SCAN, "sensor_msgs/msg/LaserScan",
                            serialize(scan, "sensor_msgs/msg/LaserScan"), wall + 100_000))
            if k % cmd_every == cmd_every - 1:
                tw = twist_t(linear=vec(x=float(n), y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0))
                out.append((C.TOPIC_ROBOT_CMD_VEL, "geometry_msgs/msg/Twist", serialize(tw, "geometry_msgs/msg/Twist"),
                            wall + 200_000))
                n += 1
    return out


def _round_robin(published, cost_ns: int):
    """Deliver published messages (sorted by source time) as a recorder that falls behind takes them: its
    executor takes, round after round, the oldest waiting message of each topic that has one (topics in a fixed
    order), each take costing ``cost_ns``; returns (topic, type, data, receive_ns, source_ns) in the order taken."""
    topics = list(dict.fromkeys(m[0] for m in published))
    queues: dict[str, deque] = {t: deque() for t in topics}
    out, now, i = [], 0, 0
    while i < len(published) or any(queues.values()):
        while i < len(published) and published[i][3] <= now:
            queues[published[i][0]].append(published[i])
            i += 1
        if not any(queues.values()):
            now = published[i][3]
            continue
        for t in topics:
            if queues[t]:
                topic, typ, data, src = queues[t].popleft()
                now += cost_ns
                out.append((topic, typ, data, now, src))
    return out


def _in_order(published, latency_ns: int = 7_000):
    return [(t, typ, d, src + latency_ns, src) for t, typ, d, src in published]


def _feed_timed(session: RecordingSession, delivered) -> None:
    for topic, typ, data, recv, src in delivered:
        qos = C.TOPICS[topic].qos.to_rosbag2() if topic in C.TOPICS else None
        session.on_message(topic, typ, qos, data, recv, src)


def _clock_in_force(published) -> dict[int, int]:
    """source_ns -> the value of the latest /clock whose source time is not after it (0 before the first)."""
    out, clock = {}, 0
    for topic, _typ, data, src in sorted(published, key=lambda m: m[3]):
        if topic == C.TOPIC_CLOCK:
            clock = max(clock, stamp_from_cdr(data) or 0)
        out[src] = clock
    return out


def _newest_taken(delivered) -> dict[int, int]:
    """source_ns -> the newest /clock taken when the message was (the old log time)."""
    out, clock = {}, 0
    for topic, _typ, data, _recv, src in delivered:
        if topic == C.TOPIC_CLOCK:
            clock = max(clock, stamp_from_cdr(data) or 0)
        out[src] = clock
    return out


def _file_records(path) -> list[tuple[str, int, int, bytes]]:
    """(topic, log time, publish time, data) of a file's messages in the order they were written."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.data)
                for _s, c, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("grace", [0, 2])
def test_sim_log_time_is_the_clock_in_force_at_the_source_time_when_the_recorder_lags(tmp_path, grace):
    """A recorder that fell behind takes /clock (the busiest topic) late: each message is still logged at the
    /clock in force when it was sent, every command lands in its episode's file, log times never go back in a
    file, and what is held at the end is written on close."""
    n_eps, n_cmd = 3, 60
    published = _published_robot_run(n_eps, n_cmd)
    delivered = _round_robin(published, cost_ns=8_000_000)  # 8 ms a message: ~70 % of the publish rate
    want, old = _clock_in_force(published), _newest_taken(delivered)
    lag = [want[src] - old[src] for t, _ty, _d, _r, src in delivered if t == C.TOPIC_ROBOT_CMD_VEL]
    assert max(lag) >= 2 * NS and sum(x != 0 for x in lag) > len(lag) // 2  # the old log times lagged by seconds
    for split in ("episode", "session"):
        s = RecordingSession(tmp_path / split, split=split, log_time="sim", clock_recorded=True, max_open_files=1,
                             clock_grace=grace)
        _feed_timed(s, delivered)
        before = s.stats()
        assert before["held"] > 0 and before["not_yet_written"]  # sent after the last /clock taken
        if split == "episode":  # the first episodes' files were finished while messages were held
            with BagReader(Path(before["files"][0])) as r:
                assert r.topics[C.TOPIC_ROBOT_CMD_VEL].count == n_cmd
        stats = s.close()
        assert stats["not_yet_written"] == {} and stats["held"] == 0 and stats["pending"] == 0
        assert stats["held_overflow"] == stats["clock_late"] == stats["late"] == 0
        files = [Path(f) for f in stats["files"]]
        assert len(files) == (n_eps if split == "episode" else 1)
        seen = 0
        for i, f in enumerate(files):
            recs = _file_records(f)
            seen += len(recs)
            logs = [log for _t, log, _p, _d in recs]
            assert logs == sorted(logs), f.name  # non-decreasing in the order written
            assert all(log == want[pub] for _t, log, pub, _d in recs), f.name
            with BagReader(f) as r:
                cmds = [TS.deserialize_cdr(m.data, m.type).linear.x for m in r.messages([C.TOPIC_ROBOT_CMD_VEL])]
                assert all(m.log_time_ns == want[m.publish_time_ns] for m in r.messages())
                if split == "episode":
                    assert [e["id"] for e in r.episodes] == [f"patrol-box-0-{i}"]
                    assert r.topics[C.TOPIC_EPISODE].count == 1
            lo, hi = (i * n_cmd, (i + 1) * n_cmd) if split == "episode" else (0, n_eps * n_cmd)
            assert cmds == [float(v) for v in range(lo, hi)], f.name
        assert seen == len(published)


def test_sim_log_times_of_a_lagging_recorder_are_what_the_loader_rederives(tmp_path):
    """The loader re-derives a message's log time as the /clock in force at its publish time (``_retime``): on a
    bag the session wrote while lagging it changes nothing, and each scan's step has the command decided at it.
    Without the grace it changes what the session counted as ``clock_late`` (in the first round the executor
    takes the second /clock before the first scan and command); logged at the newest /clock taken, as before,
    nearly everything."""
    from test_turtlebot_bag import _lock_step_sim_bag

    from lfo_learner.data.spec import FeatureSpec

    spec = FeatureSpec.load("turtlebot3")
    src = tmp_path / "src.mcap"
    decided = _lock_step_sim_bag(src, lag=False)  # /clock every tick, /scan every 4th, headerless /cmd_vel 2nd
    with BagReader(src) as r:
        published = sorted(((m.topic, m.type, m.data, m.publish_time_ns) for m in r.messages()), key=lambda m: m[3])
    delivered = _round_robin(published, cost_ns=1_000_000)  # 1 ms a message: /clock alone comes every 1 ms
    retimed = {}
    for name, kw in {"held": {}, "no grace": {"clock_grace": 0}, "old": {"clock_recorded": False}}.items():
        s = RecordingSession(tmp_path / name.replace(" ", "-"), split="session", log_time="sim", **kw)
        _feed_timed(s, delivered)
        stats = s.close()
        (tr,) = load_traces(stats["files"][0], spec)
        assert tr.y.tolist() == decided  # the loader's correction, whatever it has to correct
        retimed[name] = (tr.meta.get("retimed_log_times", 0), stats["clock_late"])
    assert retimed["held"] == (0, 0)
    assert retimed["no grace"] == (2, 2)  # the first scan and command, taken after the second /clock
    assert retimed["old"][0] > 100 and retimed["old"][1] == 0  # of 40 scans and 80 commands: nearly all


def test_sim_log_time_in_order_delivery_is_unchanged(tmp_path):
    """Delivered in publish order, holding changes nothing: the files are record for record those of the
    session that logs the newest /clock taken (``clock_recorded=False``)."""
    published = _published_robot_run(3, 20)
    delivered = _in_order(published)
    want, old = _clock_in_force(published), _newest_taken(delivered)
    assert want == old
    out = {}
    for recorded in (True, False):
        s = RecordingSession(tmp_path / str(recorded), split="episode", log_time="sim", clock_recorded=recorded,
                             max_open_files=1)
        _feed_timed(s, delivered)
        stats = s.close()
        assert stats["not_yet_written"] == {} and stats["clock_late"] == stats["held_overflow"] == 0
        out[recorded] = [(Path(f).name, _file_records(f)) for f in stats["files"]]
    assert out[True] == out[False]
    assert all(log == want[pub] for _n, recs in out[True] for _t, log, pub, _d in recs)


def test_held_messages_are_flushed_on_close_and_bounded(tmp_path):
    data = _episode_msg({"id": "e", "start_stamp_ns": 0, "steps": 1, "step_period": 0.1})

    def feed(s):
        s.on_message("/x", "std_msgs/msg/String", None, data, 1, 5)  # before any /clock: held
        s.on_message(C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", None, _clock_msg(1 * NS), 2, 10)
        s.on_message(C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", None, _clock_msg(2 * NS), 3, 100)
        s.on_message("/x", "std_msgs/msg/String", None, data, 4, 300)  # sent after the newest clock: held
        s.on_message("/x", "std_msgs/msg/String", None, data, 5, 200)  # held, goes out before the one sent at 300
        held = s.stats()["held"]
        s.on_message("/x", "std_msgs/msg/String", None, data, 6, 50)  # sent before the clock sent at 100
        s.on_message("/x", "std_msgs/msg/String", None, data, 7, None)  # no source time: the newest clock
        return held

    # No grace: out as soon as their clock is certain; the one sent at 50 came after the clock sent at 100 went.
    s = RecordingSession(tmp_path / "a", split="session", log_time="sim", clock_grace=0)
    assert feed(s) == 2 and s.stats()["not_yet_written"] == {"/x": 2}
    stats = s.close()
    assert stats["held"] == 0 and stats["not_yet_written"] == {} and stats["clock_late"] == 1
    (f,) = stats["files"]
    assert [(t, log, pub) for t, log, pub, _d in _file_records(f)] == [
        ("/x", 0, 5), (C.TOPIC_CLOCK, NS, 10), (C.TOPIC_CLOCK, 2 * NS, 100), ("/x", 2 * NS, 50),
        ("/x", 2 * NS, 7), ("/x", 2 * NS, 200), ("/x", 2 * NS, 300)]

    # The default grace: everything waits for more /clocks (here: until close), the one sent at 50 is in time.
    s = RecordingSession(tmp_path / "b", split="session", log_time="sim")  # clock_recorded: until on_clock
    assert feed(s) == 5 and s.stats()["not_yet_written"] == {"/x": 5, C.TOPIC_CLOCK: 2}
    stats = s.close()
    assert stats["held"] == 0 and stats["not_yet_written"] == {} and stats["clock_late"] == 0
    (f,) = stats["files"]
    assert [(t, log, pub) for t, log, pub, _d in _file_records(f)] == [
        ("/x", 0, 5), (C.TOPIC_CLOCK, NS, 10), ("/x", NS, 50), (C.TOPIC_CLOCK, 2 * NS, 100),
        ("/x", 2 * NS, 7), ("/x", 2 * NS, 200), ("/x", 2 * NS, 300)]
    s = RecordingSession(tmp_path / "b2", split="session", log_time="sim", clock_grace=1)
    for k in range(4):  # a held message goes out once a later /clock and clock_grace more were taken
        s.on_message("/x", "std_msgs/msg/String", None, data, 1, 10 * k + 5)
        s.on_message(C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", None, _clock_msg((k + 1) * NS), 2, 10 * k + 10)
    assert s.stats()["written"] == {"/x": 3, C.TOPIC_CLOCK: 3} and s.stats()["held"] == 2
    (f,) = s.close()["files"]
    assert [(log, pub) for _t, log, pub, _d in _file_records(f)] == [
        (0, 5), (NS, 10), (NS, 15), (2 * NS, 20), (2 * NS, 25), (3 * NS, 30), (3 * NS, 35), (4 * NS, 40)]

    s = RecordingSession(tmp_path / "c", split="session", log_time="sim", clock_recorded=True, max_held=3,
                         clock_grace=0)
    s.on_message(C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", None, _clock_msg(NS), 1, 10)
    for k in range(5):
        s.on_message("/x", "std_msgs/msg/String", None, data, 2 + k, 20 + k)
    assert s.stats()["held"] == 3 and s.stats()["held_overflow"] == 2
    s.on_message(C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", None, _clock_msg(3 * NS), 9, 30)
    stats = s.close()
    assert stats["held"] == 0 and stats["not_yet_written"] == {} and stats["held_overflow"] == 2
    (f,) = stats["files"]
    assert [(t, log, pub) for t, log, pub, _d in _file_records(f)] == [
        (C.TOPIC_CLOCK, NS, 10), *[("/x", NS, 20 + k) for k in range(5)], (C.TOPIC_CLOCK, 3 * NS, 30)]

    s = RecordingSession(tmp_path / "d", split="session", log_time="sim")  # /clock not recorded: on_clock
    s.on_message("/x", "std_msgs/msg/String", None, data, 1, 5)
    s.on_clock(4 * NS)  # what was held goes out with the clock as it was (0), nothing is held any more
    s.on_message("/x", "std_msgs/msg/String", None, data, 2, 6)
    assert s.stats()["held"] == 0
    (f,) = s.close()["files"]
    assert [(log, pub) for _t, log, pub, _d in _file_records(f)] == [(0, 5), (4 * NS, 6)]
    with pytest.raises(ValueError, match="clock_grace"):
        RecordingSession(tmp_path, log_time="sim", clock_grace=-1)


def test_receive_log_time_is_unchanged_when_the_recorder_lags(tmp_path):
    published = _published_robot_run(2, 20)
    delivered = _round_robin(published, cost_ns=8_000_000)
    s = RecordingSession(tmp_path, split="episode", max_open_files=1)  # log_time="receive"
    for m in delivered:
        _feed_timed(s, [m])
        assert s.stats()["held"] == 0
    stats = s.close()
    assert stats["not_yet_written"] == {} and stats["late"] == 0
    recv = {src: r for _t, _ty, _d, r, src in delivered}
    order = {src: i for i, (*_x, src) in enumerate(delivered)}
    for f in stats["files"]:
        recs = _file_records(f)
        assert all(log == recv[pub] for _t, log, pub, _d in recs)
        assert [order[pub] for _t, _l, pub, _d in recs] == sorted(order[pub] for _t, _l, pub, _d in recs)
