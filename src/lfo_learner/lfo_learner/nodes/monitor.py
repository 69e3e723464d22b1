"""The monitor node: subscribes to the prediction topics (and scan, cmd_vel, expert state) and feeds a
:class:`~lfo_learner.tools.monitor_view.MonitorState`; ``lfo monitor`` and ``lfo demo`` run it in-process."""

from __future__ import annotations

from rclpy.node import Node

from lfo_learner.tools.monitor_view import MonitorState
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.qos import qos_profile


class MonitorNode(Node):
    """Subscribes to the prediction topics (and scan, cmd_vel, expert state) and fills a MonitorState."""

    def __init__(self, state: MonitorState | None = None, name: str = "lfo_monitor", **kwargs) -> None:
        super().__init__(name, **kwargs)
        self.state = state or MonitorState()
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import TwistStamped
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import String

        s = self.state
        self.create_subscription(LaserScan, C.TOPIC_SCAN, lambda m: s.on_scan(codecs.stamp_to_ns(m.header.stamp)),
                                 qos_profile(C.TOPIC_SCAN))
        self.create_subscription(TwistStamped, C.TOPIC_PREDICTED_CMD_VEL,
                                 lambda m: s.on_predicted(*codecs.decode_action(m)),
                                 qos_profile(C.TOPIC_PREDICTED_CMD_VEL))
        self.create_subscription(TwistStamped, C.TOPIC_CMD_VEL, lambda m: s.on_actual(*codecs.decode_action(m)),
                                 qos_profile(C.TOPIC_CMD_VEL))
        self.create_subscription(DiagnosticStatus, C.TOPIC_PREDICTED_ACTION_PROBS, self._on_probs,
                                 qos_profile(C.TOPIC_PREDICTED_ACTION_PROBS))
        self.create_subscription(DiagnosticStatus, C.TOPIC_PREDICTED_BELIEF, self._on_belief,
                                 qos_profile(C.TOPIC_PREDICTED_BELIEF))
        self.create_subscription(String, C.TOPIC_EXPERT_STATE, self._on_state, qos_profile(C.TOPIC_EXPERT_STATE))
        self.create_subscription(String, C.TOPIC_EPISODE, self._on_episode, qos_profile(C.TOPIC_EPISODE))
        self.create_subscription(DiagnosticArray, C.TOPIC_LEARNER_STATUS, self._on_status,
                                 qos_profile(C.TOPIC_LEARNER_STATUS))

    def _on_probs(self, msg) -> None:
        try:
            stamp, _labels, probs = codecs.decode_distribution(msg)
            self.state.on_probs(stamp, probs)
        except codecs.CodecError:
            pass

    def _on_belief(self, msg) -> None:
        try:
            stamp, _labels, probs = codecs.decode_distribution(msg)
            self.state.on_belief(stamp, probs)
        except codecs.CodecError:
            pass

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
