"""What runs inside a sweep's workers, and how they stop.

An item is an importable ``module:function`` and its arguments (:func:`resolve`); in a worker its
exception becomes data (:func:`guarded`), so the other items go on. A local pool's workers die with
their driver, even one killed outright (SIGKILL): each asks Linux for ``SIGKILL`` when its parent
exits (``PR_SET_PDEATHSIG``), and elsewhere watches its parent from a thread. While a sweep runs,
SIGTERM reaches the driver as :class:`Terminated`, handled as ^C.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

from envs.config import ConfigError

#: Seconds between tries at an item another run holds, and between a parentless worker's checks.
POLL_SECONDS = 1.0


def cause_line(exc: BaseException) -> str:
    """An exception's one line: its type and the first line of its message."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__qualname__}: {lines[0]}" if lines else type(exc).__qualname__


def resolve(fn: str) -> Callable:
    """The function named ``module:function``."""
    module, _, name = fn.partition(":")
    if not module or not name:
        raise ConfigError(f"work item function {fn!r} must be 'module:function'")
    return getattr(importlib.import_module(module), name)  # a misspelt name is a bug: its traceback


def one_thread() -> None:
    """A worker process runs its item with one torch thread: several workers with more each would
    oversubscribe the cores. (In process, the driver's own setting is left alone.)"""
    import torch

    torch.set_num_threads(1)


def call_item(fn: str, args: tuple, shared: Any, has_shared: bool) -> Any:
    f = resolve(fn)
    return f(shared, *args) if has_shared else f(*args)


#: The failure kinds of an item: bad input (a one-line ConfigError) and anything else (a traceback).
CONFIG, CRASH = "config", "crash"


def guarded(fn: str, args: tuple, shared: Any, has_shared: bool) -> tuple[bool, Any]:
    """(ok, result) or (False, (kind, message, cause)): an item's exception becomes data, so the
    others go on; bad input keeps its one line, anything else its traceback (and its one line)."""
    try:
        return True, call_item(fn, args, shared, has_shared)
    except ConfigError as e:
        return False, (CONFIG, str(e), str(e))
    except Exception as e:  # noqa: BLE001 - reported with its traceback by run_items
        return False, (CRASH, traceback.format_exc(), cause_line(e))


def crash_here(exc: BaseException) -> tuple[bool, Any]:
    """The failure of an item whose worker was lost (or whose result could not be sent back)."""
    return False, (CRASH, traceback.format_exc(), cause_line(exc))


def worker_guarded(fn: str, args: tuple, shared: Any, has_shared: bool) -> tuple[bool, Any]:
    one_thread()
    return guarded(fn, args, shared, has_shared)


_SHARED: Any = None  # a local pool worker's copy of the sweep's shared input
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_driver(driver: int) -> None:
    """Make this pool worker die with its driver, even one killed outright (SIGKILL): Linux sends
    it SIGKILL when its parent exits; elsewhere a thread watches for its parent to change."""
    armed = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            zero = ctypes.c_ulong(0)
            armed = libc.prctl(_PR_SET_PDEATHSIG, ctypes.c_ulong(int(signal.SIGKILL)), zero, zero, zero) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != driver:  # it died before the signal was armed: nobody will send it
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_driver, args=(driver,), name="driver-watch", daemon=True).start()


def _watch_driver(driver: int) -> None:
    while os.getppid() == driver:
        time.sleep(POLL_SECONDS)
    os._exit(1)  # an orphaned worker's result has nowhere to go


def init_pool(shared: Any, driver: int) -> None:
    global _SHARED
    _die_with_driver(driver)
    # ^C at a terminal reaches the whole process group: the driver alone decides what stops (it
    # keeps what has arrived and kills the workers). A handler, not SIG_IGN, so that processes an
    # item starts get the default back when they exec.
    signal.signal(signal.SIGINT, lambda signum, frame: None)
    _SHARED = shared
    one_thread()
    # An item's progress bars need no lock shared with other processes; tqdm's default one is a
    # semaphore, which the resource tracker reports as leaked when an interrupted sweep kills us.
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())


def pool_call(fn: str, args: tuple, has_shared: bool) -> tuple[bool, Any]:
    return guarded(fn, args, _SHARED, has_shared)  # init_pool set one thread


class Terminated(KeyboardInterrupt):
    """SIGTERM reached a sweep's driver: handled as ^C (what has arrived is stored, the items in
    flight are stopped), so a scheduler's or ``kill``'s stop loses no finished item."""


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While a sweep runs, SIGTERM raises :class:`Terminated` in the driver (once: a second one
    kills it outright, and its workers with it). Only from the main thread, and only where SIGTERM
    still has its default action (an application's own handler is left alone)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return

    def stop(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        raise Terminated(f"stopped by {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
