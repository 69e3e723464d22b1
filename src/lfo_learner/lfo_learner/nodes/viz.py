"""The viz node: a live Foxglove view of a run (``lfo viz``, ``ros2 run lfo_learner viz``).

A Foxglove WebSocket server (``foxglove-sdk``, protocol ``foxglove.sdk.v1``) on ``host``:``port``. Two
kinds of channels:

* **Forwarded topics**, as raw CDR with their ``ros2msg`` schema (the same concatenated definition the
  recorder writes, :func:`lfo_learner.bag.msgdefs.message_definition`): the /lfo contract topics, ``/tf``
  and ``/tf_static`` when something publishes them. Subscriptions are ``raw=True`` like the recorder's, so
  the bytes go out untouched (no deserialise/serialise round trip: the lock-step run must not feel us).
  Types come from the graph, so a topic whose type changes (the learner's distributions moving from
  ``diagnostic_msgs/DiagnosticStatus`` to ``lfo_interfaces`` messages) is forwarded as whatever it is.
* **Derived JSON channels** for panels that need plain numbers: ``/lfo/viz/belief`` and
  ``/lfo/viz/action_probs`` (probability arrays, decoded from either message form), ``/lfo/viz/accuracy``
  (from ``/lfo/learner/status``), ``/lfo/viz/actions`` (predicted next to actual action, per step), and
  ``/lfo/viz/tf`` (``foxglove.FrameTransforms``: ``map -> base_link`` from ``/lfo/pose``, so the 3-D panel
  has a vacuum frame before the simulator publishes /tf). They are decoded only while a client listens.

Every channel is advertised from the start, but a stream topic is subscribed on DDS only while a client
watches it (or a view derived from it): an unwatched topic costs the lock-step run nothing. The subscriptions
live on a hidden helper node (``_viz_streams``) that no executor spins: every ``drain_period`` s the viz takes
whatever queued on each and forwards it in one pass. Why: dispatching each message through an executor cost
this process about a core at lock-step rates (six topics at ~2000 steps/s), on the cores the simulator and
the expert need; taken in batches the same messages cost a fraction (``lfo bench viz`` prints the viz's CPU).
Latched topics (map, dirt, episode, /tf_static) are always subscribed, kept, and re-sent to each client that
subscribes later, as a late DDS reader would get them. The layout shipped in :mod:`lfo_learner.viz_layout` shows them.

Names: topics are subscribed by their relative names (:func:`lfo_msgs_py.contract.node_topic`), so ``lfo viz``
with ``-r __ns:=/robot2`` shows the world of that namespace; channels keep the root names (``/lfo/scan``), so
the shipped layout works in every namespace.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import sys
from typing import Any, Callable, Sequence

from rclpy.node import Node
from rclpy.serialization import deserialize_message

from lfo_learner.bag.errors import UnknownTypeError
from lfo_learner.bag.msgdefs import message_definition
from lfo_learner.viz_layout import VIZ_ACCURACY, VIZ_ACTION_PROBS, VIZ_ACTIONS, VIZ_BELIEF, VIZ_TF, derived_sources
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.message_types import MessageTypeError, load_message_type
from lfo_msgs_py.node_support import Param, ParameterError, StopFlag, declare_all, run_node, wall_timer
from lfo_msgs_py.qos import QosSpec, compatible_subscription, qos_profile

TOPIC_TF = C.TOPIC_TF
TOPIC_TF_STATIC = C.TOPIC_TF_STATIC

PARAMS: tuple[Param, ...] = (
    Param("port", 8765, "TCP port of the Foxglove WebSocket server (0 = any free port, logged)",
          int_range=(0, 65535)),
    Param("host", "127.0.0.1", "address the server binds to (127.0.0.1: this machine only; 0.0.0.0: every "
          "interface, anyone on the network can watch)"),
    Param("topics", [""], "topics to forward; empty = the /lfo contract topics, /clock, /tf and /tf_static"),
    Param("discovery_period", 0.5, "seconds between graph polls (new topics, changed types)",
          float_range=(0.05, 60.0)),
    Param("reliability", "reliable", "QoS of the stream subscriptions (latched topics stay reliable): reliable, "
          "every message; or best_effort, which may lose messages and measured slower here (lfo bench viz "
          "--reliability): for best-effort-only publishers", choices=("reliable", "best_effort")),
    Param("queue_depth", 1000, "reader queue per forwarded stream topic: what may queue between two drains "
          "(older messages are dropped beyond it)", int_range=(1, 1_000_000)),
    Param("drain_period", 0.02, "seconds between two passes that take and forward every queued message "
          "(a view needs no more than its display rate; a longer period costs less CPU per message)",
          float_range=(0.001, 1.0)),
)

SUMMARY = ("Foxglove WebSocket view of a run: the /lfo topics as raw CDR (ros2msg schemas), TF, and the belief, "
           "action probabilities and accuracy as numeric JSON channels.")

_STAMPED = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_DIST_SCHEMA = {
    "type": "object",
    "properties": {
        "stamp": _STAMPED, "stamp_ns": {"type": "integer"},
        "labels": {"type": "array", "items": {"type": "string"}},
        "probabilities": {"type": "array", "items": {"type": "number"}},
        "argmax": {"type": "integer"},
    },
}
_ACCURACY_SCHEMA = {
    "type": "object",
    "properties": {"mode": {"type": "string"}, "accuracy_percent": {"type": "number"}, "steps": {"type": "number"},
                   "latency_p50_us": {"type": "number"}, "latency_p99_us": {"type": "number"}},
    "additionalProperties": {"type": "number"},
}
_ACTIONS_SCHEMA = {
    "type": "object",
    "properties": {"stamp": _STAMPED, "stamp_ns": {"type": "integer"}, "actual": {"type": "integer"},
                   "predicted": {"type": "integer"}, "actual_name": {"type": "string"},
                   "predicted_name": {"type": "string"}, "correct": {"type": "integer"}},
}
#: Steps kept while pairing predicted and actual actions (either may come first).
_PAIR_WINDOW = 256
#: Derived views that show a state, not a series: built from the newest message of each drain only (the
#: pose's ``map -> base_link`` frame; the raw /lfo/pose and /tf still go out message by message).
_LATEST_ONLY = frozenset({C.TOPIC_POSE})


def stream_qos(spec: QosSpec, depth: int, reliability: str) -> QosSpec:
    """The viz's subscription QoS for a topic offered as ``spec``: latched ones as they are; streams ``depth``
    deep (what may queue between two drains) and ``reliability`` (best_effort matches reliable writers too)."""
    if spec.durability == "transient_local":
        return spec
    spec = spec.with_depth(depth)
    return dataclasses.replace(spec, reliability="best_effort") if reliability == "best_effort" else spec


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": int(ns) // 1_000_000_000, "nsec": int(ns) % 1_000_000_000}


def distribution_json(msg: Any) -> dict[str, Any]:
    """Belief or action distribution as plain numbers, from either message form.

    ``lfo_interfaces`` messages carry ``probabilities`` (and ``labels`` or ``action_names``) with a header;
    the older ``diagnostic_msgs/DiagnosticStatus`` form carries label -> probability pairs and the stamp in
    ``hardware_id`` (:func:`lfo_msgs_py.codecs.decode_distribution`).
    """
    if hasattr(msg, "probabilities"):
        probs = [float(p) for p in msg.probabilities]
        labels = [str(x) for x in (getattr(msg, "labels", None) or getattr(msg, "action_names", None) or [])]
        stamp = codecs.stamp_to_ns(msg.header.stamp)
    else:
        stamp, labels, probs = codecs.decode_distribution(msg)
    argmax = max(range(len(probs)), key=probs.__getitem__) if probs else -1
    return {"stamp": _stamp(stamp), "stamp_ns": stamp, "labels": labels, "probabilities": probs, "argmax": argmax}


def status_json(msg: Any) -> dict[str, Any]:
    """The learner's status (``DiagnosticArray``) as numbers: accuracy, steps, counters, latency."""
    out: dict[str, Any] = {}
    for st in msg.status[:1]:
        for kv in st.values:
            try:
                out[kv.key] = float(kv.value)
            except ValueError:
                out[kv.key] = kv.value
    return out


