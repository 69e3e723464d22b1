"""LfODBN's EM across a Dask cluster (lfo issue 14): shards of bags held by workers, E-step there, M-step here.

Why this shape. EM is a map-reduce: every quantity EM reads from the data is a sum over traces (expected
counts, log-likelihood, action counts, the history init's soft counts) or a union (the context keys). So each
worker loads its shards (bag files, or groups of them) *from its own path*, keeps them in memory as
:class:`lfo_learner.models.dbn._Data` across iterations, and answers those per-shard calls; the partial
results are summed by a tree of tasks on the workers and only the final sum (the size of the CPTs, not of the
data) reaches the client, which runs the M-step. :class:`ClusterSource` is the data source
:meth:`lfo_learner.models.dbn.DBNModel.fit_source` takes; the model code is the same as the local fit's.

* **Order and equality.** Bags are sorted by path; traces keep their order within a bag; a trace's global
  index (which seeds the history init's per-trace draws) is its position in that order. The fit therefore
  equals the single-process fit of ``load_traces(sorted paths)`` up to floating-point summation order.
* **Restarts and |C| candidates** are separate fits that run in parallel client threads (``map``), each
  submitting its own E-steps, so workers stay busy while another fit's M-step runs.
* **Faults.** Shards are ordinary Dask futures of a load task (placed on a chosen worker, other workers
  allowed): when a worker dies, the scheduler re-runs the load of its shards on a surviving worker (from the
  bag path) and re-runs the lost E-step tasks; the iteration's sum is the same. Each task rebuilds its view
  of a shard (trace selection, context binding) lazily from small inputs that are tasks themselves (never
  ``scatter``ed, so they are recomputable too), so a reloaded shard needs nothing from the client.
* **Rounds.** One task per worker over the shards first given to it, their sums summed by a tree of tasks
  (fan-in ``FAN_IN``); the client uploads the tables once and receives one set of counts per round.
* **Memory.** Before anything is loaded, each shard's steps are estimated from its bags' MCAP summaries (file
  size where there is none) and the shards are assigned to workers; a worker whose share would exceed
  ``MEMORY_FRACTION`` of its memory limit fails the fit with one line instead of an OOM kill later.

No rclpy here; Dask is imported only by this module (``lfo demo`` never needs it).
"""

from __future__ import annotations

import logging
import math
import os
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from lfo_learner.errors import LfoLearnerError

__all__ = [
    "ClusterError",
    "ClusterMemoryError",
    "ClusterSource",
    "connect",
    "estimate_steps",
    "parse_address",
    "HELD_BYTES_PER_STEP",
]

#: Seconds to wait for the scheduler before giving up (an unreachable address fails in this time).
CONNECT_TIMEOUT = 10.0
#: Bytes a worker holds per step of its shards during a fit (:class:`lfo_learner.models.dbn._Data`): y, the two
#: context keys and the two bound context indices (int64 each, 40 B), plus 8 B per history depth while the
#: restarts start (3 depths by default): 64 B. Measured by :meth:`ClusterSource.memory`.
HELD_BYTES_PER_STEP = 64
#: Extra bytes per step and feature while a bag is decoded (the traces' perception matrix, int64).
LOAD_BYTES_PER_FEATURE = 8
#: Share of a worker's memory limit the shards may take (Dask starts spilling to disk at 0.6 by default).
MEMORY_FRACTION = 0.6
#: Partial results summed per reduction task (the tree's fan-in).
FAN_IN = 8
#: Seconds without any worker after which a fit gives up.
NO_WORKER_TIMEOUT = 60.0


class ClusterError(LfoLearnerError):
    """The cluster cannot be used: bad address, unreachable scheduler, no workers, a failed task."""


class ClusterMemoryError(ClusterError):
    """The shards assigned to a worker would not fit in its memory limit."""


