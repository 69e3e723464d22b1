"""A bare DDS reader for ``lfo bench viz``: subscribes to the topics ``lfo viz`` forwards and takes nothing.

What it measures: the cost a reader of those topics puts on the lock-step run by merely existing. The
writers of the simulator and the expert deliver every message to one more reader (Fast DDS sends each
sample to each matched reader inside ``publish()``), and this process's DDS threads wake for each one. No
rclpy executor runs, no message is taken or decoded: whatever the viz costs beyond this is the viz's own.

    python -m lfo_learner.benchmarks.bare_reader [--reliability reliable|best_effort] [--depth N] [--topics A,B]
"""

from __future__ import annotations

import argparse
import sys

from lfo_msgs_py.node_support import init_rclpy


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bare_reader", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reliability", default="reliable", choices=("reliable", "best_effort"))
    ap.add_argument("--depth", type=int, default=1000, help="reader queue per topic (as lfo viz's queue_depth)")
    ap.add_argument("--topics", default="", help="comma-separated contract topics (default: every one)")
    args = ap.parse_args(argv)
    import rclpy
    from rclpy.node import Node

    from lfo_learner.nodes.viz import stream_qos
    from lfo_msgs_py import contract as C
    from lfo_msgs_py.message_types import load_message_type
    from lfo_msgs_py.qos import qos_profile

    wanted = [t for t in args.topics.split(",") if t] or list(C.TOPICS)
    unknown = [t for t in wanted if t not in C.TOPICS]
    if unknown:
        print(f"bare_reader: not contract topics: {', '.join(unknown)}", file=sys.stderr)
        return 2
    stop = init_rclpy(None)  # as every lfo node: lfo's DDS timings, our SIGINT/SIGTERM flag, SIGUSR1 stacks
    node = Node("bare_reader")
    subs = []
    for name in wanted:  # the topics lfo viz subscribes to (by default all of them), with its QoS
        topic = C.TOPICS[name]
        spec = stream_qos(topic.qos, args.depth, args.reliability)
        subs.append(node.create_subscription(load_message_type(topic.type), C.node_topic(name), lambda _m: None,
                                             qos_profile(spec), raw=True))
    print(f"bare reader: {len(subs)} topics", flush=True)
    stop.wait()  # never spun: messages queue in DDS (the oldest dropped beyond --depth) and are never taken
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
