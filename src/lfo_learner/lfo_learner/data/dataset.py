"""Bags -> :class:`~lfo_learner.data.traces.Trace` objects, through a :class:`~lfo_learner.data.spec.FeatureSpec`.

One pass over each bag reads the spec's topics (log-time order), decodes the CDR with rosbags' generated
deserialisers (from the bag's own message definitions, so other robots' custom types work), and makes steps:

* ``pairing.by: stamp`` (version 1, the vacuum world): a scan and the cmd_vel with the same header stamp
  form one step (a vectorised intersection of the stamps; ``tests/test_align.py`` checks it gives what
  :class:`~lfo_learner.data.align.StepAligner` gives message by message). Stamps must strictly increase
  per topic (StampOrderError otherwise).
* ``pairing.by: time`` (version 2, any robot): each topic is decoded and discretised in bulk (reduced
  slices on the stacked arrays), then the messages go through a :class:`StepAligner` in log-time order.
  Log times on sim time (the recorder's ``log_time:=sim``) are the newest /clock the recorder had *taken*
  when it took the message: a recorder that fell behind takes its topics round-robin, so /clock (the busiest
  topic) lags and the other topics' log times lag their sim time by seconds, by different amounts per topic.
  Where the bag records /clock, its log times are sim time and its publish (source) times are another clock,
  each message's log time is re-derived as the /clock value in force when it was *published*
  (:func:`_sim_clock`); ``meta["retimed_log_times"]`` counts the messages whose log time changed.

Strict mode (the default) refuses, with one typed :class:`~lfo_learner.data.errors.DataError` naming how
many and where: unpaired steps (UnpairedStepsError; by time NoActionStepsError), stale steps under
``stale: error`` or with every perception stale (StaleStepError), commands in no action's bins
(CommandOutOfBinsError). ``lenient=True`` (or the older ``strict=False``) drops them with a warning.
Either way a trailing step without its action at the very end of an episode — what a recorder crash
leaves — is dropped with a warning, and documented drops (``stale: drop``, a perception topic not heard
yet, steps before the first command) are silent; ``feature_specs/README.md`` has the table of reasons.
Each trace's ``meta["dropped"]`` counts its episode's dropped steps per reason;
``meta["unpaired_dropped"]`` (by stamp, lenient) counts the bag's unpaired messages per topic.

Traces are split by episode: the /lfo/episode records (or the ``lfo`` metadata record) give each
episode's ``start_stamp_ns``; a step belongs to the last episode that started at or before its time.
Where /lfo/expert/state was recorded, ``oracle_probs`` (T, A) and ``expert_state`` (the JSON record per
step) are filled in for the Oracle and for analysis.

Paths can be ``.mcap`` files, rosbag2 directories (metadata.yaml; mcap or sqlite3 storage, e.g. written
by rosbags' Writer), or plain directories of ``.mcap`` files.
"""

from __future__ import annotations

import json
import os
import warnings
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lfo_learner.bag.errors import BagError, BagFormatError
from lfo_learner.bag.msgdefs import compile_field_reader, normalize_type, typestore_for
from lfo_learner.bag.reader import BagReader, decode_string_cdr, merge_episodes
from lfo_learner.bag.routing import stamp_from_cdr
from lfo_learner.data.align import StepAligner
from lfo_learner.data.errors import (
    CommandOutOfBinsError,
    DataError,
    FeatureSpecError,
    NoActionStepsError,
    NoCommandsError,
    SpecTopicMissingError,
    SpecTypeMismatchError,
    StaleStepError,
    StampOrderError,
    UnfittedSpecError,
    UnpairedStepsError,
)
from lfo_learner.data.fieldpath import stamp_value_ns
from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.data.traces import Trace
from lfo_msgs_py.contract import ACTIONS, TOPIC_CLOCK
from lfo_msgs_py.episode import Episode, EpisodeError, order_key