class ActionPairs:
    """Pairs the predicted and the actual action of each step by stamp (either may arrive first)."""

    def __init__(self, window: int = _PAIR_WINDOW) -> None:
        self.window = window
        self.pending: dict[int, dict[str, int]] = {}

    def add(self, kind: str, stamp_ns: int, action: int) -> dict[str, Any] | None:
        """Record one action (``kind`` "actual" or "predicted"); the pair as JSON once both are known."""
        entry = self.pending.setdefault(stamp_ns, {})
        entry[kind] = action
        if len(entry) < 2:
            while len(self.pending) > self.window:
                self.pending.pop(next(iter(self.pending)))
            return None
        del self.pending[stamp_ns]
        a, p = entry["actual"], entry["predicted"]
        return {"stamp": _stamp(stamp_ns), "stamp_ns": stamp_ns, "actual": a, "predicted": p,
                "actual_name": _action_name(a), "predicted_name": _action_name(p), "correct": int(a == p)}


def _action_name(a: int) -> str:
    return C.ACTIONS[a] if 0 <= a < len(C.ACTIONS) else str(a)


def start_foxglove(host: str, port: int, listener: Any, context: Any) -> Any:
    """The Foxglove server; :class:`ParameterError` (exit 2, one line) if the port is taken or unusable."""
    try:
        import foxglove
    except ImportError:
        raise ParameterError("lfo viz needs foxglove-sdk: .venv/bin/pip install foxglove-sdk==0.30.3") from None
    try:
        return foxglove.start_server(name="lfo viz", host=host, port=port, server_listener=listener, context=context)
    except (RuntimeError, ValueError, OSError, OverflowError) as exc:
        text = str(exc).replace("FoxgloveError: ", "")
        if "in use" in text.lower():
            raise ParameterError(f"parameter 'port' = {port}: {host}:{port} is already in use (another lfo viz or "
                                 "Foxglove bridge?); pick another with --port / -p port:=N") from None
        raise ParameterError(f"parameter 'host'/'port' = {host}:{port}: cannot serve there: {text}") from None


