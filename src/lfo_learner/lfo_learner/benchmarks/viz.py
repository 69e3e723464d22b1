"""Benchmark: lock-step steps/s of simulator + expert with and without ``lfo viz`` subscribed (same run).

Three kinds of round, in the order without, bare, with, then with, bare, without, ... (so a drift of the
machine's load favours none):

* **with**: the viz node and a Foxglove client (WebSocket, ``foxglove.sdk.v1``) subscribed to every channel it
  advertises, so the node forwards everything, derived views included;
* **bare**: a process with DDS readers of the same topics and QoS that never takes a message
  (:mod:`lfo_learner.benchmarks.bare_reader`): the floor any reader of those topics costs the run;
* **without**: no extra process.

Each round is one fresh simulator + expert episode (steps/s as the simulator measures it, first scan to last
action, like ``lfo bench lockstep``). Reported: median steps/s of each kind, and the medians (with ranges) of
the per-triple ratios with/without (the aim: >= 0.9, at most 10 % slower), bare/without (the DDS floor) and
with/bare (what the viz costs beyond the floor).

    lfo bench viz [--steps 2000] [--rounds 6] [--reliability reliable|best_effort] [--client all|layout] [--json]

Needs the ``websockets`` package for its client (a test dependency of lfo).
"""

from __future__ import annotations

import argparse
import json
import random
import re
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from lfo_learner.errors import BenchmarkError
from lfo_learner.tools.processes import NodeProcess, node_command, ros_env
from lfo_msgs_py import contract as C


class _Client:
    """A Foxglove client in a thread: subscribes to every advertised channel and counts what arrives."""

    def __init__(self, port: int, timeout: float = 60.0, only: frozenset[str] | None = None) -> None:
        self.only = only  # the channel topics to subscribe to (None: every one advertised)
        from websockets.sync.client import connect

        deadline = time.monotonic() + timeout
        while True:  # the node's server is up a moment after the process starts
            try:
                self._cm = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5,
                                   max_queue=None)
                self.ws = self._cm.__enter__()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise BenchmarkError(f"lfo viz did not start serving on port {port}") from None
                time.sleep(0.1)
        self.messages = 0
        self.subscribed: set[int] = set()
        self.advertised = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # connection closed at the end of the round
                return
            if isinstance(frame, bytes):
                self.messages += 1
                continue
            msg = json.loads(frame)
            if msg.get("op") == "advertise":
                new = [c["id"] for c in msg["channels"] if c["id"] not in self.subscribed
                       and (self.only is None or c["topic"] in self.only)]
                self.subscribed.update(new)
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i}
                                                                               for i in new]}))
                self.advertised.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._cm.__exit__(None, None, None)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc; 0 where unavailable)."""
    import os

    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The kinds of round (see the module docstring).
KINDS = ("without", "bare", "with")
#: What the client watches: every channel, or those of the shipped layout (lfo_learner.viz_layout).
CLIENTS = ("all", "layout")


def watched(client: str) -> tuple[frozenset[str] | None, tuple[str, ...]]:
    """(the channels the client subscribes to, None for all; the DDS topics the viz then reads)."""
    if client == "all":
        return None, tuple(C.TOPICS)
    from lfo_learner.viz_layout import derived_sources, layout_channels

    channels, derived = layout_channels(), derived_sources()
    topics = [t for ch in channels for t in derived.get(ch, (ch,)) if t in C.TOPICS]
    return frozenset(channels), tuple(dict.fromkeys(topics))


def run_round(kind: str, expert: str, map_name: str, steps: int, workdir: Path, env: dict, index: int,
              reliability: str = "reliable",
              watch: tuple[frozenset[str] | None, tuple[str, ...]] | None = None) -> dict:
    """One episode; steps/s as the simulator measured it, and what the client received. ``watch``:
    :func:`watched` of the run's client (default every channel).

    With the viz (or the bare reader), the simulator and the expert wait for its readers too (scan; cmd_vel and
    expert state), so the client is sent every step's messages, not only those after discovery caught up."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
    with_viz = kind == "with"
    only, topics = watch if watch is not None else watched("all")
    procs: list[NodeProcess] = []
    client = None
    viz_cpu = 0.0
    try:
        if kind == "bare":
            bare = NodeProcess([sys.executable, "-m", "lfo_learner.benchmarks.bare_reader", "--reliability",
                                reliability, "--topics", ",".join(topics)], name="bare_reader", env=env,
                               log_path=workdir / f"bare-{index}.log").start()
            procs.append(bare)
            if not bare.wait_for_output("bare reader:", 30):
                raise BenchmarkError(f"the bare reader did not start:\n{bare.output()[-2000:]}")
        if with_viz:
            port = _free_port()
            viz = NodeProcess([sys.executable, "-m", "lfo_learner.nodes.viz", "--ros-args", "-p", f"port:={port}",
                               "-p", f"reliability:={reliability}"],
                              name="viz", env=env, log_path=workdir / f"viz-{index}.log").start()
            procs.append(viz)
            client = _Client(port, only=only)
            if not client.advertised.wait(30):
                raise BenchmarkError(f"lfo viz advertised no channels:\n{viz.output()[-2000:]}")
        extra = kind != "without"
        readers = {"min_subscribers": 2 if C.TOPIC_CMD_VEL in topics else 1,
                   "min_state_subscribers": 1 if C.TOPIC_EXPERT_STATE in topics else 0} if extra else {}
        procs.append(NodeProcess(node_command("lfo_sim", "expert", {"expert": expert, **readers}), name="expert",
                                 env=env,
                                 log_path=workdir / f"expert-{index}.log").start())
        sim = NodeProcess(node_command("lfo_sim", "simulator", {
            "map": map_name, "steps": steps, "expert": expert,
            "min_subscribers": 2 if extra and C.TOPIC_SCAN in topics else 1,
        }), name="simulator", env=env, log_path=workdir / f"sim-{index}.log").start()
        procs.append(sim)
        code = sim.wait(600)
        viz_cpu = _cpu_seconds(procs[0].pid) if extra else 0.0
    finally:
        for p in reversed(procs):
            p.stop()
        if client is not None:
            client.close()
    m = re.search(r"episode 0 done: (\{.*?\})", sim.output())
    if code != 0 or not m:
        raise BenchmarkError(f"simulator failed ({code}):\n{sim.output()[-2000:]}")
    summary = json.loads(m.group(1))
    return {"kind": kind, "viz": with_viz, "steps_per_s": summary["steps_per_s"],
            "first_step_s": summary.get("first_step_s"),
            "client_messages": client.messages if client is not None else 0, "viz_cpu_s": viz_cpu}


