"""Bags -> :class:`~lfo_learner.data.traces.Trace` objects, through a :class:`~lfo_learner.data.spec.FeatureSpec`.

One pass over each bag reads the perception, action, expert-state and episode topics (log-time order),
decodes the CDR with rosbags' generated deserialisers (from the bag's own message definitions, so other
robots' custom types work), and pairs perception and action by stamp: a scan and the cmd_vel with the
same header stamp form one step. Stamps must strictly increase per topic (StampOrderError otherwise);
unpaired messages raise UnpairedStepsError (how many, which stamps and indices) unless ``strict=False``,
which drops them with a warning and records the counts in ``Trace.meta["unpaired_dropped"]``.

Traces are split by episode: the /lfo/episode records (or the ``lfo`` metadata record) give each
episode's ``start_stamp_ns``; a step belongs to the last episode that started at or before its stamp.
Where /lfo/expert/state was recorded, ``oracle_probs`` (T, A) and ``expert_state`` (the JSON record per
step) are filled in for the Oracle and for analysis.

Paths can be ``.mcap`` files, rosbag2 directories (metadata.yaml; mcap or sqlite3 storage, e.g. written
by rosbags' Writer), or plain directories of ``.mcap`` files.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lfo_learner.bag.errors import (
    BagError,
    BagFormatError,
    MissingTopicError,
    SchemaMismatchError,
)
from lfo_learner.bag.msgdefs import normalize_type, typestore_for
from lfo_learner.bag.reader import BagReader, decode_string_cdr, merge_episodes
from lfo_learner.data.errors import DataError, StampOrderError, UnpairedStepsError
from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.data.traces import Trace
from lfo_msgs_py.contract import ACTIONS
from lfo_msgs_py.episode import Episode, EpisodeError, order_key

PathLike = str | os.PathLike[str]


def bag_paths(paths: PathLike | Iterable[PathLike]) -> list[Path]:
    """Expand the user's paths: files and rosbag2 directories as they are, other directories to their bags."""
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise FileNotFoundError(f"no such bag: {p}")
        if p.is_dir() and not (p / "metadata.yaml").is_file():
            found = sorted(
                [q for q in p.iterdir() if q.suffix == ".mcap" and q.is_file()]
                + [q for q in p.iterdir() if q.is_dir() and (q / "metadata.yaml").is_file()]
            )
            if not found:
                raise BagFormatError(f"{p}: a directory with no .mcap files and no rosbag2 bags")
            out.extend(found)
        else:
            out.append(p)
    return out


def load_traces(
    paths: PathLike | Iterable[PathLike],
    spec: FeatureSpec | PathLike | None = None,
    *,
    split_episodes: bool = True,
    strict: bool = True,
) -> list[Trace]:
    """Read bags into traces (see the module docstring). Raises only :class:`BagError` subclasses on bad data."""
    fs = _spec(spec)
    traces: list[Trace] = []
    for p in bag_paths(paths):
        traces.extend(load_bag(p, fs, split_episodes=split_episodes, strict=strict))
    return traces


def _spec(spec: FeatureSpec | PathLike | None) -> FeatureSpec:
    if spec is None:
        return default_spec()
    if isinstance(spec, FeatureSpec):
        return spec
    return FeatureSpec.load(spec)