class _Listener:
    """Foxglove server callbacks (called from the server's own thread): queue the events, nothing more."""

    def __init__(self) -> None:
        self.events: queue.SimpleQueue[tuple[str, int, str]] = queue.SimpleQueue()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.events.put(("subscribe", client.id, channel.topic))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.events.put(("unsubscribe", client.id, channel.topic))

    def __getattr__(self, name: str) -> Callable[..., None]:  # every other ServerListener callback: ignore
        if name.startswith("on_"):
            return lambda *args, **kwargs: None
        raise AttributeError(name)


class _Forward:
    """One forwarded topic: its type, its Foxglove channel, its subscription while someone watches."""

    def __init__(self, type_name: str, msg_type: Any, profile: Any, channel: Any, latched: bool) -> None:
        self.type_name = type_name
        self.msg_type = msg_type
        self.profile = profile
        self.channel = channel
        self.latched = latched
        self.subscription: Any = None
        self.sink: Callable[[bytes], None] | None = None  # what _drain hands each message taken
        self.last: bytes | None = None  # latched topics: the last message, for clients that come later


class VizNode(Node):
    """rclpy shell: raw subscriptions in, Foxglove channels out."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("viz")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        import foxglove
        from foxglove.channels import FrameTransformsChannel

        # the stream subscriptions' node: never spun, drained by _drain (see the module docstring)
        self.streams = Node("_viz_streams", context=self.context)
        self.fg_context = foxglove.Context()
        self.listener = _Listener()
        self._announce: list[str] | None = []
        wanted = [t for t in self.p["topics"] if t]
        self.wanted: list[str] = wanted or list(dict.fromkeys([*C.TOPICS, TOPIC_TF, TOPIC_TF_STATIC]))
        self.forwards: dict[str, _Forward] = {}
        self.failed: set[tuple[str, str]] = set()  # (topic, type) we could not forward: logged once
        self.json_channels = {
            name: foxglove.Channel(name, schema=schema, message_encoding="json", context=self.fg_context)
            for name, schema in ((VIZ_BELIEF, _DIST_SCHEMA), (VIZ_ACTION_PROBS, _DIST_SCHEMA),
                                 (VIZ_ACCURACY, _ACCURACY_SCHEMA), (VIZ_ACTIONS, _ACTIONS_SCHEMA))
        }
        self.tf_channel = FrameTransformsChannel(VIZ_TF, context=self.fg_context)
        self.pairs = ActionPairs()
        self._latest: dict[str, tuple[Callable[[Any], None], bytes, Any]] = {}  # name -> newest (see _LATEST_ONLY)
        self.derived: dict[str, Callable[[Any], None]] = {
            C.TOPIC_POSE: self._pose_to_tf,
            C.TOPIC_PREDICTED_BELIEF: self._json_sink(VIZ_BELIEF, distribution_json),
            C.TOPIC_PREDICTED_ACTION_PROBS: self._json_sink(VIZ_ACTION_PROBS, distribution_json),
            C.TOPIC_LEARNER_STATUS: self._json_sink(VIZ_ACCURACY, status_json),
            C.TOPIC_CMD_VEL: self._action_sink("actual"),
            C.TOPIC_PREDICTED_CMD_VEL: self._action_sink("predicted"),
        }
        channels = {**self.json_channels, VIZ_TF: self.tf_channel}
        self.derived_channel = {source: channels[name] for name, sources in derived_sources().items()
                                for source in sources}
        for name in self.wanted:  # contract topics at once (the run may start right away), the rest on discovery
            if name in C.TOPICS:
                self._forward(name, C.TOPICS[name].type)
        # the server only now: a client that connects at once is told of every channel in one go (subscribing
        # while the channels were still being made, it sometimes got "unknown channel" and missed topics)
        self.server = start_foxglove(self.p["host"], int(self.p["port"]), self.listener, self.fg_context)
        self.port = self.server.port
        for line in self._announce:
            self.get_logger().info(line)
        self._announce = None
        wall_timer(self, self.p["discovery_period"], self._discover)
        wall_timer(self, 0.05, self._on_client_events)
        wall_timer(self, self.p["drain_period"], self._drain)
        self.get_logger().info(f"Foxglove WebSocket server on ws://{self.p['host']}:{self.port} "
                               f"(protocol foxglove.sdk.v1), forwarding {len(self.wanted)} topic(s)")

    # --- subscriptions -------------------------------------------------------------------------------------
    def _discover(self) -> None:
        """Subscribe to wanted topics that appeared, and follow a topic whose type changed."""
        ns = self.get_namespace()
        for resolved, types in self.get_topic_names_and_types():
            name = C.root_name(resolved, ns)
            if name not in self.wanted or not types or self._resolved(name) != resolved:
                continue
            offered = [i.topic_type for i in self.get_publishers_info_by_topic(resolved)] or types
            current = self.forwards.get(name)
            if current is None or current.type_name not in offered:
                self._forward(name, offered[0])
        self._reconcile()  # also catches a subscription event the listener could not report

    def _resolved(self, name: str) -> str:
        """The graph name of a wanted topic in this node's namespace (``/clock`` stays absolute)."""
        return self.resolve_topic_name(C.node_topic(name))

    def _profile(self, name: str) -> Any:
        if name in C.TOPICS:
            spec = C.TOPICS[name].qos
        else:
            offered = [QosSpec.from_rclpy(i.qos_profile)
                       for i in self.get_publishers_info_by_topic(self._resolved(name))]
            spec = compatible_subscription(offered, self.p["queue_depth"])
        return qos_profile(stream_qos(spec, self.p["queue_depth"], self.p["reliability"]))

    def _forward(self, name: str, type_name: str) -> None:
        """Advertise ``name`` as a channel of ``type_name`` (replacing an older type); subscribe if wanted."""
        import foxglove

        if (name, type_name) in self.failed:
            return
        try:
            msg_type = load_message_type(type_name)
        except MessageTypeError as exc:
            self.failed.add((name, type_name))
            self.get_logger().error(f"cannot forward {name}: {exc}")
            return
        channel = None
        try:
            encoding, text = message_definition(type_name)
            schema = foxglove.Schema(name=type_name, encoding=encoding, data=text.encode())
            channel = foxglove.Channel(name, schema=schema, message_encoding="cdr", context=self.fg_context)
        except UnknownTypeError as exc:  # still decoded for the derived channels
            self.get_logger().warning(f"{name} [{type_name}] is not forwarded raw: {exc}")
        old = self.forwards.pop(name, None)
        if old is not None:
            if old.subscription is not None:
                self.streams.destroy_subscription(old.subscription)
            if old.channel is not None:
                old.channel.close()
        profile = self._profile(name)
        fwd = _Forward(type_name, msg_type, profile, channel, profile.durability.name.lower() == "transient_local")
        self.forwards[name] = fwd
        self._reconcile(name)
        line = f"forwarding {name} [{type_name}]" + (" (latched)" if fwd.latched else "")
        if self._announce is not None:
            self._announce.append(line)  # said once the server is up (a port in use stays a one-line error)
        else:
            self.get_logger().info(line)

    def _needed(self, name: str, fwd: _Forward) -> bool:
        """Whether ``name`` needs a DDS subscription now: latched (kept for late clients) or watched."""
        if fwd.latched:
            return True
        if fwd.channel is not None and fwd.channel.has_sinks():
            return True
        derived_channel = self.derived_channel.get(name)
        return derived_channel is not None and derived_channel.has_sinks()

    def _reconcile(self, only: str | None = None) -> None:
        """Subscribe to the topics someone watches, drop the others: an unwatched stream costs the run nothing.

        Why lazy: every extra reliable reader makes the simulator's and the expert's writers send and wait
        for acknowledgements once more per step, and every message costs this process an executor round.
        """
        for name, fwd in self.forwards.items():
            if only is not None and name != only:
                continue
            needed = self._needed(name, fwd)
            if needed and fwd.subscription is None:
                fwd.sink = self._callback(name, fwd)
                fwd.subscription = self.streams.create_subscription(fwd.msg_type, C.node_topic(name), fwd.sink,
                                                                    fwd.profile, raw=True)
            elif not needed and fwd.subscription is not None:
                self.streams.destroy_subscription(fwd.subscription)
                fwd.subscription = None

    def _drain(self) -> None:
        """Take every message queued on each subscription and forward it (oldest first, topic by topic)."""
        for fwd in list(self.forwards.values()):
            sub = fwd.subscription
            if sub is None:
                continue
            take, msg_type, sink = sub.handle.take_message, fwd.msg_type, fwd.sink
            while True:
                got = take(msg_type, True)
                if got is None:
                    break
                sink(got[0])
        latest, self._latest = self._latest, {}
        for name, (derive, data, msg_type) in latest.items():
            self._derive(name, derive, data, msg_type)

    def _callback(self, name: str, fwd: _Forward) -> Callable[[bytes], None]:
        base = fwd.channel.base if fwd.channel is not None else None
        derived = self.derived.get(name)
        derived_channel = self.derived_channel.get(name)
        latched, msg_type = fwd.latched, fwd.msg_type
        latest_only = name in _LATEST_ONLY

        def callback(data: bytes) -> None:
            if base is not None and base.has_sinks():
                base.log(data, None, None)
            if latched:
                fwd.last = data
            if derived is not None and derived_channel.has_sinks():
                if latest_only:  # decoded once per drain, the newest message only
                    self._latest[name] = (derived, data, msg_type)
                else:
                    self._derive(name, derived, data, msg_type)

        return callback

    def _derive(self, name: str, derived: Callable[[Any], None], data: bytes, msg_type: Any) -> None:
        try:
            derived(deserialize_message(data, msg_type))
        except (codecs.CodecError, AttributeError, ValueError, TypeError, IndexError) as exc:
            self.get_logger().warning(f"{name}: cannot derive a view: {exc}", throttle_duration_sec=5.0)

    def _on_client_events(self) -> None:
        """Follow subscribe/unsubscribe of clients; send the last latched message to a new subscriber."""
        changed = False
        while True:
            try:
                event, client_id, topic = self.listener.events.get_nowait()
            except queue.Empty:
                break
            changed = True
            fwd = self.forwards.get(topic)
            if event == "subscribe" and fwd is not None and fwd.latched and fwd.last is not None \
                    and fwd.channel is not None:
                fwd.channel.base.log(fwd.last, None, client_id)
        if changed:
            self._reconcile()

    # --- derived views -------------------------------------------------------------------------------------
    def _json_sink(self, channel_name: str, convert: Callable[[Any], dict]) -> Callable[[Any], None]:
        channel = self.json_channels[channel_name]

        def sink(msg: Any) -> None:
            channel.base.log(json.dumps(convert(msg)).encode(), None, None)

        return sink

    def _action_sink(self, kind: str) -> Callable[[Any], None]:
        channel = self.json_channels[VIZ_ACTIONS]

        def sink(msg: Any) -> None:
            stamp, action = codecs.decode_action(msg)
            pair = self.pairs.add(kind, stamp, action)
            if pair is not None:
                channel.base.log(json.dumps(pair).encode(), None, None)

        return sink

    def _pose_to_tf(self, msg: Any) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

        p, q, ns = msg.pose.position, msg.pose.orientation, codecs.stamp_to_ns(msg.header.stamp)
        tf = FrameTransform(timestamp=Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
                            parent_frame_id=msg.header.frame_id or C.FRAME_MAP, child_frame_id=C.FRAME_BASE,
                            translation=Vector3(x=p.x, y=p.y, z=p.z), rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w))
        self.tf_channel.log(FrameTransforms(transforms=[tf]))

    def close(self) -> None:
        """Stop the server (clients see the connection close) and drop the channels."""
        self.server.stop()
        for fwd in self.forwards.values():
            if fwd.channel is not None:
                fwd.channel.close()
        self.streams.destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run lfo_learner viz``, of the venv's ``viz`` script and of ``lfo viz``."""
    return run_node("viz", SUMMARY, PARAMS, args, VizNode, cleanup=lambda node: node.close())


if __name__ == "__main__":
    sys.exit(main())