# --- connecting ------------------------------------------------------------------------------------------------
def parse_address(address: str) -> tuple[str, int | str]:
    """``("local", N)`` for ``local:N`` (a loopback LocalCluster of N one-thread workers), ``("remote", addr)``
    for a scheduler address (``tcp://host:port``, ``host:port``)."""
    text = str(address).strip()
    if text.startswith("local:"):
        n = text[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise ClusterError(f"--cluster {address!r}: local:N needs a worker count N >= 1")
        return "local", int(n)
    if "://" not in text:
        text = "tcp://" + text
    scheme, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls", "inproc", "ws", "wss") or not host or not port.isdigit():
        raise ClusterError(f"--cluster {address!r}: expected tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786) or local:N")
    return "remote", text


@contextmanager
def connect(address: str, *, timeout: float = CONNECT_TIMEOUT, memory_limit: str | float | None = "auto",
            ) -> Iterator[Any]:
    """A Dask ``Client`` for ``address`` (closed, with its LocalCluster, on exit).

    ``local:N`` starts N worker processes with one thread each, scheduler and workers bound to 127.0.0.1 and
    no dashboards. An unreachable scheduler raises :class:`ClusterError` within ``timeout`` seconds."""
    kind, where = parse_address(address)
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - dask is in requirements.txt
        raise ClusterError(f"--cluster needs Dask distributed ({exc}); pip install 'dask[distributed]'") from None
    if kind == "local":
        import dask

        # no dashboards, so no use for the workers' statistical profiler (a thread sampling every task's
        # stack every 10 ms); the nannies hand this config to the worker processes they start
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=int(where), threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, worker_dashboard_address=None,
                                   memory_limit=memory_limit, silence_logs=logging.ERROR,
                                   # the scheduler's HTTP endpoint (/health) on a free loopback port
                                   scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
        try:
            client = Client(cluster, timeout=timeout)
        except BaseException:
            cluster.close()
            raise
        try:
            yield client
        finally:
            client.close()
            cluster.close()
        return
    try:
        client = Client(where, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {where} within {timeout:g} s "
                           f"({type(exc).__name__})") from None
    try:
        yield client
    finally:
        client.close()


# --- sizing ------------------------------------------------------------------------------------------------
def estimate_steps(path: str | os.PathLike, perception_topic: str) -> int:
    """Steps in a bag without decoding it: the perception topic's message count from the MCAP summary (the
    largest topic count if it is absent), else the file size / 50 bytes (a step takes more in any bag)."""
    p = Path(path)
    files = sorted(p.glob("*.mcap")) if p.is_dir() else [p]
    total = 0
    for f in files:
        try:
            from mcap.reader import make_reader

            with open(f, "rb") as fh:
                summary = make_reader(fh).get_summary()
            counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
            total += int(counts.get(perception_topic, max(counts.values(), default=0)))
        except Exception:  # no summary (a recorder killed mid-write): bound it by the size
            total += int(math.ceil(f.stat().st_size / 50))
    return total


def assign_shards(estimates: Sequence[int], workers: dict[str, int]) -> list[str]:
    """A worker per shard: the largest shards first, each to the worker with the most free memory (or the
    fewest bytes, without limits). ``workers`` maps addresses to memory limits (0 = none)."""
    load = {w: 0 for w in workers}
    out = [""] * len(estimates)
    for i in sorted(range(len(estimates)), key=lambda i: (-estimates[i], i)):
        w = min(sorted(load), key=lambda w: (load[w] - (workers[w] or 0) if workers[w] else load[w], w))
        out[i] = w
        load[w] += estimates[i]
    return out


def check_memory(shard_bytes: Sequence[int], owners: Sequence[str], workers: dict[str, int],
                 names: Sequence[str]) -> None:
    """:class:`ClusterMemoryError` if any worker's shards exceed ``MEMORY_FRACTION`` of its memory limit."""
    per: dict[str, int] = {}
    for b, w in zip(shard_bytes, owners):
        per[w] = per.get(w, 0) + int(b)
    for w, need in sorted(per.items()):
        limit = int(workers.get(w) or 0)
        if limit and need > MEMORY_FRACTION * limit:
            mine = [n for n, o in zip(names, owners) if o == w]
            raise ClusterMemoryError(
                f"worker {w} would hold {need / 1e6:.1f} MB of shards ({len(mine)} bag group(s), e.g. {mine[0]}) "
                f"but may use {MEMORY_FRACTION:.0%} of its {limit / 1e6:.1f} MB memory limit: add workers, give "
                f"them more memory (dask worker --memory-limit) or split the bags")


# --- worker side ---------------------------------------------------------------------------------------------
def _load_shard(paths: list[str], spec_dict: dict, n_fb: int) -> Any:
    """Runs on a worker: its bags -> one flattened shard (trace meta kept for the client's summary)."""
    from lfo_learner.data.dataset import load_bag
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.models.dbn import _flatten

    spec = FeatureSpec.from_dict(spec_dict)
    traces = []
    for p in paths:
        traces.extend(load_bag(p, spec))
    shard = _flatten(traces, n_fb)
    shard.meta = [{"id": t.meta.get("id"), "steps": len(t)} for t in traces]  # type: ignore[attr-defined]
    shard.names = (tuple(traces[0].feature_names), tuple(traces[0].action_names)) if traces else ((), ())  # type: ignore[attr-defined]
    return shard


def _info(shard: Any) -> dict:
    return {"traces": shard.meta, "steps": shard.n_steps, "nbytes": shard.nbytes, "names": shard.names,
            "pid": os.getpid()}


def _view(shard: Any, vid: str, rows: Any, keys: Any = None) -> Any:
    """The part of a shard a fit uses, cached on the shard by view id (rebuilt after a reload). ``rows`` is an
    int (the whole shard, its first trace at that global index) or ``(trace, start, stop, index)`` pieces."""
    views = shard.__dict__.setdefault("views", {})
    v = views.get(vid)
    if v is None:
        if isinstance(rows, (int, np.integer)):
            shard.index = np.arange(int(rows), int(rows) + shard.n_traces, dtype=np.int64)
            v = shard
        else:
            v = shard.select(rows)
        views[vid] = v
    if keys is not None and v.__dict__.get("keys_id") != keys[0]:
        v.bind(keys[1], keys[2])
        v.keys_id = keys[0]
    return v


def _t_keys(shard: Any, vid: str, rows: Any) -> tuple[np.ndarray, np.ndarray]:
    return _view(shard, vid, rows).context_keys()


def _t_call(shard: Any, vid: str, rows: Any, keys: Any, method: str, args: tuple) -> Any:
    """A :class:`_Data` method on this shard's view; the E-step's tables arrive as one (start, trans, emit)."""
    fn = getattr(_view(shard, vid, rows, keys), method)
    return fn(*args[0]) if method in ("estep", "loglik") else fn(*args)


def _t_hist(shard: Any, vid: str, rows: Any, depth: int, n_actions: int) -> dict:
    keys, cnt = _view(shard, vid, rows).history_key_counts(depth, n_actions)
    return {"keys": keys, "counts": cnt}


def _t_release(shard: Any, vid: str, rows: Any, drop: bool) -> int:
    views = shard.__dict__.get("views", {})
    v = views.get(vid)
    if v is not None:
        v.release()
        if drop and v is not shard:
            del views[vid]
    return 0


def _reduce(*parts: Any) -> Any:
    """Sum of partial results, in the given order (so the tree's float order is fixed): numbers, arrays, tuples
    of them; ``{"keys", "counts"}`` merged by key; ``("union", tkeys, ekeys)`` by union; ``("scores", index,
    loglik, steps)`` (per trace) concatenated."""
    first = parts[0]
    if isinstance(first, dict):
        keys = np.unique(np.concatenate([p["keys"] for p in parts]))
        counts = np.zeros(len(keys), dtype=np.int64)
        for p in parts:
            counts[np.searchsorted(keys, p["keys"])] += p["counts"]
        return {"keys": keys, "counts": counts}
    tag = first[0] if isinstance(first, tuple) and first and isinstance(first[0], str) else None
    if tag == "union":
        return ("union", *(np.unique(np.concatenate([p[i] for p in parts])) for i in (1, 2)))
    if tag == "scores":
        return ("scores", *(np.concatenate([p[i] for p in parts]) for i in (1, 2, 3)))
    if isinstance(first, tuple):
        return tuple(_reduce(*(p[i] for p in parts)) for i in range(len(first)))
    out = first
    for p in parts[1:]:
        out = out + p
    return out


def _t_union_keys(shard: Any, vid: str, rows: Any) -> tuple:
    tk, ek = _t_keys(shard, vid, rows)
    return ("union", tk, ek)


def _t_nbytes(shard: Any) -> int:
    return int(shard.nbytes + sum(v.nbytes for v in shard.__dict__.get("views", {}).values() if v is not shard))


# --- the data source ---------------------------------------------------------------------------------------
@dataclass
class ShardSet:
    """The loaded shards (futures on the workers) and what the client knows of them (no steps)."""

    client: Any
    futures: list[Any]
    infos: list[dict]
    paths: list[list[str]]
    owners: list[str]
    n_fb: int
    x_cards: tuple[int, ...]
    n_actions: int
    names: tuple[tuple[str, ...], tuple[str, ...]]
    history_columns: int = 0  # the spec's history features, last in x_t (Trace.history_columns)
    load_seconds: float = 0.0
    #: Called after a round's tasks are submitted, before its result is awaited (tests kill a worker there).
    on_submit: Callable[[], None] | None = None
    rounds: list[dict] = field(default_factory=list)


class ClusterSource:
    """EM data source on Dask workers (the interface of :class:`lfo_learner.models.dbn.LocalSource`).

    Build it with :meth:`load`; a *view* is a selection of the global trace order (the whole set, or the
    training / held-out split of ``n_states="auto"``), answered shard by shard."""

    parallel = True

    def __init__(self, shards: ShardSet, rows: dict[int, Any], n_traces: int, n_steps: int) -> None:
        self.shards = shards
        self._rows = rows  # shard -> int (whole shard at that index) or [(trace, a, b, index)], non-empty only
        self._vid = uuid.uuid4().hex
        self._n_traces, self._n_steps = int(n_traces), int(n_steps)
        self._row_futures: dict[int, Any] = {}
        self._keys: Any = None
        self.n_fb = shards.n_fb
        self.x_cards, self.n_actions = shards.x_cards, shards.n_actions
        self.feature_names, self.action_names = shards.names
        self.history_columns = shards.history_columns

    # --- building ---------------------------------------------------------------------------------------
    @classmethod
    def load(cls, client: Any, bags: Sequence[str | os.PathLike], spec: Any, n_fb: int, *,
             bags_per_shard: int = 1) -> ClusterSource:
        """Shards of ``bags_per_shard`` sorted bag files, loaded by the workers from their paths (the same
        path must be readable on every worker). Fails early (:class:`ClusterMemoryError`) when a worker's
        estimated share exceeds its memory limit, and on feature specs that still need fitting."""
        from lfo_learner.data.dataset import bag_paths

        if spec.needs_fit or spec.needs_selection:
            raise ClusterError("the feature spec learns bins or clusters from the data; fit it once first "
                               "(a spec with fixed values) so every worker reads the same features")
        files = sorted(str(Path(p).resolve()) for p in bag_paths(bags))
        if not files:
            raise ClusterError("no bags to train on")
        per = max(1, int(bags_per_shard))
        groups = [files[i:i + per] for i in range(0, len(files), per)]
        workers = _workers(client)
        est = [sum(estimate_steps(p, spec.perception_topic) for p in g) for g in groups]
        per_step = HELD_BYTES_PER_STEP + LOAD_BYTES_PER_FEATURE * len(spec.x_cards)
        shard_bytes = [n * per_step for n in est]
        owners = assign_shards(shard_bytes, workers)
        check_memory(shard_bytes, owners, workers, [os.path.basename(g[0]) for g in groups])
        t0 = time.perf_counter()
        tag = uuid.uuid4().hex[:8]
        spec_dict = spec.to_dict()
        futures = [client.submit(_load_shard, g, spec_dict, int(n_fb), key=f"lfo-shard-{i}-{tag}", workers=[w],
                                 allow_other_workers=True, pure=False)
                   for i, (g, w) in enumerate(zip(groups, owners))]
        infos = _gather(client, [client.submit(_info, f, pure=False) for f in futures])
        names = next((i["names"] for i in infos if i["traces"]), ((), ()))
        shards = ShardSet(client, futures, infos, groups, owners, int(n_fb), tuple(spec.x_cards), spec.n_actions,
                          names, spec.n_history_columns, load_seconds=time.perf_counter() - t0)
        rows: dict[int, Any] = {}
        start = 0
        for s, info in enumerate(infos):
            if info["traces"]:
                rows[s] = start
            start += len(info["traces"])
        return cls(shards, rows, start, sum(i["steps"] for i in infos))

    # --- the source interface -------------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self._n_steps

    @property
    def n_traces(self) -> int:
        return self._n_traces

    @property
    def traces(self) -> list[dict]:
        """Per trace of the global order: its episode id and steps (from the workers' summaries)."""
        return [t for i in self.shards.infos for t in i["traces"]]

    def contexts(self) -> tuple[np.ndarray, np.ndarray]:
        _, tkeys, ekeys = self._round(_t_union_keys, keys=False)
        client = self.shards.client
        self._keys = _put(client, (uuid.uuid4().hex, tkeys, ekeys))
        return tkeys, ekeys

    def action_counts(self, n_ectx: int, n_actions: int) -> np.ndarray:
        return self._call("action_counts", (n_ectx, n_actions))

    def history_key_counts(self, depth: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
        out = self._round(_t_hist, depth, n_actions, keys=False)
        return out["keys"], out["counts"]

    def init_counts(self, *args: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._call("init_counts", args)

    def estep(self, params: dict[str, Any]) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        ll, cs, ct, ce = self._call("estep", self._params(params), timed="estep")
        return float(ll), cs, ct, ce

    def loglik(self, params: dict[str, Any]) -> float:
        return float(self._call("loglik", self._params(params)))

    def score(self, model: Any) -> float:
        return float(self._call("score", (_put(self.shards.client, model),), keys=False))

    def trace_scores(self, model: Any) -> tuple[np.ndarray, np.ndarray]:
        """(log p(y | x), steps) per trace of this source, in its trace order: one round over every shard."""
        from lfo_learner.models.dbn import ordered_scores

        return ordered_scores(self._call("trace_scores", (_put(self.shards.client, model),), keys=False),
                              self.n_traces)

    def subset(self, rows: Sequence[tuple[int, int, int | None]]) -> ClusterSource:
        """Trace pieces ``(global trace, start, stop or None)``, renumbered 0, 1, ... in that order."""
        where: list[tuple[int, int, int]] = []  # global trace -> (shard, local trace, steps)
        for s, info in enumerate(self.shards.infos):
            if s in self._rows:
                base = self._rows[s]
                if isinstance(base, (int, np.integer)):
                    where.extend((s, j, t["steps"]) for j, t in enumerate(info["traces"]))
                else:
                    raise ClusterError("a subset of a subset is not supported")
        out: dict[int, list] = {}
        steps = 0
        for n, (k, a, b) in enumerate(rows):
            s, j, T = where[k]
            b = T if b is None else int(b)
            out.setdefault(s, []).append((j, int(a), b, n))
            steps += b - int(a)
        return ClusterSource(self.shards, out, len(rows), steps)

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        """Runs fits in parallel threads: each submits its own rounds, so the workers' queues stay full."""
        items = list(items)
        if len(items) <= 1:
            return [fn(x) for x in items]
        with ThreadPoolExecutor(max_workers=len(items), thread_name_prefix="lfo-fit") as pool:
            return list(pool.map(fn, items))

    def release(self) -> None:
        """Drops this view's scratch on the workers (history keys; a subset's copies)."""
        drop = not all(isinstance(r, (int, np.integer)) for r in self._rows.values())
        self._round(_t_release, drop, keys=False, reduce=False)

    def memory(self) -> dict[str, float]:
        """Bytes held on the workers for all shards and cached views, and per step."""
        client = self.shards.client
        held = sum(_gather(client, [client.submit(_t_nbytes, f, pure=False) for f in self.shards.futures]))
        return {"bytes": float(held), "bytes_per_step": held / max(self.n_steps, 1)}

    # --- rounds ------------------------------------------------------------------------------------------
    def _params(self, params: dict[str, Any]) -> tuple:
        """The current tables, uploaded once per round (the shards' workers fetch them from one holder)."""
        arrays = (params["start"], params["trans"], params["emit"])
        return (_put(self.shards.client, arrays),)

    def _row_future(self, s: int) -> Any:
        rows = self._rows[s]
        if isinstance(rows, (int, np.integer)):
            return int(rows)
        fut = self._row_futures.get(s)
        if fut is None:
            fut = self._row_futures[s] = _put(self.shards.client, rows)
        return fut

    def _call(self, method: str, args: tuple, *, keys: bool = True, timed: str | None = None) -> Any:
        return self._round(_t_call, method, args, keys=keys, timed=timed, with_keys_arg=True)

    def _round(self, fn: Callable, *args: Any, keys: bool = True, reduce: bool = True, timed: str | None = None,
               with_keys_arg: bool = False) -> Any:
        """One task per worker (over the shards first given to it: no transfer, one scheduling hop), the
        partial sums then summed by a tree of tasks on the workers; returns the sum. The shards' order, hence
        the float sums, is fixed by the first assignment, not by where the shards live now."""
        sh = self.shards
        client = sh.client
        t0 = time.perf_counter()
        groups: dict[str, list[int]] = {}
        for s in sorted(self._rows):
            groups.setdefault(sh.owners[s], []).append(s)
        parts = []
        for owner in sorted(groups):
            specs = []
            for s in groups[owner]:
                fixed = (self._vid, self._row_future(s))
                if with_keys_arg:
                    fixed = fixed + (self._keys if keys else None,)
                specs.append(fixed)
            shards = [sh.futures[s] for s in groups[owner]]
            parts.append(client.submit(_t_group, fn, shards, specs, args, reduce, pure=False))
        if not reduce:
            _gather(client, parts)
            return None
        while len(parts) > 1:
            parts = [client.submit(_reduce, *parts[i:i + FAN_IN], pure=False) if len(parts[i:i + FAN_IN]) > 1
                     else parts[i] for i in range(0, len(parts), FAN_IN)]
        if sh.on_submit is not None:
            sh.on_submit()
        out = _gather(client, parts)[0]
        if timed:
            sh.rounds.append({"kind": timed, "seconds": time.perf_counter() - t0})
        return out


def _t_group(fn: Callable, shards: list[Any], specs: list[tuple], args: tuple, reduce: bool) -> Any:
    """Runs on a worker: ``fn`` on each of its shards (in order) and their sum."""
    parts = [fn(shard, *spec, *args) for shard, spec in zip(shards, specs)]
    return _reduce(*parts) if reduce else None


def _identity(value: Any) -> Any:
    return value


def _put(client: Any, value: Any) -> Any:
    """A small value on the cluster as a *task* (not ``scatter``): the scheduler keeps its spec, so a worker
    lost with it costs a recomputation, never the fit. Dependents fetch it from the worker holding it."""
    return client.submit(_identity, value, pure=False)


def _workers(client: Any) -> dict[str, int]:
    info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) else client.scheduler_info()
    workers = {w: int(d.get("memory_limit") or 0) for w, d in info.get("workers", {}).items()}
    if not workers:
        raise ClusterError(f"the Dask scheduler at {info.get('address', '?')} has no workers")
    return workers


def _takes_n_workers(client: Any) -> bool:
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


def _gather(client: Any, futures: list[Any]) -> list[Any]:
    """Results of futures; a round whose workers are all gone for ``NO_WORKER_TIMEOUT`` s fails in one line
    (a lost worker's tasks are recomputed by the scheduler meanwhile)."""
    from distributed import wait

    since = None
    while True:
        try:
            wait(futures, timeout=2.0)  # raises TimeoutError when some are still pending
            break
        except TimeoutError:
            pass
        if not client.scheduler_info().get("workers"):
            since = since or time.monotonic()
            if time.monotonic() - since > NO_WORKER_TIMEOUT:
                raise ClusterError(f"no Dask workers for {NO_WORKER_TIMEOUT:g} s: the fit cannot go on")
        else:
            since = None
    try:
        return client.gather(futures)
    except LfoLearnerError:
        raise
    except Exception as exc:
        if type(exc).__name__ == "KilledWorker":
            raise ClusterError(f"a task kept killing its workers: {exc}") from None
        raise