def load_bag(path: PathLike, spec: FeatureSpec, *, split_episodes: bool = True, strict: bool = True) -> list[Trace]:
    """The traces of one bag."""
    path = Path(path)
    with BagReader(path) as reader:
        topics = reader.topics
        for topic, want in ((spec.perception_topic, spec.perception_type), (spec.action.topic, spec.action.type)):
            if topic not in topics:
                raise MissingTopicError(topic, topics, str(path))
            have = normalize_type(topics[topic].type)
            if have != want:
                raise SchemaMismatchError(f"{path}: topic {topic} has type {have}, the feature spec expects {want}")
        store = typestore_for(reader.definitions)
        spec.validate(store)
        es_topic = spec.expert_state_topic if spec.expert_state_topic in topics else None
        ep_topic = spec.episode_topic if spec.episode_topic in topics else None
        wanted = {spec.perception_topic, spec.action.topic} | {t for t in (es_topic, ep_topic) if t}
        perc, act = _StampSeries(spec.perception_topic, path), _StampSeries(spec.action.topic, path)
        p_rows: list[tuple] = []
        a_raws: list[Any] = []
        expert_texts: list[str] = []
        episodes_msgs: list[dict] = []
        read_p, read_a = spec.perception_reader(store), spec.action_reader(store)
        p_topic, a_topic = spec.perception_topic, spec.action.topic
        for m in reader.messages(wanted):
            try:
                if m.topic == p_topic:
                    stamp, raw = read_p(m.data)
                    perc.add(stamp)
                    p_rows.append(raw)
                elif m.topic == a_topic:
                    stamp, raw = read_a(m.data)
                    act.add(stamp)
                    a_raws.append(raw)
                elif m.topic == es_topic:
                    expert_texts.append(decode_string_cdr(m.data))
                elif m.topic == ep_topic:
                    episodes_msgs.append(_json(m.data, path, m.topic))
            except (BagError, DataError):
                raise
            except Exception as exc:  # struct.error, IndexError, rosbags' SerdeError on damaged CDR ...
                raise BagFormatError(
                    f"{path}: cannot decode a {m.topic} message at {m.log_time_ns} ns ({type(exc).__name__}: {exc})"
                ) from None
        episodes = merge_episodes(episodes_msgs, reader.lfo_info)
    expert = _expert_records(expert_texts, path, es_topic or "")
    x_all = spec.features_from_raw(p_rows)
    y_all = spec.actions_from_raw(a_raws)
    stamps, xs, ys, dropped = _pair(perc, act, x_all, y_all, strict, path)
    meta_base: dict[str, Any] = {"bag": str(path), "feature_spec": spec.name}
    if dropped:
        meta_base["unpaired_dropped"] = dropped
    return _split(stamps, xs, ys, expert, episodes, spec, meta_base, split_episodes)


class _StampSeries:
    """Stamps of one topic in arrival order; they must strictly increase."""

    def __init__(self, topic: str, path: Path) -> None:
        self.topic, self.path = topic, path
        self.stamps: list[int] = []

    def add(self, stamp: int) -> None:
        s = self.stamps
        if s and stamp <= s[-1]:
            raise StampOrderError(
                f"{self.path}: {self.topic} message {len(s)} has stamp {stamp} ns, not after the previous "
                f"stamp {s[-1]} ns (message {len(s) - 1}); stamps must strictly increase per topic"
            )
        s.append(stamp)


def _expert_records(texts: list[str], path: Path, topic: str) -> dict[int, dict]:
    """stamp_ns -> expert-state record; one json.loads for all (much faster than one per message)."""
    try:
        recs = json.loads("[" + ",".join(texts) + "]")
    except ValueError:
        recs = None
    if recs is None or len(recs) != len(texts):  # find the culprit (or a text holding a comma-joined list)
        recs = []
        for t in texts:
            try:
                recs.append(json.loads(t))
            except ValueError:
                raise BagFormatError(f"{path}: a {topic} message is not JSON") from None
    out: dict[int, dict] = {}
    for r in recs:
        if not isinstance(r, dict):
            raise BagFormatError(f"{path}: a {topic} message is not a JSON object")
        if "stamp_ns" in r:
            try:
                out[int(r["stamp_ns"])] = r
            except (TypeError, ValueError):
                raise BagFormatError(f"{path}: a {topic} message has a bad stamp_ns {r['stamp_ns']!r}") from None
    return out


def _json(data: bytes, path: Path, topic: str) -> dict:
    try:
        obj = json.loads(decode_string_cdr(data))
    except ValueError:
        raise BagFormatError(f"{path}: a {topic} message is not JSON") from None
    if not isinstance(obj, dict):
        raise BagFormatError(f"{path}: a {topic} message is not a JSON object")
    return obj


