"""One execution layer for a sweep's independent work items: in this process, a local process pool,
or a Ray cluster.

A sweep (the safety benchmark's perception × shield configurations, a few-shot table's cells,
pretraining several methods, training seeds, a dataset's shards) is a list of :class:`WorkItem`:
a key, an importable function and its arguments. :func:`run_items` runs them and returns their
results **in the items' order**, whatever order they finished in, so a report assembled from them
is the same bytes on one core, a pool or a cluster — provided every item seeds itself from its own
arguments (none may draw from a shared generator).

With a ``store`` folder, every finished item is written there as it completes (atomically, under a
digest of its key) and skipped on a rerun: an interrupted sweep loses only the items in flight. A
failing item does not stop the others: they finish and are stored, then :class:`SweepError` names
the failed keys with their tracebacks. On Ray a worker process that dies (killed, out of memory) is
retried up to ``max_retries`` times (Ray's task retries); an exception raised by the item itself is
not retried — it would fail again.

Ray is optional (``pip install -e '.[ray]'``): ``backend="ray"`` connects to ``address``
(``auto``, ``ray://host:port``, or ``RAY_ADDRESS``) or, without one, starts a local cluster for the
sweep. Each task runs with one torch thread; a large input shared by every item (weights, a suite)
is put in Ray's object store once (``shared``).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import multiprocessing
import os
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from envs.config import ConfigError, check_bounds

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
    ``key`` names it in the store, in progress and in errors; it must be JSON and unique in the sweep."""

    key: Any
    fn: str
    args: tuple = ()
    cpus: int = 1  # CPUs the item keeps busy (Ray reserves them; e.g. a training run's env workers)


class SweepError(RuntimeError):
    """Some items crashed (the others finished and are stored): ``failures`` maps each failed key's
    JSON to its traceback (or, for bad input among them, its one-line message)."""

    def __init__(self, failures: dict[str, str]):
        self.failures = failures
        lines = [f"{len(failures)} item(s) failed:"] + [f"--- {short(k)}\n{tb}" for k, tb in failures.items()]
        super().__init__("\n".join(lines))


def short(text: str, limit: int = 200) -> str:
    """A key's JSON cut for messages (a suite's key lists every episode)."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


#: Fields a report may differ in between runs of the same sweep: wall times, output paths, the
#: run's provenance (its command and date) and where it ran (``execution``: backend, workers);
#: also any ``*per_second*``, ``*_seconds`` and ``*_ms`` figure (rates, adaptation and inference
#: times).
TIMING_FIELDS = ("seconds", "paths", "provenance", "execution")


def _timing(key: str) -> bool:
    return key in TIMING_FIELDS or "per_second" in key or key.endswith(("_seconds", "_ms"))


def without_timing(obj: Any) -> Any:
    """A report (nested dicts and lists) less its timing fields (:data:`TIMING_FIELDS`): what
    must be the same bytes on every backend."""
    if isinstance(obj, dict):
        return {k: without_timing(v) for k, v in obj.items() if not (isinstance(k, str) and _timing(k))}
    if isinstance(obj, list):
        return [without_timing(v) for v in obj]
    return obj


def key_text(key: Any) -> str:
    """The canonical JSON of a key (sorted, compact): what the store and errors name an item by."""
    return json.dumps(key, sort_keys=True, separators=(",", ":"), default=str)


def _store_path(store: Path, key: Any) -> Path:
    return store / f"{hashlib.sha256(key_text(key).encode()).hexdigest()[:24]}.json"


def load_stored(store: str | Path | None, key: Any) -> tuple[bool, Any]:
    """(found, result) of an item in a sweep store (a stored key must match exactly)."""
    if store is None:
        return False, None
    path = _store_path(Path(store), key)
    if not path.is_file():
        return False, None
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False, None  # a torn file from a killed driver: rerun the item
    if not isinstance(record, dict) or "result" not in record or record.get("key") != json.loads(key_text(key)):
        return False, None
    return True, record["result"]


def save_stored(store: str | Path, key: Any, result: Any) -> None:
    """Write one item's result atomically (a driver killed mid-write leaves the old state)."""
    path = _store_path(Path(store), key)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"key": json.loads(key_text(key)), "result": result}) + "\n")
    tmp.replace(path)


def resolve(fn: str) -> Callable:
    """The function named ``module:function``."""
    module, _, name = fn.partition(":")
    if not module or not name:
        raise ConfigError(f"work item function {fn!r} must be 'module:function'")
    return getattr(importlib.import_module(module), name)  # a misspelt name is a bug: its traceback


def _one_thread() -> None:
    """A worker process runs its item with one torch thread: several workers with more each would
    oversubscribe the cores. (In process, the driver's own setting is left alone.)"""
    import torch

    torch.set_num_threads(1)


def _call(fn: str, args: tuple, shared: Any, has_shared: bool) -> Any:
    f = resolve(fn)
    return f(shared, *args) if has_shared else f(*args)


#: The failure kinds of an item: bad input (a one-line ConfigError) and anything else (a traceback).
CONFIG, CRASH = "config", "crash"


