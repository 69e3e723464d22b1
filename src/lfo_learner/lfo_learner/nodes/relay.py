"""A null learner for benchmarks: republishes each scan's stamp as a ``TwistStamped`` on the prediction topic.

Same DDS path as the learner (``/lfo/scan`` in, ``/lfo/predicted/cmd_vel`` out, same QoS, a separate
process), no model: the latency it adds is the floor any learner node pays. ``python -m lfo_learner.nodes.relay``.
"""

from __future__ import annotations

import sys
from typing import Sequence

from rclpy.node import Node

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.node_support import (
    run_node,
)
from lfo_msgs_py.qos import qos_profile


class RelayNode(Node):
    def __init__(self) -> None:
        super().__init__("relay")
        from geometry_msgs.msg import TwistStamped
        from sensor_msgs.msg import LaserScan

        self.pub = self.create_publisher(TwistStamped, C.TOPIC_PREDICTED_CMD_VEL,
                                         qos_profile(C.TOPIC_PREDICTED_CMD_VEL))
        self.create_subscription(LaserScan, C.TOPIC_SCAN, self._on_scan, qos_profile(C.TOPIC_SCAN))

    def _on_scan(self, msg) -> None:
        self.pub.publish(codecs.encode_action(C.STAND, codecs.stamp_to_ns(msg.header.stamp)))


def main(args: Sequence[str] | None = None) -> int:
    return run_node("relay", "Null learner for benchmarks.", (), args, lambda _stop: RelayNode())


if __name__ == "__main__":
    sys.exit(main())