def _pair(
    perc: _StampSeries, act: _StampSeries, x_all: np.ndarray, y_all: np.ndarray, strict: bool, path: Path
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    ps = np.asarray(perc.stamps, dtype=np.int64)
    as_ = np.asarray(act.stamps, dtype=np.int64)
    common, pi, ai = np.intersect1d(ps, as_, assume_unique=True, return_indices=True)
    n_p, n_a = len(ps) - len(common), len(as_) - len(common)
    dropped: dict[str, int] = {}
    if n_p or n_a:
        p_miss = np.setdiff1d(np.arange(len(ps)), pi)
        a_miss = np.setdiff1d(np.arange(len(as_)), ai)
        if strict:
            raise UnpairedStepsError(
                n_p, n_a, ps[p_miss].tolist(), as_[a_miss].tolist(), p_miss.tolist(), a_miss.tolist(), str(path)
            )
        warnings.warn(
            f"{path}: dropped {n_p} perception and {n_a} action message(s) without a partner of the same stamp",
            stacklevel=3,
        )
        dropped = {"perception": int(n_p), "action": int(n_a)}
    return common, x_all[pi], y_all[ai], dropped


def _split(
    stamps: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    expert: dict[int, dict],
    episodes: Sequence[dict],
    spec: FeatureSpec,
    meta_base: dict[str, Any],
    split_episodes: bool,
) -> list[Trace]:
    usable = sorted((e for e in episodes if _decodes(e)), key=order_key)
    groups: list[tuple[dict, np.ndarray]] = []
    if split_episodes and usable:
        starts = np.array([order_key(e)[0] for e in usable], dtype=np.int64)
        which = np.searchsorted(starts, stamps, side="right") - 1  # -1: before the first episode
        for k in range(-1, len(usable)):
            idx = np.nonzero(which == k)[0]
            if len(idx):
                groups.append((dict(usable[k]) if k >= 0 else {}, idx))
    else:
        meta: dict[str, Any] = (
            dict(episodes[0]) if len(episodes) == 1 else ({"episodes": list(episodes)} if episodes else {})
        )
        groups.append((meta, np.arange(len(stamps))))
    traces = []
    order = _oracle_order(spec)
    for meta, idx in groups:
        st = stamps[idx]
        recs = [expert.get(int(s)) for s in st]
        oracle, states = None, None
        if len(st) and all(r is not None for r in recs):
            states = [dict(r) for r in recs]  # type: ignore[arg-type]
            if order is not None:
                try:
                    probs = np.asarray([r["probs"] for r in recs], dtype=np.float64)  # type: ignore[index]
                    if probs.shape == (len(st), len(ACTIONS)):
                        oracle = probs[:, order]
                except (KeyError, TypeError, ValueError):
                    oracle = None
        m = {**meta, **meta_base}
        if any(r is None for r in recs) and any(r is not None for r in recs):
            m["expert_state_missing"] = int(sum(r is None for r in recs))
        traces.append(
            Trace(
                x=xs[idx],
                y=ys[idx],
                x_cards=spec.x_cards,
                n_actions=spec.n_actions,
                stamps_ns=st,
                feature_names=spec.feature_names,
                action_names=spec.action_names,
                meta=m,
                oracle_probs=oracle,
                expert_state=states,
            )
        )
    return traces


def _oracle_order(spec: FeatureSpec) -> list[int] | None:
    """Columns of the expert's probs (contract action order) in the spec's action order, if they map."""
    if sorted(spec.action_names) != sorted(ACTIONS):
        return None
    return [ACTIONS.index(n) for n in spec.action_names]


def _decodes(description: Any) -> bool:
    """True if a raw episode description is a valid :class:`Episode` (others cannot split a stream)."""
    try:
        Episode.from_dict(description)
    except EpisodeError:
        return False
    return True


# --- the inverse: traces -> bag (synthetic demonstrations for tests, demos and benchmarks) ----------------
def write_bag(
    path: PathLike,
    traces: Sequence[Trace],
    *,
    step_period: float = 0.1,
    expert_state: bool = True,
    clock: bool = True,
    compression: str = "zstd",
) -> Path:
    """Write vacuum-world traces (the default spec's 8 features, 5 actions) as a bag our recorder would make.

    Per step: /clock, /lfo/scan (ranges/intensities that give back x_t), /lfo/cmd_vel (the velocity of y_t)
    and, if the trace has ``oracle_probs`` and ``expert_state`` is set, /lfo/expert/state; per trace an
    /lfo/episode message. Stamps follow the simulator (global steps from 1, ``step_period`` apart); receive
    times are the stamp plus a few microseconds. ``load_traces(path)`` gives the traces back.
    """
    import math

    from lfo_learner.bag.msgdefs import jazzy_typestore
    from lfo_learner.bag.writer import BagWriter
    from lfo_msgs_py import contract as C
    from lfo_msgs_py.codecs import step_stamp_ns

    ts = jazzy_typestore()
    T = ts.types
    time_cls, header_cls = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    vec, twist = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"]

    def stamp(ns: int) -> Any:
        return time_cls(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def string(text: str) -> bytes:
        return bytes(ts.serialize_cdr(T["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))

    out = Path(path)
    global_step = 1
    with BagWriter(out, compression=compression) as w:
        w.add_topic(C.TOPIC_EPISODE, "std_msgs/msg/String")
        if clock:
            w.add_topic(C.TOPIC_CLOCK, "rosgraph_msgs/msg/Clock")
        w.add_topic(C.TOPIC_SCAN, "sensor_msgs/msg/LaserScan")
        w.add_topic(C.TOPIC_CMD_VEL, "geometry_msgs/msg/TwistStamped")
        if expert_state:
            w.add_topic(C.TOPIC_EXPERT_STATE, "std_msgs/msg/String")
        for k, tr in enumerate(traces):
            if tr.x.shape[1] != len(C.FEATURE_NAMES) or tr.n_actions != len(C.ACTIONS):
                raise ValueError("write_bag writes vacuum-world traces: 8 binary features and 5 actions")
            start = step_stamp_ns(global_step, step_period)
            ep = Episode(
                id=str(tr.meta.get("id", f"ep{k:04d}")),
                index=int(tr.meta.get("index", k)),
                map=str(tr.meta.get("map", "synthetic")),
                expert=str(tr.meta.get("expert", "synthetic")),
                seed=int(tr.meta.get("seed", 0)),
                steps=len(tr),
                step_period=step_period,
                start_stamp_ns=start,
            )
            w.add_episode(ep.to_dict())
            w.write(C.TOPIC_EPISODE, string(ep.to_json()), start - 1000, start - 1000)
            for t in range(len(tr)):
                s = step_stamp_ns(global_step, step_period)
                global_step += 1
                hdr = header_cls(stamp=stamp(s), frame_id=C.FRAME_BASE)
                if clock:
                    clk = T["rosgraph_msgs/msg/Clock"](clock=stamp(s))
                    w.write(C.TOPIC_CLOCK, bytes(ts.serialize_cdr(clk, "rosgraph_msgs/msg/Clock")), s + 100, s)
                x = tr.x[t]
                scan = T["sensor_msgs/msg/LaserScan"](
                    header=hdr,
                    angle_min=0.0,
                    angle_max=3 * math.pi / 2,
                    angle_increment=math.pi / 2,
                    time_increment=0.0,
                    scan_time=0.0,
                    range_min=1.0,
                    range_max=20.0,
                    ranges=np.array([1.0 if x[2 * b + 1] else 3.0 for b in range(4)], dtype=np.float32),
                    intensities=np.array([1.0 if x[2 * b] else 0.0 for b in range(4)], dtype=np.float32),
                )
                w.write(C.TOPIC_SCAN, bytes(ts.serialize_cdr(scan, "sensor_msgs/msg/LaserScan")), s + 200, s)
                dx, dy = C.ACTION_DELTAS[int(tr.y[t])]
                cmd = T["geometry_msgs/msg/TwistStamped"](
                    header=hdr,
                    twist=twist(linear=vec(x=float(dx), y=float(dy), z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
                )
                w.write(C.TOPIC_CMD_VEL, bytes(ts.serialize_cdr(cmd, "geometry_msgs/msg/TwistStamped")), s + 300, s)
                if expert_state and tr.oracle_probs is not None:
                    rec = {
                        "stamp_ns": s,
                        "step": t,
                        "episode": ep.id,
                        "expert": ep.expert,
                        "state": (tr.expert_state[t].get("state", {}) if tr.expert_state else {}),
                        "probs": [float(p) for p in tr.oracle_probs[t]],
                        "action": int(tr.y[t]),
                    }
                    w.write(C.TOPIC_EXPERT_STATE, string(json.dumps(rec, sort_keys=True)), s + 400, s)
    return out
