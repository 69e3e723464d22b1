"""A null learner for benchmarks: republishes each scan's stamp as a ``TwistStamped`` on the prediction topic.

Same DDS path as the learner (``/lfo/scan`` in, ``/lfo/predicted/cmd_vel`` out, same QoS, a separate
process), no model: the latency it adds is the floor any learner node pays. ``python -m lfo_learner.relay_node``.
"""

from __future__ import annotations

import sys
from typing import Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.node_support import EXIT_OK, init_rclpy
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
    stop = init_rclpy(args)
    node = None
    try:
        node = RelayNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