PathLike = str | os.PathLike[str]
_CHUNK = 2048  # messages decoded at once (bounds memory for 360-beam scans)
#: Drop reasons strict mode refuses (the rest are documented, counted drops).
REFUSED = ("unpaired_perception", "unpaired_action", "no_action", "all_stale", "action_out_of_bins")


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
    lenient: bool = False,
) -> list[Trace]:
    """Read bags into traces (see the module docstring). Raises BagError / DataError subclasses on bad data.

    A spec with bins or clusters learned from data is fitted on these bags first (:func:`fit_spec`); the
    fitted spec (what a model must store) is in each trace's ``meta["fitted_spec"]``. Supervised bins
    (:mod:`lfo_learner.data.binning`) stay on their candidate edges here: they are chosen from actions, so
    only a training step may choose them (:func:`lfo_learner.learning.training.train_from_bags` on its bags,
    the experiments per fold), never a read that might be of test data.
    """
    fs = _spec(spec)
    files = bag_paths(paths)
    fitted = None
    if fs.needs_fit:
        fs = fit_spec(files, fs)
        fitted = fs.to_dict()
    traces: list[Trace] = []
    for p in files:
        traces.extend(load_bag(p, fs, split_episodes=split_episodes, strict=strict, lenient=lenient))
    if fitted is not None:
        for tr in traces:
            tr.meta["fitted_spec"] = fitted
    return traces


def spec_of(traces: Sequence[Trace], spec: FeatureSpec) -> FeatureSpec:
    """The spec the traces were read with: their ``meta["fitted_spec"]`` if :func:`load_traces` fitted one,
    else ``spec`` (what to store with a model trained on them)."""
    fitted = traces[0].meta.get("fitted_spec") if traces else None
    return FeatureSpec.from_dict(fitted) if fitted else spec


def _spec(spec: FeatureSpec | PathLike | None) -> FeatureSpec:
    if spec is None:
        return default_spec()
    if isinstance(spec, FeatureSpec):
        return spec
    return FeatureSpec.load(spec)


@dataclass
class _Drops:
    """Dropped steps of one bag: time, reason, and (by stamp) the message index within its topic."""

    times: list[int] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)
    indices: list[int] = field(default_factory=list)
    example: Any = None  # a command value outside every bin

    def add(self, t: int, reason: str, index: int = -1) -> None:
        self.times.append(int(t))
        self.reasons.append(reason)
        self.indices.append(int(index))


def _check_topics(reader: BagReader, spec: FeatureSpec, path: Path) -> None:
    topics = reader.topics
    for topic in spec.topics:
        role = "action (command) topic" if topic == spec.action.topic else "perception topic"
        if topic not in topics:
            raise SpecTopicMissingError(topic, topics, str(path), role)
        have, want = normalize_type(topics[topic].type), spec.topic_type(topic)
        if have != want:
            raise SpecTypeMismatchError(f"{path}: topic {topic} has type {have}, the feature spec expects {want}")
    if spec.label_topic and spec.label_topic in topics:
        have = normalize_type(topics[spec.label_topic].type)
        if have != spec.topic_type(spec.action.topic):
            raise SpecTypeMismatchError(f"{path}: label topic {spec.label_topic} has type {have}, the feature spec "
                                        f"expects the action topic's {spec.topic_type(spec.action.topic)}")
    for topic in (*spec.topics, spec.expert_state_topic, spec.episode_topic, spec.label_topic):
        info = topics.get(topic) if topic else None
        if info is None:
            continue
        # ROS 2 messages: CDR with a ros2msg / ros2idl schema (empty for rosbag2 directories without schemas)
        if (info.message_encoding or "cdr") != "cdr" or info.schema_encoding not in ("", "ros2msg", "ros2idl"):
            raise SpecTypeMismatchError(
                f"{path}: topic {topic} is encoded as {info.message_encoding!r} with a "
                f"{info.schema_encoding or 'no'!r} schema; lfo reads ROS 2 CDR messages with ros2msg/ros2idl schemas")