def _guarded(fn: str, args: tuple, shared: Any, has_shared: bool) -> tuple[bool, Any]:
    """(ok, result) or (False, (kind, message)): an item's exception becomes data, so the others
    go on; bad input keeps its one line, anything else its traceback."""
    try:
        return True, _call(fn, args, shared, has_shared)
    except ConfigError as e:
        return False, (CONFIG, str(e))
    except Exception:  # noqa: BLE001 - reported with its traceback by run_items
        return False, (CRASH, traceback.format_exc())


def _worker_guarded(fn: str, args: tuple, shared: Any, has_shared: bool) -> tuple[bool, Any]:
    _one_thread()
    return _guarded(fn, args, shared, has_shared)


_SHARED: Any = None  # a local pool worker's copy of the sweep's shared input


def _init_pool(shared: Any) -> None:
    global _SHARED
    _SHARED = shared
    _one_thread()


def _pool_call(fn: str, args: tuple, has_shared: bool) -> tuple[bool, Any]:
    return _guarded(fn, args, _SHARED, has_shared)  # _init_pool set one thread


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


def run_items(
    items: Sequence[WorkItem],
    config: ExecutionConfig | None = None,
    *,
    store: str | Path | None = None,
    shared: Any = None,
    desc: str = "",
    progress: bool = True,
    on_result: Callable[[WorkItem, Any], None] | None = None,
) -> list[Any]:
    """Run ``items`` on ``config``'s backend; their results in the items' order.

    ``store``: a folder keeping each finished item (skipped on a rerun). ``shared``: one input
    passed first to every item's function (sent once). ``on_result(item, result)`` runs on the
    driver as each item finishes (stored ones included), e.g. to print a running table. Raises
    :class:`SweepError` after the rest have finished if any item failed."""
    config = config or ExecutionConfig()
    keys = [key_text(it.key) for it in items]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"work item key {short(dup)} appears twice in one sweep")
    for fn in {it.fn for it in items}:
        resolve(fn)  # a misspelt function fails here, once, not in every worker
    has_shared = shared is not None
    results: dict[int, Any] = {}
    bar = _Progress(len(items), desc, progress)
    todo = []
    for i, it in enumerate(items):
        found, result = load_stored(store, it.key)
        if found:
            results[i] = result
            bar.done()
            if on_result:
                on_result(it, result)
        else:
            todo.append(i)
    failures: dict[str, tuple[str, str]] = {}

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
        bar.done()
        if on_result:
            on_result(items[i], value)

    try:
        if not todo:
            pass
        elif config.backend == "ray":
            _run_ray(items, todo, config, shared, has_shared, finish)
        elif config.workers > 1 and len(todo) > 1:
            # spawn, not fork: a worker starts clean (its own PyBullet client, no inherited torch
            # threads), as Ray's workers do.
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(
                min(config.workers, len(todo)), mp_context=ctx, initializer=_init_pool, initargs=(shared,)
            ) as ex:
                futures = {ex.submit(_pool_call, items[i].fn, items[i].args, has_shared): i for i in todo}
                pending = set(futures)
                try:
                    while pending:
                        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in finished:
                            try:  # a worker that died (BrokenProcessPool) or an unpicklable result
                                outcome = fut.result()
                            except Exception:  # noqa: BLE001 - the item's failure, reported below
                                outcome = (False, (CRASH, traceback.format_exc()))
                            finish(futures[fut], *outcome)
                except BaseException:  # the driver's own error or ^C: drop what has not started
                    ex.shutdown(wait=True, cancel_futures=True)
                    raise
        else:
            for i in todo:
                finish(i, *_guarded(items[i].fn, items[i].args, shared, has_shared))
    finally:
        bar.close()
    if failures:
        # In the items' order, not the order they failed in (which a pool's timing decides).
        failures = {k: failures[k] for k in keys if k in failures}
        crashes = {k: m for k, (kind, m) in failures.items() if kind == CRASH}
        if crashes:
            raise SweepError({k: m for k, (_, m) in failures.items()})
        # Bad input only: the first item's one line (they usually share it).
        _, (_, message) = next(iter(failures.items()))
        more = f" (and {len(failures) - 1} more items)" if len(failures) > 1 else ""
        raise ConfigError(f"{message}{more}")
    return [results[i] for i in range(len(items))]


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


def _run_ray(items, todo, config: ExecutionConfig, shared, has_shared, finish) -> None:
    ray = connect_ray(config)
    task = ray.remote(num_cpus=1, max_retries=config.max_retries, retry_exceptions=False)(_worker_guarded)
    shared_ref = ray.put(shared) if has_shared else None
    refs = {
        task.options(num_cpus=items[i].cpus).remote(items[i].fn, items[i].args, shared_ref, has_shared): i for i in todo
    }
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            try:
                outcome = ray.get(ref)
            except Exception:  # noqa: BLE001 - a worker lost beyond its retries, reported per item
                outcome = (False, (CRASH, traceback.format_exc()))
            finish(refs[ref], *outcome)
