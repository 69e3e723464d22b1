"""The monitor node: subscribes to the prediction topics (and scan, cmd_vel, expert state) and feeds a
:class:`~lfo_learner.tools.monitor_view.MonitorState`; ``lfo monitor`` and ``lfo demo`` run it in-process.

Names are relative (:func:`lfo_msgs_py.contract.node_topic`), so a monitor in a namespace watches the learner of
that namespace. The distributions are decoded in either form (``lfo_interfaces`` messages, or the older
``DiagnosticStatus``): the monitor subscribes with the type the learner's publisher offers (polled on wall
time), so it follows a learner whatever message generation it publishes.
"""

from __future__ import annotations

from typing import Any, Callable

from rclpy.node import Node

from lfo_learner.tools.monitor_view import MonitorState
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.message_types import MessageTypeError, load_message_type
from lfo_msgs_py.node_support import contract_subscription, wall_timer
from lfo_msgs_py.qos import qos_profile


class MonitorNode(Node):
    """Subscribes to the prediction topics (and scan, cmd_vel, expert state) and fills a MonitorState."""

    def __init__(self, state: MonitorState | None = None, name: str = "lfo_monitor", **kwargs) -> None:
        super().__init__(name, **kwargs)
        self.state = state or MonitorState()
        s = self.state
        contract_subscription(self, C.TOPIC_SCAN, lambda m: s.on_scan(codecs.stamp_to_ns(m.header.stamp)))
        contract_subscription(self, C.TOPIC_PREDICTED_CMD_VEL, lambda m: s.on_predicted(*codecs.decode_action(m)))
        contract_subscription(self, C.TOPIC_CMD_VEL, lambda m: s.on_actual(*codecs.decode_action(m)))
        contract_subscription(self, C.TOPIC_EXPERT_STATE, self._on_state)
        contract_subscription(self, C.TOPIC_EPISODE, self._on_episode)
        contract_subscription(self, C.TOPIC_LEARNER_STATUS, self._on_status)
        #: distribution topic -> (subscribed type, subscription)
        self.dists: dict[str, tuple[str, Any]] = {}
        self._subscribe_dist(C.TOPIC_PREDICTED_ACTION_PROBS, C.topic(C.TOPIC_PREDICTED_ACTION_PROBS).type)
        self._subscribe_dist(C.TOPIC_PREDICTED_BELIEF, C.topic(C.TOPIC_PREDICTED_BELIEF).type)
        wall_timer(self, 0.5, self._follow_types)

    def _dist_callback(self, topic: str) -> Callable[[Any], None]:
        on = self.state.on_probs if topic == C.TOPIC_PREDICTED_ACTION_PROBS else self.state.on_belief

        def callback(msg: Any) -> None:
            try:
                stamp, _labels, probs = codecs.decode_distribution(msg)
                on(stamp, probs)
            except codecs.CodecError:
                pass

        return callback

    def _subscribe_dist(self, topic: str, type_name: str) -> None:
        try:
            msg_type = load_message_type(type_name)
        except MessageTypeError as exc:
            self.get_logger().warning(f"cannot watch {topic}: {exc}", throttle_duration_sec=30.0)
            return
        old = self.dists.pop(topic, None)
        if old is not None:
            self.destroy_subscription(old[1])
        sub = self.create_subscription(msg_type, C.node_topic(topic), self._dist_callback(topic), qos_profile(topic))
        self.dists[topic] = (type_name, sub)

    def _follow_types(self) -> None:
        """Re-subscribe a distribution topic whose publishers offer another type than the one subscribed."""
        for topic, (type_name, sub) in list(self.dists.items()):
            offered = [i.topic_type for i in self.get_publishers_info_by_topic(sub.topic_name)]
            if offered and type_name not in offered:
                self._subscribe_dist(topic, offered[0])

    def _on_state(self, msg) -> None:
        try:
            d = codecs.decode_json(msg)
            self.state.on_oracle(int(d["stamp_ns"]), [float(p) for p in d["probs"]])
        except (codecs.CodecError, KeyError, TypeError, ValueError):
            pass

    def _on_episode(self, msg) -> None:
        try:
            self.state.episodes.append(codecs.decode_episode(msg))
        except codecs.CodecError:
            pass

    def _on_status(self, msg) -> None:
        if msg.status:
            self.state.status = {kv.key: kv.value for kv in msg.status[0].values}
