"""A sweep's store: one file per finished work item, reused on a rerun and shared between runs.

With a ``store`` folder, every finished item is written there as it completes (atomically, under a
digest of its key) and skipped on a rerun: an interrupted sweep loses only the items in flight. What
is read back is checked — valid JSON, the item's own key, and the sweep's own ``check`` of the
result (the safety benchmark's: every episode its key asks for) — and a file that fails is named in
a warning, run again and counted as run, and replaced only once its new result is written.

Two runs sharing a store (two drivers on one ``--out``, on one machine or on a shared mount) share
the work: a driver takes an advisory lock (``fcntl.flock``) on ``<digest>.lock`` before it starts an
item and holds it until the result is stored. An item another run holds is passed over and tried
again every second; once its lock is free it is read from the store (or, if the other run failed or
died without storing it, run here). Locks are per item, not per store, so two sweeps over different
configurations on one ``--out`` still run side by side. A driver that dies releases its locks with
its file descriptors; a released lock file is unlinked by its holder, and a lock is taken only on
the file still at its path, so no stale lock outlives its run. Where the filesystem has no locks the
sweep runs unlocked (with one warning).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


def store_path(store: Path, key: Any) -> Path:
    return store / f"{hashlib.sha256(key_text(key).encode()).hexdigest()[:24]}.json"


#: A sweep's check of a stored result: ``check(key, result)`` is why it cannot be reused, or None.
Check = Callable[[Any, Any], "str | None"]


def read_stored(store: str | Path, key: Any, check: Check | None = None) -> tuple[bool, Any]:
    """(True, result) of an item in a sweep store; (False, None) where there is none; (False, why)
    where its file cannot be reused: not JSON (torn or empty), another key's, or failing ``check``."""
    path = store_path(Path(store), key)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return False, None
    except (OSError, UnicodeDecodeError) as e:
        return False, f"cannot be read ({e})"
    if not text.strip():
        return False, "is empty"
    try:
        record = json.loads(text)
    except json.JSONDecodeError as e:
        return False, f"is not valid JSON ({e.msg} at character {e.pos}; torn?)"
    if not isinstance(record, dict) or not {"key", "result"} <= record.keys():
        return False, "is not a stored item (a JSON object of key and result)"
    if record["key"] != json.loads(key_text(key)):
        return False, "holds another item's key"
    problem = check(record["key"], record["result"]) if check is not None else None
    return (False, problem) if problem else (True, record["result"])


def load_stored(store: str | Path | None, key: Any, check: Check | None = None) -> tuple[bool, Any]:
    """(found, result) of an item in a sweep store (a stored key must match exactly, and the
    result pass ``check`` where one is given)."""
    if store is None:
        return False, None
    found, value = read_stored(store, key, check)
    return (True, value) if found else (False, None)


def save_stored(store: str | Path, key: Any, result: Any) -> None:
    """Write one item's result atomically (a driver killed mid-write leaves the old state)."""
    path = store_path(Path(store), key)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"key": json.loads(key_text(key)), "result": result}) + "\n")
    tmp.replace(path)


class StoreLocks:
    """Per-item advisory locks on a store (module docstring): :meth:`take` is False while another
    run holds the item."""

    def __init__(self, store: Path | None):
        self.store, self.held = store, {}
        try:
            import fcntl
        except ImportError:  # not POSIX: no locks
            self.fcntl = None
        else:
            self.fcntl = fcntl

    def take(self, key: Any) -> bool:
        if self.store is None or self.fcntl is None:
            return True
        path = store_path(self.store, key).with_suffix(".lock")
        while True:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                return self._unlocked(e)
            try:
                self.fcntl.flock(fd, self.fcntl.LOCK_EX | self.fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return False
            except OSError as e:
                os.close(fd)
                return self._unlocked(e)
            try:
                mine = os.path.samestat(os.fstat(fd), os.stat(path))
            except FileNotFoundError:
                mine = False
            if mine:
                break
            os.close(fd)  # its holder unlinked it on release: lock the file now at the path
        self.held[key_text(key)] = (fd, path)
        for stale in path.parent.glob(f"{path.stem}.*.tmp"):  # a killed run's unfinished write
            stale.unlink(missing_ok=True)
        return True

    def _unlocked(self, error: OSError) -> bool:
        warnings.warn(f"{self.store}: no advisory locks here ({error}); runs sharing it may repeat work", stacklevel=3)
        self.fcntl = None
        return True

    def release(self, key: Any) -> None:
        held = self.held.pop(key_text(key), None)
        if held is not None:
            fd, path = held
            with contextlib.suppress(OSError):
                path.unlink()  # while still held: a waiter that locked the old file sees it is gone
            os.close(fd)

    def release_all(self) -> None:
        for fd, path in list(self.held.values()):
            with contextlib.suppress(OSError):
                path.unlink()
            os.close(fd)
        self.held.clear()