def load_bag(
    path: PathLike,
    spec: FeatureSpec,
    *,
    split_episodes: bool = True,
    strict: bool = True,
    lenient: bool = False,
) -> list[Trace]:
    """The traces of one bag."""
    path = Path(path)
    lenient = lenient or not strict
    if spec.needs_fit:
        raise UnfittedSpecError(f"feature spec {spec.name!r} has bins or clusters not learned yet: use fit_spec")
    with BagReader(path) as reader:
        _check_topics(reader, spec, path)
        topics = reader.topics
        store = typestore_for(reader.definitions)
        spec.validate(store)
        es_topic = spec.expert_state_topic if spec.expert_state_topic in topics else None
        ep_topic = spec.episode_topic if spec.episode_topic in topics else None
        expert_texts: list[str] = []
        episodes_msgs: list[dict] = []
        drops = _Drops()
        labels: dict[int, int] = {}
        retimed = 0
        if spec.pairing.by == "stamp":
            lb_topic = spec.label_topic if spec.label_topic in topics else None
            stamps, xs, ys, unpaired = _read_by_stamp(reader, spec, store, es_topic, ep_topic, expert_texts,
                                                      episodes_msgs, drops, path, lb_topic, labels)
        else:
            stamps, xs, ys, retimed = _read_by_time(reader, spec, store, es_topic, ep_topic, expert_texts,
                                                    episodes_msgs, drops, path)
            unpaired = {}
        episodes = merge_episodes(episodes_msgs, reader.lfo_info)
    usable = sorted((e for e in episodes if _decodes(e)), key=order_key) if split_episodes else []
    _mark_trailing(stamps, drops, usable)
    _refuse_or_warn(drops, spec, lenient, unpaired, path)
    n_trailing = drops.reasons.count("trailing")
    if n_trailing:
        warnings.warn(
            f"{path}: dropped {n_trailing} trailing step(s) without an action at the end of an episode "
            "(the recorder stopped before the reply)",
            stacklevel=3,
        )
    expert = _expert_records(expert_texts, path, es_topic or "")
    meta_base: dict[str, Any] = {"bag": str(path), "feature_spec": spec.name}
    if unpaired and lenient:
        meta_base["unpaired_dropped"] = unpaired
    if retimed:
        meta_base["retimed_log_times"] = retimed
    executed = None
    if labels:  # teacher mode: y is the label where the expert gave one, the command is what was executed
        executed = ys
        ys = np.asarray([labels.get(int(s), int(y)) for s, y in zip(stamps.tolist(), ys.tolist())], dtype=np.int64)
        meta_base["labelled_steps"] = int(sum(int(s) in labels for s in stamps.tolist()))
    return _split(stamps, xs, ys, expert, episodes, spec, meta_base, split_episodes, drops, executed)


def _decode_error(path: Path, topic: str, t: int, exc: Exception) -> BagFormatError:
    return BagFormatError(f"{path}: cannot decode a {topic} message at {t} ns ({type(exc).__name__}: {exc})")


# --- pairing by stamp (vectorised) ---------------------------------------------------------------------------
def _read_by_stamp(reader, spec, store, es_topic, ep_topic, expert_texts, episodes_msgs, drops, path,
                   lb_topic=None, labels=None):
    """Perception and action by stamp; ``lb_topic``'s labels go into ``labels`` (stamp -> action index)."""
    wanted = {spec.perception_topic, spec.action.topic} | {t for t in (es_topic, ep_topic, lb_topic) if t}
    lb_stamps: list[int] = []
    lb_raws: list[Any] = []
    perc, act = _StampSeries(spec.perception_topic, path), _StampSeries(spec.action.topic, path)
    p_rows: list[tuple] = []
    a_raws: list[Any] = []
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
            elif m.topic == lb_topic:
                stamp, raw = read_a(m.data)
                lb_stamps.append(stamp)
                lb_raws.append(raw)
        except (BagError, DataError):
            raise
        except Exception as exc:  # struct.error, IndexError, rosbags' SerdeError on damaged CDR ...
            raise _decode_error(path, m.topic, m.log_time_ns, exc) from None
    if labels is not None and lb_raws:
        for stamp, y in zip(lb_stamps, spec.actions_from_raw(lb_raws).tolist()):
            if y >= 0:
                labels[int(stamp)] = int(y)
    x_all = spec.features_from_raw(p_rows)
    y_all = spec.actions_from_raw(a_raws)
    return _pair(perc, act, x_all, y_all, a_raws, drops)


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


