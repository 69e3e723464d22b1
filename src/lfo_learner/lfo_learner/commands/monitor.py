"""``lfo monitor``: a live terminal view of the learner's predictions (subscribes like any node).

Shows predicted vs actual action, running accuracy (and the Oracle's, when /lfo/expert/state is
published), the belief bars over C_t and latency. ``--save-plot PNG`` writes, at the end, the belief over
time with the actions. Ends on Ctrl-C / SIGTERM, after ``--duration`` seconds, or ``--steps`` judged steps.
"""

from __future__ import annotations

import argparse
import sys
import time


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="live view of predicted vs actual actions, accuracy, belief, latency",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until Ctrl-C)")
    p.add_argument("--steps", type=int, default=0, help="stop after this many judged steps (0 = no limit)")
    p.add_argument("--save-plot", metavar="PNG", help="write the belief-over-time plot here at the end")
    p.add_argument("--no-live", action="store_true", help="no live view; print a summary at the end only")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="watch the learner running in this ROS namespace (e.g. /robot2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rclpy.executors import SingleThreadedExecutor

    from lfo_learner.nodes.monitor import MonitorNode
    from lfo_learner.tools.monitor_view import render
    from lfo_msgs_py import contract as C
    from lfo_msgs_py.node_support import init_rclpy

    stop = init_rclpy(None)
    import rclpy

    ns = getattr(args, "namespace", "")
    node = MonitorNode(namespace=f"/{ns.strip('/')}") if ns else MonitorNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    t0 = time.monotonic()

    def done() -> bool:
        if stop.is_set():
            return True
        if args.duration and time.monotonic() - t0 > args.duration:
            return True
        return bool(args.steps and node.state.stats()["steps"] >= args.steps)

    try:
        if args.no_live or not sys.stdout.isatty():
            while not done():
                executor.spin_once(timeout_sec=0.1)
        else:
            from rich.live import Live

            with Live(render(node.state), refresh_per_second=4, transient=False) as live:
                last = 0.0
                while not done():
                    executor.spin_once(timeout_sec=0.05)
                    if time.monotonic() - last > 0.25:
                        live.update(render(node.state))
                        last = time.monotonic()
        st = node.state.stats()
        print(f"steps {st['steps']}, accuracy {st['accuracy']:.2f}%, oracle {st['oracle_accuracy']:.2f}%, "
              f"latency p50 {st['latency_p50_us']:.0f} us p99 {st['latency_p99_us']:.0f} us")
        if args.save_plot:
            from lfo_learner.tools.plots import belief_heatmap

            belief, actual, predicted = node.state.arrays()
            if belief.size == 0:
                print("no belief received: nothing to plot (is a learner with a hidden state running?)",
                      file=sys.stderr)
                return 1
            path = belief_heatmap(belief, actual, predicted, C.ACTIONS, args.save_plot,
                                  title="lfo monitor: belief over C_t with expert / predicted actions")
            print(f"plot written to {path}")
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
