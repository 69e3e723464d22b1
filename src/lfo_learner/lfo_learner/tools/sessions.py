"""Launch recipes: the process line-ups that ``lfo demo`` and ``lfo dataset record`` run.

Pure Python (no rclpy): every node is a separate process started by its executable name (the learner never
imports the simulator). Each recipe waits for the simulator to finish its episodes, then stops the others in
order (SIGTERM, which every lfo node handles: the recorder drains and finishes its files).

Who waits for whom, so that no subscriber misses a step: the simulator starts stepping once
``min_subscribers`` readers match its scan writer; the expert sends its first action once its ``cmd_vel``
writer (and its state writer) match ``min_subscribers`` readers. Nothing sleeps for a fixed time.

A run with a learner (predict or control) records its outputs too (:data:`lfo_msgs_py.contract.PREDICTED_TOPICS`),
whatever their message types: the recorder takes the type its publishers offer.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from lfo_learner.tools.processes import NodeProcess, node_command, stop_all
from lfo_msgs_py import contract as C


def builtin_maps(world: str = "grid") -> list[str]:
    """The simulator's built-in map names (grid: the paper's seven; diffdrive: its rooms), asked of the
    simulator executable itself."""
    import subprocess

    exe = node_command("lfo_sim", "simulator")[0]
    flag = "--list-rooms" if world == "diffdrive" else "--list-maps"
    try:
        out = subprocess.run([exe, flag], capture_output=True, text=True, timeout=60, check=True).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        raise RuntimeError(f"cannot ask the simulator for its maps ({exe}): {exc}") from None
    return [line.strip() for line in out.splitlines() if line.strip()]


@dataclass
class RunResult:
    """What one simulator session did."""

    code: int
    codes: dict[str, int]
    episodes: list[dict] = field(default_factory=list)  # the simulator's per-episode summaries
    files: list[Path] = field(default_factory=list)  # bags written by the recorder, if any
    logs: dict[str, Path] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.code == 0 and all(c == 0 for c in self.codes.values())


def episode_summaries(sim_log: str) -> list[dict]:
    """The JSON summaries the simulator logs at the end of every episode."""
    return [json.loads(m) for m in re.findall(r"episode \d+ done: (\{.*?\}) counts", sim_log)]


def _wait_session(sim: NodeProcess, others: list[NodeProcess], timeout: float) -> int:
    """The simulator's exit code; 1 at once if a partner process dies first (no point waiting it out)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        code = sim.poll()
        if code is not None:
            return code
        dead = [p for p in others if p.poll() is not None]
        if dead:
            return 1
        time.sleep(0.05)
    return 1


def run_session(*, env: Mapping[str, str], log_dir: Path, maps: list[str], steps: int, seed: int,
                expert: str | None, label: str | None = None, record_dir: Path | None = None,
                learner: Mapping[str, object] | None = None, expert_params: Mapping[str, object] | None = None,
                timeout: float = 1800.0, tag: str = "", extra_readers: int = 0, world: str = "grid",
                seconds: float = 120.0) -> RunResult:
    """Simulator (+ expert) (+ recorder) (+ learner) for ``len(maps)`` episodes, one per map.

    ``expert`` None means the learner drives (``learner`` must then be in control mode); with a control-mode
    learner and ``expert_params={"mode": "teach"}`` the learner drives and the expert teaches. ``extra_readers``
    counts other subscribers of scan, cmd_vel and expert state (e.g. a monitor in the caller) to wait for.
    ``world="diffdrive"``: the robot world, ``maps`` are rooms, episodes last ``seconds`` of sim time
    (``steps`` is unused) and the expert is a demonstrator.
    """
    log_dir.mkdir(parents=True, exist_ok=True)
    sfx = f"-{tag}" if tag else ""
    procs: list[NodeProcess] = []
    readers = extra_readers  # scan readers the simulator waits for
    cmd_readers = 1 + extra_readers  # cmd_vel readers the expert waits for (the simulator, then the others)
    state_readers = extra_readers
    before: set[Path] = set()
    if record_dir is not None:
        record_dir.mkdir(parents=True, exist_ok=True)
        before = set(record_dir.glob("*.mcap"))
        rec_params: dict[str, object] = {"output_dir": str(record_dir), "world": world}
        if learner is not None:  # predict and control runs keep the learned belief too, for offline inspection
            rec_params["topics"] = [C.node_topic(t) for t in (*C.recorded_topics(world), *C.PREDICTED_TOPICS)]
        procs.append(NodeProcess(node_command("lfo_learner", "recorder", rec_params),
                                 name="recorder", env=env, log_path=log_dir / f"recorder{sfx}.log"))
        readers += 1
        cmd_readers += 1
        state_readers += 1
    # teach mode: the learner drives and the expert's output is its label, read by all but the simulator
    teach = expert is not None and (expert_params or {}).get("mode") == "teach"
    if learner is not None:
        lparams = dict(learner)
        predict = lparams.get("mode", "predict") == "predict"
        if not predict and (record_dir is not None or teach):
            # every reader of the commands must hear the first one: the simulator, a recorder, a teaching
            # expert (it follows the executed actions; one it missed would stall it)
            lparams.setdefault("min_command_subscribers", 1 + int(record_dir is not None) + int(teach))
            if record_dir is not None:
                lparams.setdefault("min_subscribers", 1)
        if predict and expert is not None:
            # the expert's commands start as soon as the simulator (waiting for our scan reader) starts
            lparams.setdefault("min_command_publishers", 1)
        procs.append(NodeProcess(node_command("lfo_learner", "learner", lparams), name="learner", env=env,
                                 log_path=log_dir / f"learner{sfx}.log"))
        readers += 1
        if predict:
            cmd_readers += 1
    if expert is not None:
        readers += 1
        params = {"world": world, "expert": expert, "seed": seed,
                  "min_subscribers": cmd_readers - 1 if teach else cmd_readers,
                  "min_state_subscribers": state_readers, **dict(expert_params or {})}
        procs.append(NodeProcess(node_command("lfo_sim", "expert", params), name="expert", env=env,
                                 log_path=log_dir / f"expert{sfx}.log"))
    where = ({"world": world, "room": ",".join(maps), "seconds": float(seconds)} if world == "diffdrive"
             else {"map": ",".join(maps), "steps": steps})
    sim = NodeProcess(node_command("lfo_sim", "simulator", {
        **where, "episodes": len(maps), "seed": seed, "expert": label or expert or "learner",
        "min_subscribers": readers,
    }), name="simulator", env=env, log_path=log_dir / f"simulator{sfx}.log")
    procs.append(sim)
    code = 1
    try:
        for p in procs:
            p.start()
        code = _wait_session(sim, [p for p in procs if p is not sim], timeout)
    finally:
        codes = stop_all(procs)
    files = sorted(set(record_dir.glob("*.mcap")) - before) if record_dir is not None else []
    return RunResult(code=code, codes=codes, episodes=episode_summaries(sim.output()), files=files,
                     logs={p.name: p.log_path for p in procs if p.log_path is not None})