def _pair(
    perc: _StampSeries, act: _StampSeries, x_all: np.ndarray, y_all: np.ndarray, a_raws: list, drops: _Drops
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    ps = np.asarray(perc.stamps, dtype=np.int64)
    as_ = np.asarray(act.stamps, dtype=np.int64)
    common, pi, ai = np.intersect1d(ps, as_, assume_unique=True, return_indices=True)
    p_miss = np.setdiff1d(np.arange(len(ps)), pi)
    a_miss = np.setdiff1d(np.arange(len(as_)), ai)
    for i in p_miss.tolist():
        drops.add(ps[i], "unpaired_perception", i)
    for i in a_miss.tolist():
        drops.add(as_[i], "unpaired_action", i)
    ys = y_all[ai]
    bad = ys < 0
    if bad.any():
        for k in np.nonzero(bad)[0].tolist():
            drops.add(common[k], "action_out_of_bins")
        drops.example = a_raws[int(ai[np.nonzero(bad)[0][0]])]
    keep = ~bad
    unpaired = {"perception": int(len(p_miss)), "action": int(len(a_miss))} if len(p_miss) or len(a_miss) else {}
    return common[keep], x_all[pi][keep], ys[keep], unpaired


# --- pairing by time (bulk decode, then the aligner) ---------------------------------------------------------
def _read_by_time(reader, spec, store, es_topic, ep_topic, expert_texts, episodes_msgs, drops, path):
    topics = spec.topics
    tidx = {t: i for i, t in enumerate(topics)}
    order: list[int] = []
    logs: dict[str, list[int]] = {t: [] for t in topics}
    datas: dict[str, list[bytes]] = {t: [] for t in topics}
    pubs: dict[str, list[int]] = {t: [] for t in topics}
    clock_topic = TOPIC_CLOCK if TOPIC_CLOCK in reader.topics else None
    clock: list[tuple[int, int, int]] = []  # (publish, log, value) of each /clock message
    wanted = set(topics) | {t for t in (es_topic, ep_topic, clock_topic) if t}
    for m in reader.messages(wanted):
        if m.topic == clock_topic:
            clock.append((m.publish_time_ns, m.log_time_ns, stamp_from_cdr(m.data) or 0))
        i = tidx.get(m.topic)
        if i is not None:
            order.append(i)
            logs[m.topic].append(m.log_time_ns)
            pubs[m.topic].append(m.publish_time_ns)
            datas[m.topic].append(m.data)
        elif m.topic == es_topic:
            expert_texts.append(decode_string_cdr(m.data))
        elif m.topic == ep_topic:
            episodes_msgs.append(_json(m.data, path, m.topic))
    if not datas[spec.action.topic]:
        raise NoCommandsError(f"{path}: no messages on the command topic {spec.action.topic}: no actions to learn")
    retimed = 0
    sim = _sim_clock(clock)
    if sim is not None:
        order, retimed = _retime(order, topics, logs, pubs, sim)
    del pubs
    times: dict[str, list[int]] = {}
    parts: dict[str, list[Any]] = {}
    for t in topics:
        if t == spec.action.topic:
            times[t], raws = _action_values(spec, store, datas[t], logs[t], path)
            ys = spec.actions_from_raw(raws)
            if (ys < 0).any():
                drops.example = raws[int(np.nonzero(ys < 0)[0][0])]
            parts[t] = ys.tolist()
        else:
            times[t], cols = _topic_values(spec, store, t, datas[t], logs[t], path)
            parts[t] = [tuple(r) for r in spec.discretize_topic(t, cols).tolist()] if datas[t] else []
        datas[t] = []
    aligner = StepAligner(spec, store, strict=True)
    pos = [0] * len(topics)
    steps = []
    push = aligner.push_part
    all_logs = [logs[t] for t in topics]
    all_times = [times[t] for t in topics]
    all_parts = [parts[t] for t in topics]
    try:
        for i in order:
            k = pos[i]
            pos[i] = k + 1
            out = push(topics[i], all_times[i][k], all_parts[i][k], all_logs[i][k])
            if out:
                steps.extend(out)
        steps.extend(aligner.flush())
    except StampOrderError as exc:
        raise StampOrderError(f"{path}: {exc}") from None
    ok_t, ok_x, ok_y = [], [], []
    for s in steps:
        if s.dropped is None:
            ok_t.append(s.time_ns)
            ok_x.append(s.x)
            ok_y.append(s.y)
        else:
            drops.add(s.time_ns, s.dropped, s.index)
    nf = len(spec.features)
    return (np.asarray(ok_t, dtype=np.int64), np.asarray(ok_x, dtype=np.int64).reshape(len(ok_t), nf),
            np.asarray(ok_y, dtype=np.int64), retimed)


def _sim_clock(clock: Sequence[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray] | None:
    """The bag's sim timeline from its /clock messages ``(publish, log, value)`` in log order, as (publish
    times, clock values) sorted by publish time; None unless the bag's log times are sim time (each /clock is
    logged at a value between the previous clock's and its own: the recorder's ``log_time:=sim``) and its
    publish times are another clock (the publishers' source times) along which the /clock values advance."""
    if len(clock) < 2:
        return None
    pub, log, val = (np.asarray(c, dtype=np.int64) for c in zip(*clock))
    prev = np.concatenate(([np.iinfo(np.int64).min], np.maximum.accumulate(val)[:-1]))
    if not ((log >= prev) & (log <= np.maximum(val, prev))).all():
        return None  # log times are not sim time (wall-clock receive times, a synthetic bag)
    if (pub == log).all():
        return None  # the publish times are the log times: nothing better to go by
    o = np.argsort(pub, kind="stable")
    pub, val = pub[o], val[o]
    if (np.diff(val) < 0).any():
        return None  # the clock does not advance along the publish times (another machine, a reset)
    return pub, val


def _retime(order: list[int], topics: Sequence[str], logs: dict[str, list[int]], pubs: dict[str, list[int]],
            sim: tuple[np.ndarray, np.ndarray]) -> tuple[list[int], int]:
    """Each message's log time re-derived as the /clock value in force at its publish time (a message
    published before the first /clock keeps its own), in place in ``logs``; the feeding order re-sorted by
    the new log times (stable: ties keep the recorded order). Returns (order, messages whose log time changed).

    Why: the recorder's sim log time is the newest /clock it had taken, and a recorder behind its topics takes
    them round-robin, so /clock lags and a command's log time can be seconds before its tick; a headerless
    command (``time: log``) would then be paired with the wrong step."""
    cpub, cval = sim
    changed = 0
    for t in topics:
        old = np.asarray(logs[t], dtype=np.int64)
        j = np.searchsorted(cpub, np.asarray(pubs[t], dtype=np.int64), side="right") - 1
        new = np.where(j >= 0, cval[np.maximum(j, 0)], old)
        changed += int((new != old).sum())
        logs[t] = new.tolist()
    if not changed:
        return order, 0
    ti = np.asarray(order, dtype=np.int64)
    key = np.empty(len(ti), dtype=np.int64)
    for i, t in enumerate(topics):
        key[ti == i] = logs[t]
    return ti[np.argsort(key, kind="stable")].tolist(), changed


def _topic_values(spec: FeatureSpec, store: Any, topic: str, datas: list[bytes], logs: list[int], path: Path):
    """(times, raw feature columns) of a perception topic's messages, decoded in bulk."""
    src = spec.source_of(topic)
    idx = spec.features_of(topic)
    feats = [spec.features[i] for i in idx]
    stamp_paths = [src.stamp.steps] if src.stamp is not None else []
    fast = None
    if not any(f.reduction is not None for f in feats):
        fast = compile_field_reader(store, src.type, [*stamp_paths, *(f.field.steps for f in feats)])
    times: list[int] = []
    cols: list[list[Any]] = [[] for _ in feats]
    ns = len(stamp_paths)
    for start in range(0, len(datas), _CHUNK):
        chunk = datas[start:start + _CHUNK]
        try:
            if fast is not None:
                rows = [fast(d) for d in chunk]
                if ns:
                    times.extend(int(r[0]) for r in rows)
                for j in range(len(feats)):
                    cols[j].extend(r[ns + j] for r in rows)
            else:
                msgs = [store.deserialize_cdr(d, src.type) for d in chunk]
                if src.stamp is not None:
                    get = src.stamp.getter()
                    times.extend(stamp_value_ns(get(m)) for m in msgs)
                for j, c in enumerate(spec.topic_columns(topic, msgs)):
                    cols[j].extend(c)
        except (BagError, DataError):
            raise
        except Exception as exc:  # noqa: BLE001 - damaged CDR
            raise _decode_error(path, topic, logs[start], exc) from None
    return (times if ns else list(logs)), cols


def _action_values(spec: FeatureSpec, store: Any, datas: list[bytes], logs: list[int], path: Path):
    read = spec.action_reader(store)
    times: list[int] = []
    raws: list[Any] = []
    for k, d in enumerate(datas):
        try:
            st, raw = read(d)
        except (BagError, DataError):
            raise
        except Exception as exc:  # noqa: BLE001 - damaged CDR
            raise _decode_error(path, spec.action.topic, logs[k], exc) from None
        times.append(logs[k] if st is None else st)
        raws.append(raw)
    return times, raws


# --- learned bins and clusters -------------------------------------------------------------------------------
def fit_spec(paths: PathLike | Iterable[PathLike], spec: FeatureSpec | PathLike | None = None) -> FeatureSpec:
    """The spec with its learned bins (quantiles over the topics' messages), action clusters and actions'
    mean commands fitted on these bags; the spec itself if it learns nothing. Store ``fitted.to_dict()`` with
    the model."""
    fs = _spec(spec)
    if not fs.needs_fit and not fs.action.learns_commands:
        return fs
    need = [i for i, f in enumerate(fs.features) if f.needs_fit]
    columns: dict[int, list] = {i: [] for i in need}
    raws: list[Any] = []
    for p in bag_paths(paths):
        with BagReader(p) as reader:
            _check_topics(reader, fs, p)
            store = typestore_for(reader.definitions)
            fs.validate(store)
            topics = {fs.features[i].topic or fs.perception_topic for i in need} | {fs.action.topic}
            datas: dict[str, list[bytes]] = {t: [] for t in topics}
            logs: dict[str, list[int]] = {t: [] for t in topics}
            for m in reader.messages(topics):
                datas[m.topic].append(m.data)
                logs[m.topic].append(m.log_time_ns)
            for t in topics:
                if t == fs.action.topic:
                    raws.extend(_action_values(fs, store, datas[t], logs[t], p)[1])
                    continue
                _times, cols = _topic_values(fs, store, t, datas[t], logs[t], p)
                for i, c in zip(fs.features_of(t), cols):
                    if i in columns:
                        columns[i].extend(c)
    return fs.fit({i: np.asarray(c, dtype=np.float64) for i, c in columns.items()}, raws)


# --- drops: trailing steps, strict refusals, warnings --------------------------------------------------------
def _episode_of(times: np.ndarray, usable: Sequence[dict]) -> np.ndarray:
    if not usable:
        return np.zeros(len(times), dtype=np.int64)
    starts = np.array([order_key(e)[0] for e in usable], dtype=np.int64)
    return np.searchsorted(starts, times, side="right") - 1


def _mark_trailing(kept: np.ndarray, drops: _Drops, usable: Sequence[dict]) -> None:
    """The last step of an episode, dropped for want of its action, becomes ``trailing`` (not refused)."""
    cand = [k for k, r in enumerate(drops.reasons) if r in ("unpaired_perception", "no_action", "trailing")]
    if not cand:
        return
    d_times = np.asarray(drops.times, dtype=np.int64)
    all_times = np.concatenate([np.asarray(kept, dtype=np.int64), d_times])
    ep_all = _episode_of(all_times, usable)
    last: dict[int, int] = {}
    for e, t in zip(ep_all.tolist(), all_times.tolist()):
        if t > last.get(e, -(1 << 62)):
            last[e] = t
    ep_d = ep_all[len(kept):]
    seen = Counter(drops.times)
    for k in cand:
        if drops.times[k] == last[int(ep_d[k])] and seen[drops.times[k]] == 1:
            drops.reasons[k] = "trailing"
        elif drops.reasons[k] == "trailing":
            drops.reasons[k] = "no_action"


def _refuse_or_warn(drops: _Drops, spec: FeatureSpec, lenient: bool, unpaired: dict[str, int], path: Path) -> None:
    reasons = drops.reasons
    refused = set(REFUSED) | ({"stale"} if spec.pairing.stale == "error" else set())
    bad = [k for k, r in enumerate(reasons) if r in refused]
    if not bad:
        return
    if not lenient:
        def pick(*names: str) -> list[int]:
            return [k for k in bad if reasons[k] in names]

        p, a = pick("unpaired_perception"), pick("unpaired_action")
        if p or a:
            raise UnpairedStepsError(
                len(p), len(a), [drops.times[k] for k in p], [drops.times[k] for k in a],
                [drops.indices[k] for k in p], [drops.indices[k] for k in a], str(path),
            )
        if pick("no_action"):
            k = pick("no_action")
            raise NoActionStepsError(len(k), [drops.times[i] for i in k], str(path))
        if pick("all_stale"):
            k = pick("all_stale")
            raise StaleStepError(len(k), [drops.times[i] for i in k],
                                 "every perception topic is older than its max_age (a sensor stopped?)", str(path))
        if pick("stale"):
            k = pick("stale")
            raise StaleStepError(len(k), [drops.times[i] for i in k],
                                 "a perception is older than its max_age (pairing.stale: error)", str(path))
        k = pick("action_out_of_bins")
        raise CommandOutOfBinsError(len(k), [drops.times[i] for i in k], drops.example, str(path))
    if unpaired:
        warnings.warn(
            f"{path}: dropped {unpaired['perception']} perception and {unpaired['action']} action message(s) "
            "without a partner of the same stamp",
            stacklevel=4,
        )
    others = {r: sum(1 for k in bad if reasons[k] == r) for r in sorted({reasons[k] for k in bad})}
    others.pop("unpaired_perception", None)
    others.pop("unpaired_action", None)
    if others:
        warnings.warn(f"{path}: dropped steps (lenient): {others}", stacklevel=4)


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


def _split(
    stamps: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    expert: dict[int, dict],
    episodes: Sequence[dict],
    spec: FeatureSpec,
    meta_base: dict[str, Any],
    split_episodes: bool,
    drops: _Drops | None = None,
    executed: np.ndarray | None = None,
) -> list[Trace]:
    usable = sorted((e for e in episodes if _decodes(e)), key=order_key)
    groups: list[tuple[dict, np.ndarray]] = []
    group_ep: list[int | None] = []  # episode index of each group (-1: before the first), None: all
    if split_episodes and usable:
        starts = np.array([order_key(e)[0] for e in usable], dtype=np.int64)
        which = np.searchsorted(starts, stamps, side="right") - 1  # -1: before the first episode
        for k in range(-1, len(usable)):
            idx = np.nonzero(which == k)[0]
            if len(idx):
                groups.append((dict(usable[k]) if k >= 0 else {}, idx))
                group_ep.append(k)
    else:
        meta: dict[str, Any] = (
            dict(episodes[0]) if len(episodes) == 1 else ({"episodes": list(episodes)} if episodes else {})
        )
        groups.append((meta, np.arange(len(stamps))))
        group_ep.append(None)
    traces = []
    d_ep = _episode_of(np.asarray(drops.times, dtype=np.int64), usable if split_episodes else []) if drops else None
    if d_ep is not None and not (split_episodes and usable):
        d_ep[:] = 0
    for g, (meta, idx) in enumerate(groups):
        st = stamps[idx]
        recs = [expert.get(int(s)) for s in st]
        oracle, states = None, None
        if len(st) and all(r is not None for r in recs):
            states = [dict(r) for r in recs]  # type: ignore[arg-type]
            names = recs[0].get("actions") or ACTIONS  # type: ignore[union-attr]
            order = _oracle_order(spec, names)
            if order is not None:
                try:
                    probs = np.asarray([r["probs"] for r in recs], dtype=np.float64)  # type: ignore[index]
                    if probs.shape == (len(st), len(names)):
                        oracle = probs[:, order]
                except (KeyError, TypeError, ValueError):
                    oracle = None
        m = {**meta, **meta_base}
        if drops is not None and drops.reasons and d_ep is not None:
            k_ep = group_ep[g]
            counts: dict[str, int] = {}
            for r, e in zip(drops.reasons, d_ep.tolist()):
                if k_ep is None or e == k_ep:
                    counts[r] = counts.get(r, 0) + 1
            if counts:
                m["dropped"] = counts
        if any(r is None for r in recs) and any(r is not None for r in recs):
            m["expert_state_missing"] = int(sum(r is None for r in recs))
        x = spec.derive(xs[idx])  # x_t's message part: derived features, helpers left out
        per_episode = [k for k, on in (("episode", spec.episode_features), ("history", spec.history_features)) if on]
        if per_episode and group_ep[g] is None and len(episodes) > 1:
            raise FeatureSpecError(f"{meta_base['bag']}: {' and '.join(per_episode)} features need the steps split "
                                   "by episode")
        if spec.episode_features:
            try:
                # the description as the learner node reads it (Episode's own defaults for its known keys)
                desc = Episode.from_dict(meta).to_dict() if _decodes(meta) else meta
                x = spec.with_episode(x, desc)
            except FeatureSpecError as exc:
                raise FeatureSpecError(f"{meta_base['bag']}: {exc}") from None
        # history features: dead-reckoned along what was executed (teacher mode: not the labels)
        traces.append(spec.trace(x, ys[idx], executed=None if executed is None else executed[idx], stamps_ns=st,
                                 meta=m, oracle_probs=oracle, expert_state=states))
    return traces


def _oracle_order(spec: FeatureSpec, expert_actions: Sequence[str] = ACTIONS) -> list[int] | None:
    """Columns of the expert's probs (its ``actions`` order, the contract's by default) in the spec's action
    order, if the names map one to one (``turn-left`` and ``turn_left`` are the same name)."""
    def norm(name: str) -> str:
        return str(name).strip().lower().replace("-", "_")

    theirs = [norm(n) for n in expert_actions]
    ours = [norm(n) for n in spec.action_names]
    if sorted(ours) != sorted(theirs) or len(set(theirs)) != len(theirs):
        return None
    return [theirs.index(n) for n in ours]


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
    and, if the trace has ``oracle_probs`` and ``expert_state`` is set, /lfo/expert/state; a teacher-mode
    trace (``executed`` set) has /lfo/cmd_vel carry the executed action and /lfo/expert/label its label; per trace an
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
        if any(tr.executed is not None for tr in traces):
            w.add_topic(C.TOPIC_EXPERT_LABEL, "geometry_msgs/msg/TwistStamped")
        for k, tr in enumerate(traces):
            if tr.x.shape[1] != len(C.FEATURE_NAMES) or tr.n_actions != len(C.ACTIONS) or (
                    tr.feature_names and tuple(tr.feature_names) != tuple(C.FEATURE_NAMES)):
                raise ValueError("write_bag writes vacuum-world traces: the paper's 8 binary features (read with the "
                                 "default spec) and 5 actions")
            start = step_stamp_ns(global_step, step_period)
            ep = Episode(
                id=str(tr.meta.get("id", f"ep{k:04d}")),
                index=int(tr.meta.get("index", k)),
                map=str(tr.meta.get("map", "synthetic")),
                expert=str(tr.meta.get("expert", "synthetic")),
                seed=int(tr.meta.get("seed", 0)),
                vacuum_size=int(tr.meta.get("vacuum_size", 1)),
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
                def command(action: int, hdr: Any = hdr) -> bytes:
                    dx, dy = C.ACTION_DELTAS[int(action)]
                    cmd = T["geometry_msgs/msg/TwistStamped"](
                        header=hdr,
                        twist=twist(linear=vec(x=float(dx), y=float(dy), z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
                    )
                    return bytes(ts.serialize_cdr(cmd, "geometry_msgs/msg/TwistStamped"))

                if tr.executed is not None:
                    w.write(C.TOPIC_EXPERT_LABEL, command(tr.y[t]), s + 250, s)
                w.write(C.TOPIC_CMD_VEL, command(tr.executed_actions()[t]), s + 300, s)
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