def run(steps: int = 2000, rounds: int = 6, expert: str = "rnd", map_name: str = "8x8",
        domain: int | None = None, reliability: str = "reliable", client: str = "all") -> dict[str, Any]:
    """``rounds`` triples of rounds (order reversed every other triple); medians and per-triple ratios."""
    domain = domain if domain is not None else random.SystemRandom().randint(100, 232)
    rows: list[dict] = []
    watch = watched(client)
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        env = ros_env(domain_id=domain, log_dir=workdir / "roslog")
        for r in range(rounds):
            order = KINDS if r % 2 == 0 else KINDS[::-1]
            for k, kind in enumerate(order):
                rows.append(run_round(kind, expert, map_name, steps, workdir, env, len(KINDS) * r + k, reliability,
                                      watch) | {"pair": r})
    ratios: dict[str, list[float]] = {"with_without": [], "bare_without": [], "with_bare": []}
    for r in range(rounds):
        sps = {row["kind"]: row["steps_per_s"] for row in rows if row["pair"] == r}
        ratios["with_without"].append(sps["with"] / sps["without"])
        ratios["bare_without"].append(sps["bare"] / sps["without"])
        ratios["with_bare"].append(sps["with"] / sps["bare"])
    med = {kind: statistics.median(row["steps_per_s"] for row in rows if row["kind"] == kind) for kind in KINDS}
    out: dict[str, Any] = {
        "steps": steps, "expert": expert, "map": map_name, "reliability": reliability, "client": client,
        "topics": list(watch[1]), "rounds": rows,
        "without_viz_steps_per_s": med["without"], "bare_reader_steps_per_s": med["bare"],
        "with_viz_steps_per_s": med["with"],
    }
    for name, values in ratios.items():
        prefix = "ratio" if name == "with_without" else f"ratio_{name}"
        out |= {f"{prefix}_median": statistics.median(values), f"{prefix}_min": min(values),
                f"{prefix}_max": max(values)}
    out["slowdown_percent"] = 100.0 * (1.0 - out["ratio_median"])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo bench viz", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000, help="steps per episode (default 2000)")
    ap.add_argument("--rounds", type=int, default=6,
                    help="triples of rounds: without viz, bare reader, with viz (default 6)")
    ap.add_argument("--expert", default="rnd")
    ap.add_argument("--map", default="8x8")
    ap.add_argument("--reliability", default="reliable", choices=("reliable", "best_effort"),
                    help="the viz's stream subscriptions (its reliability parameter; default reliable)")
    ap.add_argument("--client", default="all", choices=CLIENTS,
                    help="what the Foxglove client (and the bare reader) watches: every channel (default), or the "
                         "shipped layout's channels and the topics they are built from")
    ap.add_argument("--domain", type=int, default=None,
                    help="ROS domain of the benchmark's processes (default: a random one in 100-232)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.rounds < 1:
        print("lfo bench viz: --steps and --rounds must be >= 1", file=sys.stderr)
        return 2
    try:
        import websockets  # noqa: F401 - the client of the "with" rounds
    except ImportError:
        print("lfo bench viz needs the websockets package: .venv/bin/pip install websockets==17.4", file=sys.stderr)
        return 2
    out = run(args.steps, args.rounds, args.expert, args.map, domain=args.domain, reliability=args.reliability,
              client=args.client)
    if args.json:
        print(json.dumps(out))
    else:
        labels = {"without": "without viz", "bare": "bare reader", "with": "with viz"}
        for row in out["rounds"]:
            extra = ""
            if row["kind"] == "with":
                extra = f"  (client got {row['client_messages']} messages; viz used {row['viz_cpu_s']:.1f} s CPU)"
            elif row["kind"] == "bare":
                extra = f"  (the reader used {row['viz_cpu_s']:.1f} s CPU)"
            print(f"triple {row['pair']} {labels[row['kind']]:>11}: {row['steps_per_s']:8.1f} steps/s{extra}")
        print(f"median without viz {out['without_viz_steps_per_s']:.1f} steps/s, bare reader "
              f"{out['bare_reader_steps_per_s']:.1f}, with viz {out['with_viz_steps_per_s']:.1f}")
        for key, text in (("ratio", "with/without"), ("ratio_bare_without", "bare/without (the DDS floor)"),
                          ("ratio_with_bare", "with/bare (the viz beyond the floor)")):
            print(f"{text}: median x{out[key + '_median']:.3f} (range {out[key + '_min']:.3f}-"
                  f"{out[key + '_max']:.3f})")
        print(f"slowdown {out['slowdown_percent']:.1f} % (aim <= 10 %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
