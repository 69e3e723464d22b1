"""``lfo viz``: a live Foxglove view of the running system (the viz node, in this process).

Starts a Foxglove WebSocket server (``foxglove-sdk``, protocol ``foxglove.sdk.v1``) that forwards the /lfo
topics as raw CDR with their ros2msg schemas, TF (``map -> base_link`` from /lfo/pose until the simulator
publishes /tf), and the belief, action probabilities and accuracy as numeric channels. Open Foxglove, connect
to ``ws://localhost:8765`` ("Foxglove WebSocket"), and import the layout (``--save-layout FILE`` writes it).
Binds to 127.0.0.1 unless ``--host`` says otherwise. Ends on Ctrl-C / SIGTERM. A port in use is exit code 2.
Same node as ``ros2 run lfo_learner viz --ros-args -p port:=8765``.
"""

from __future__ import annotations

import argparse
import sys


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a port (0-65535; 0 = any free port)")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("viz", help="live Foxglove view (WebSocket server: topics, TF, belief, accuracy)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=_port, default=8765, help="WebSocket port (default 8765; 0 = any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1, this machine only; 0.0.0.0 exposes it to the network)")
    p.add_argument("--topics", default="", metavar="T1,T2,...",
                   help="topics to forward (default: the /lfo contract topics, /clock, /tf, /tf_static)")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="watch the world running in this ROS namespace (e.g. /robot2; channels keep the root names)")
    p.add_argument("--save-layout", metavar="FILE",
                   help="write the Foxglove layout for this view to FILE and exit (Foxglove: Layouts > Import)")
    p.set_defaults(func=run)


def node_args(args: argparse.Namespace) -> list[str]:
    """The viz node's command line for these options (``--ros-args -p ...``)."""
    argv = ["lfo-viz", "--ros-args", "-p", f"port:={args.port}", "-p", f"host:={args.host}"]
    topics = [t.strip() for t in args.topics.split(",") if t.strip()]
    if topics:
        argv += ["-p", "topics:=[" + ",".join(f"'{t}'" for t in topics) + "]"]
    if args.namespace:
        argv += ["-r", f"__ns:=/{args.namespace.strip('/')}"]
    return argv


def run(args: argparse.Namespace) -> int:
    if args.save_layout:
        from pathlib import Path

        from lfo_learner.viz_layout import LAYOUT_FILE

        try:
            Path(args.save_layout).write_text(LAYOUT_FILE.read_text())
        except OSError as exc:
            print(f"lfo viz: cannot write the layout to {args.save_layout}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        print(f"layout written to {args.save_layout}")
        return 0
    from lfo_learner.nodes.viz import main

    return main(node_args(args))
