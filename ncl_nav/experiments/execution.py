"""One execution layer for a sweep's independent work items: in this process, a local process pool,
or a Ray cluster.

A sweep (the safety benchmark's perception × shield configurations, a few-shot table's cells,
pretraining several methods, training seeds, a dataset's shards) is a list of :class:`WorkItem`:
a key, an importable function and its arguments. :func:`run_items` runs them and returns their
results **in the items' order**, whatever order they finished in, so a report assembled from them
is the same bytes on one core, a pool or a cluster — provided every item seeds itself from its own
arguments (none may draw from a shared generator).

With a ``store`` folder, every finished item is written there as it completes and skipped on a
rerun, and runs sharing a store share the work (:mod:`ncl_nav.experiments.store`): an interrupted
sweep loses only the items in flight.

A failing item does not stop the others: they finish and are stored, then :class:`SweepError` names
the failed items (by their :attr:`WorkItem.label`) with their one-line causes and tracebacks. On
Ray a worker process that dies (killed, out of memory) is retried up to ``max_retries`` times (Ray's
task retries); an exception raised by the item itself is not retried — it would fail again.

Interrupting the driver (SIGINT, or SIGTERM, which is handled the same way while a sweep runs)
stores every result that has already arrived, stops the items in flight — a local pool's workers
are killed, Ray tasks cancelled — and raises :class:`KeyboardInterrupt`; pool workers die with
their driver even when it is killed outright (:mod:`ncl_nav.experiments.workers`).

Ray is optional (``pip install -e '.[ray]'``): ``backend="ray"`` connects to ``address``
(``auto``, ``ray://host:port``, or ``RAY_ADDRESS``) or, without one, starts a local cluster for the
sweep. Each task runs with one torch thread; a large input shared by every item (weights, a suite)
is put in Ray's object store once (``shared``).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import time
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from envs.config import ConfigError, check_bounds
from ncl_nav.experiments.store import Check, StoreLocks, key_text, read_stored, save_stored, store_path
from ncl_nav.experiments.workers import (
    CRASH,
    POLL_SECONDS,
    crash_here,
    guarded,
    init_pool,
    pool_call,
    resolve,
    sigterm_interrupts,
    worker_guarded,
)

BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_INSTALL = "Ray is not installed: pip install -e '.[ray]' (or pip install 'ray>=2.9')"


@dataclass(frozen=True)
class ExecutionConfig:
    """Where a sweep's items run: the CLI's ``--backend``, ``--workers``, ``--address``,
    ``--max-retries`` (a field of every sweeping command's config)."""

    backend: str = field(default="local", metadata={"choices": BACKENDS, "help": "local (process pool) or ray"})
    workers: int = field(
        default=2, metadata={"min": 1, "help": "items at a time (local: processes; ray: CPUs of a local cluster)"}
    )
    address: str | None = field(
        default=None, metadata={"help": "Ray cluster: auto, ray://host:port (default: RAY_ADDRESS, else a local one)"}
    )
    max_retries: int = field(default=2, metadata={"min": 0, "help": "Ray: reruns of an item whose worker died"})

    def __post_init__(self):
        check_bounds(self)
        if self.address is not None and self.backend != "ray":
            raise ConfigError(f"address = {self.address!r} needs backend = 'ray' (got {self.backend!r})")


@dataclass(frozen=True)
class WorkItem:
    """One independent unit of a sweep: ``fn`` (``"module:function"``, importable on every worker)
    called as ``fn(*args)`` — or ``fn(shared, *args)`` when the sweep has a ``shared`` input.
    ``key`` names it in the store and in progress; it must be JSON and unique in the sweep.
    ``label`` names it in errors (default: its key's JSON, cut short)."""

    key: Any
    fn: str
    args: tuple = ()
    cpus: int = 1  # CPUs the item keeps busy (Ray reserves them; e.g. a training run's env workers)
    label: str = ""

    @property
    def name(self) -> str:
        """How messages name the item: its label, else its key's JSON (cut)."""
        return self.label or short(key_text(self.key))


class SweepError(RuntimeError):
    """Some items crashed (the others finished and are stored): ``failures`` maps each failed key's
    JSON to its traceback (or, for bad input among them, its one-line message); ``names`` maps it
    to the item's label and ``causes`` to its exception's one line. The message lists every failed
    item by name with its cause, then the tracebacks."""

    def __init__(
        self,
        failures: dict[str, str],
        names: dict[str, str] | None = None,
        causes: dict[str, str] | None = None,
        total: int | None = None,
    ):
        self.failures = failures
        self.names = {k: (names or {}).get(k) or short(k) for k in failures}
        self.causes = {k: (causes or {}).get(k) or _last_line(tb) for k, tb in failures.items()}
        of = f" of {total}" if total is not None else ""
        lines = [f"{len(failures)}{of} item(s) failed (the others finished):"]
        lines += [f"  {self.names[k]}: {self.causes[k]}" for k in failures]
        lines += [f"--- {self.names[k]}\n{tb.rstrip()}" for k, tb in failures.items()]
        super().__init__("\n".join(lines))


def short(text: str, limit: int = 200) -> str:
    """A key's JSON cut for messages (a suite's key lists every episode)."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _last_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1].strip() if lines else ""


class _Progress:
    """Items done / total with an ETA on the driver (tqdm), counting items found in the store."""

    def __init__(self, total: int, desc: str, show: bool):
        self.bar = None
        if show and total:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc or "items", unit="item")

    def done(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _InProcess:
    """Runs each item in the driver when it starts."""

    def __init__(self, items, shared, has_shared):
        self.items, self.shared, self.has_shared = items, shared, has_shared
        self.capacity, self.done = 1, []

    @property
    def busy(self) -> int:
        return len(self.done)

    def start(self, i: int) -> None:
        it = self.items[i]
        self.done.append((i, guarded(it.fn, it.args, self.shared, self.has_shared)))

    def collect(self, timeout: float | None) -> list:
        done, self.done = self.done, []
        return done

    def stop(self) -> list:
        return self.collect(0)

    def close(self) -> None:
        pass


class _Pool:
    """A local process pool of spawned workers that die with the driver."""

    def __init__(self, items, shared, has_shared, workers: int):
        # spawn, not fork: a worker starts clean (its own PyBullet client, no inherited torch
        # threads), as Ray's workers do.
        self.ctx = multiprocessing.get_context("spawn")
        self.items, self.shared, self.has_shared, self.capacity, self.futures = items, shared, has_shared, workers, {}
        self.ex = self._executor()

    def _executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self.capacity, mp_context=self.ctx, initializer=init_pool, initargs=(self.shared, os.getpid())
        )

    @property
    def busy(self) -> int:
        return len(self.futures)

    def start(self, i: int) -> None:
        it = self.items[i]
        try:
            fut = self.ex.submit(pool_call, it.fn, it.args, self.has_shared)
        except BrokenProcessPool:  # a worker died (its items fail): the items after it get a new pool
            self.ex.shutdown(wait=True)
            self.ex = self._executor()
            fut = self.ex.submit(pool_call, it.fn, it.args, self.has_shared)
        self.futures[fut] = i

    def _outcome(self, fut) -> tuple[bool, Any]:
        try:  # a worker that died (BrokenProcessPool) or an unpicklable result
            return fut.result()
        except Exception as e:  # noqa: BLE001 - the item's failure, reported by run_items
            return crash_here(e)

    def collect(self, timeout: float | None) -> list:
        finished, _ = wait(self.futures, timeout=timeout, return_when=FIRST_COMPLETED)
        return [(self.futures.pop(f), self._outcome(f)) for f in finished]

    def stop(self) -> list:
        """The results that have arrived; then the workers are killed, the rest dropped."""
        arrived = [f for f in self.futures if f.done() and not f.cancelled() and f.exception() is None]
        out = [(self.futures.pop(f), f.result()) for f in arrived]
        for proc in list((getattr(self.ex, "_processes", None) or {}).values()):
            with contextlib.suppress(OSError, ValueError):
                proc.kill()
        self.ex.shutdown(wait=True, cancel_futures=True)
        # Let its queues go now, not at exit, where the resource tracker would report their
        # semaphores as leaked (the traceback being raised keeps this runner alive).
        self.futures.clear()
        self.ex = None
        return out

    def close(self) -> None:
        if self.ex is not None:
            self.ex.shutdown(wait=True)


class _Ray:
    """Ray tasks, as many in flight as the cluster has CPUs."""

    def __init__(self, items, shared, has_shared, config: ExecutionConfig):
        self.ray = ray = connect_ray(config)
        self.task = ray.remote(num_cpus=1, max_retries=config.max_retries, retry_exceptions=False)(worker_guarded)
        self.shared_ref = ray.put(shared) if has_shared else None
        self.items, self.has_shared, self.refs = items, has_shared, {}
        self.capacity = max(config.workers, int(ray.cluster_resources().get("CPU", 1)))

    @property
    def busy(self) -> int:
        return len(self.refs)

    def start(self, i: int) -> None:
        it = self.items[i]
        opts = self.task.options(num_cpus=it.cpus)
        self.refs[opts.remote(it.fn, it.args, self.shared_ref, self.has_shared)] = i

    def _outcome(self, ref) -> tuple[bool, Any]:
        try:
            return self.ray.get(ref)
        except Exception as e:  # noqa: BLE001 - a worker lost beyond its retries, reported per item
            return crash_here(e)

    def collect(self, timeout: float | None) -> list:
        ready, _ = self.ray.wait(list(self.refs), num_returns=1, timeout=timeout)
        return [(self.refs.pop(r), self._outcome(r)) for r in ready]

    def stop(self) -> list:
        if not self.refs:
            return []
        ready, rest = self.ray.wait(list(self.refs), num_returns=len(self.refs), timeout=0)
        out = [(self.refs.pop(r), self._outcome(r)) for r in ready]
        for ref in rest:
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)
        self.refs.clear()
        return [(i, o) for i, o in out if o[0]]

    def close(self) -> None:
        pass


def run_items(
    items: Sequence[WorkItem],
    config: ExecutionConfig | None = None,
    *,
    store: str | Path | None = None,
    shared: Any = None,
    desc: str = "",
    progress: bool = True,
    on_result: Callable[[WorkItem, Any], None] | None = None,
    check: Check | None = None,
    tally: dict[str, int] | None = None,
) -> list[Any]:
    """Run ``items`` on ``config``'s backend; their results in the items' order.

    ``store``: a folder keeping each finished item (skipped on a rerun, shared with a concurrent
    run: module docstring); ``check(key, result)`` says why a stored result cannot be reused (None:
    it can). ``shared``: one input passed first to every item's function (sent once).
    ``on_result(item, result)`` runs on the driver as each item finishes (stored ones included),
    e.g. to print a running table. ``tally``, where given, gets ``run`` (items computed by this
    call) and ``reused`` (read from the store). Raises :class:`SweepError` after the rest have
    finished if any item failed; :class:`KeyboardInterrupt` (:class:`Terminated` for SIGTERM) once
    what has arrived is stored, if interrupted."""
    config = config or ExecutionConfig()
    keys = [key_text(it.key) for it in items]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"work item key {short(dup)} appears twice in one sweep")
    for fn in {it.fn for it in items}:
        resolve(fn)  # a misspelt function fails here, once, not in every worker
    has_shared = shared is not None
    store = Path(store) if store is not None else None
    results: dict[int, Any] = {}
    counts = {"run": 0, "reused": 0}
    bar = _Progress(len(items), desc, progress)

    def reuse(i: int, result: Any) -> None:
        results[i] = result
        counts["reused"] += 1
        bar.done()
        if on_result:
            on_result(items[i], result)

    def stored(i: int) -> bool:
        found, value = read_stored(store, items[i].key, check) if store is not None else (False, None)
        if found:
            reuse(i, value)
        return found

    todo = []
    for i, it in enumerate(items):
        found, value = read_stored(store, it.key, check) if store is not None else (False, None)
        if found:
            reuse(i, value)
            continue
        if value is not None:
            warnings.warn(f"{store_path(store, it.key)} ({it.name}) {value}; running it again", stacklevel=2)
        todo.append(i)
    failures: dict[str, tuple[str, str, str]] = {}

    def finish(i: int, ok: bool, value: Any) -> None:
        if not ok:
            failures[keys[i]] = value
            bar.done()
            return
        if store is not None:  # a stored result reads back as JSON: hand out the same on a fresh run
            value = json.loads(json.dumps(value))
        results[i] = value
        if store is not None:
            save_stored(store, items[i].key, value)
        counts["run"] += 1
        bar.done()
        if on_result:
            on_result(items[i], value)

    claims = StoreLocks(store)
    runner = None
    try:
        with sigterm_interrupts():
            if not todo:
                pass
            elif config.backend == "ray":
                runner = _Ray(items, shared, has_shared, config)
            elif config.workers > 1 and len(todo) > 1:
                runner = _Pool(items, shared, has_shared, min(config.workers, len(todo)))
            else:
                runner = _InProcess(items, shared, has_shared)
            try:
                if runner is not None:
                    _drive(todo, runner, claims, items, stored, finish)
            except BaseException:  # ^C, SIGTERM or the driver's own error: keep what has arrived
                for i, outcome in runner.stop() if runner is not None else ():
                    if outcome[0]:
                        with contextlib.suppress(Exception):  # the first error is the one raised
                            finish(i, *outcome)
                raise
            finally:
                if runner is not None:
                    runner.close()
    finally:
        claims.release_all()
        bar.close()
        if tally is not None:
            tally.update(counts)
    if failures:
        # In the items' order, not the order they failed in (which a pool's timing decides).
        failures = {k: failures[k] for k in keys if k in failures}
        crashes = {k: m for k, (kind, m, _) in failures.items() if kind == CRASH}
        if crashes:
            names = {keys[i]: it.name for i, it in enumerate(items) if keys[i] in failures}
            raise SweepError(
                {k: m for k, (_, m, _) in failures.items()},
                names,
                {k: c for k, (_, _, c) in failures.items()},
                total=len(items),
            )
        # Bad input only: the first item's one line (they usually share it).
        _, (_, message, _) = next(iter(failures.items()))
        more = f" (and {len(failures) - 1} more items)" if len(failures) > 1 else ""
        raise ConfigError(f"{message}{more}")
    return [results[i] for i in range(len(items))]


def _drive(todo, runner, claims: StoreLocks, items, stored, finish) -> None:
    """Start ``todo`` on ``runner`` as it has room, each once this run holds its claim (an item
    another run holds is tried again each round, and read from the store once it is free)."""
    queue, held = deque(todo), []
    while queue or held or runner.busy:
        queue.extendleft(reversed(held))
        held = []
        while queue and runner.busy < runner.capacity:
            i = queue.popleft()
            if not claims.take(items[i].key):
                held.append(i)
                continue
            if stored(i):  # another run finished it since this one read the store
                claims.release(items[i].key)
                continue
            runner.start(i)
        if runner.busy:
            for i, outcome in runner.collect(POLL_SECONDS if held else None):
                try:
                    finish(i, *outcome)
                finally:
                    claims.release(items[i].key)
        elif held:
            time.sleep(POLL_SECONDS)  # only items other runs hold are left: wait for them


def _ray_module():
    try:
        import ray
    except ImportError as e:
        raise ConfigError(RAY_INSTALL) from e
    return ray


def connect_ray(config: ExecutionConfig):
    """Connect to (or start) the Ray cluster of ``config``; returns the ``ray`` module. An
    already-connected driver (a test's cluster, a notebook's) is used as it is."""
    ray = _ray_module()
    if not ray.is_initialized():
        address = config.address or os.environ.get("RAY_ADDRESS")
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:  # "local": a new cluster for the sweep even where `ray start` runs one
                ray.init(address="local", num_cpus=config.workers, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as e:
            where = f"address = {address!r}" if address else "a local cluster"
            raise ConfigError(f"cannot start Ray on {where}: {str(e).splitlines()[0]}") from e
    return ray
