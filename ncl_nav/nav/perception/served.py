"""One segmenter serving the envs of a vector env: their frames are predicted in batches.

Each env of a ``SubprocVecEnv`` (or Gymnasium ``AsyncVectorEnv``) would otherwise load its own
segmenter and predict its frames one at a time. A :class:`PerceptionServer` holds one
perception plug-in in the driver process (on the GPU where there is one) and answers the
:class:`ServedPerception` clients the envs hold instead of their own plug-in::

    with PerceptionServer("ncl", device="cuda") as server:
        venv = SubprocVecEnv([lambda: gym.make("NCLIndoorNav-v0", perception=server.client())] * 8)

A client is an ordinary :class:`~ncl_nav.nav.perception.Perception`: the env, its
:class:`~ncl_nav.nav.support.DomainAdapter` and shield do not know the segmenter is elsewhere, so
``gym.make("NCLIndoorNav-v0", perception="ncl")`` is unchanged for a single env, and an env's
masks are the ones its own plug-in would give (a learned segmenter's masks do not depend on the
batch they are predicted in on the CPU: ``tests/ncl_nav/nav/test_served.py`` checks it; on CUDA,
cuDNN may pick other kernels for other batch sizes, which is not measured here).

**Batching.** The envs of a vector env step in lockstep, so their frames reach the server
within a few milliseconds of each other. The server waits for the first, then up to
``max_wait`` seconds for a frame from every other client that asked within the last
``active_window`` seconds (an idle client — an evaluation env between evaluations — does not
hold the batch up), and predicts them with one :meth:`~Perception.predict_batch` per domain
adaptation: frames of envs in different domains are different models after adaptation (the
depth module and the fusion are fine-tuned per domain; only the RGB backbone is shared). Envs
in the same domain share one adaptation and its batches: their support frames are the same
(:func:`~ncl_nav.nav.support.support_seed` seeds a domain's support building by its name).

**Adaptation.** A client's ``adapt(support, key)`` sends the support frames; the server adapts
once per distinct support set (keyed by the domain name and a digest of the frames), so envs
that enter the same domain from the same support frames share one adaptation instead of
training it once each. The client keeps each domain's support frames (as many as the
perception keeps adaptations) and adapts again, identically, where the server has dropped one.

Transport: ``multiprocessing.connection`` (a Unix socket on Linux and macOS, a named pipe on
Windows) with a random authentication key; a client pickles as its address and key and
connects on first use, so it travels to vector-env workers however they are started.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import pickle
import queue
import secrets
import socket
import threading
import time
import traceback
from collections import OrderedDict, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Client, Connection, Listener, address_type

import numpy as np

from envs.config import ConfigError
from ncl_nav.nav.perception.base import Perception, SupportFrame


class RemoteTraceback(Exception):
    """The server-side traceback of an error raised in the served perception (the cause of the
    client's re-raised exception, as :mod:`concurrent.futures` reports a worker's)."""


@dataclass
class ServerStats:
    """What a server has done: frames predicted, batches run (``batch_sizes``: frames per batch →
    how many batches), adaptations trained and adaptations another client had already made."""

    frames: int = 0
    batches: int = 0
    batch_sizes: dict[int, int] = field(default_factory=dict)
    adaptations: int = 0
    shared_adaptations: int = 0
    predict_seconds: float = 0.0

    @property
    def mean_batch(self) -> float:
        """Frames per batch on average (0 before the first)."""
        return self.frames / self.batches if self.batches else 0.0


_STOP = object()


def _shut(conn: Connection) -> bool:
    """Shut ``conn``'s socket down so that the thread blocked reading it wakes (on Linux, close()
    alone does not) and its peer sees the end of the stream; its reader then closes it, the only
    one to (a second closer could close a descriptor already reused). False if it is not a
    socket (a Windows pipe): the caller must close it."""
    try:
        with socket.socket(fileno=os.dup(conn.fileno())) as sock:
            sock.shutdown(socket.SHUT_RDWR)
    except (OSError, ValueError):
        return False
    return True


class PerceptionServer:
    """Serves one perception plug-in to many :class:`ServedPerception` clients (module docstring).

    ``perception`` is a spec of :func:`~ncl_nav.nav.perception.make_perception` or a
    :class:`~ncl_nav.nav.perception.Perception` instance; ``device`` is where a learned one runs.
    ``max_wait`` (seconds) bounds how long a frame waits for the other clients' frames,
    ``active_window`` (seconds) how recently a client must have asked to be waited for.
    The server runs on threads of the calling process; :meth:`close` (or leaving the ``with``
    block) stops it and its clients' next call fails.
    """

    def __init__(
        self,
        perception: str | Perception = "ncl",
        device: str = "cpu",
        *,
        max_wait: float = 0.005,
        active_window: float = 1.0,
    ):
        from ncl_nav.nav.perception import make_perception

        for name, value in (("max_wait", max_wait), ("active_window", active_window)):
            if not isinstance(value, (int, float)) or not np.isfinite(value) or value < 0:
                raise ConfigError(f"{name} = {value!r} must be a finite number of seconds >= 0")
        self.perception = make_perception(perception, device=device)
        self.max_wait, self.active_window = float(max_wait), float(active_window)
        self.stats = ServerStats()
        self._authkey = secrets.token_bytes(32)
        self._listener = Listener(authkey=self._authkey)
        self._queue: queue.Queue = queue.Queue()
        self._conns: dict[int, Connection] = {}
        self._last_ask: dict[int, float] = {}  # client id → when it last asked for a mask
        # support keys adapted at least once: a plug-in whose select() is a no-op never says a key
        # is missing, so "selectable" alone would skip its first adaptation
        self._known: set[str] = set()
        self._ids = itertools.count()
        self._lock = threading.Lock()
        self._closed = False
        self._threads = [
            threading.Thread(target=self._accept, name="perception-accept", daemon=True),
            threading.Thread(target=self._serve, name="perception-serve", daemon=True),
        ]
        for t in self._threads:
            t.start()

    @property
    def address(self):
        """Where clients connect (a socket path on Linux)."""
        return self._listener.address

    def client(self) -> ServedPerception:
        """A perception plug-in for one env (picklable; give each env its own)."""
        p = self.perception
        return ServedPerception(self.address, self._authkey, bool(p.needs_truth), bool(p.needs_support))

    def close(self) -> None:
        """Stop serving: requests still waiting get an error, connected clients an error on their
        next call (their connections are shut down, which wakes the threads reading them)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._wake_accept()
        for t in self._threads:
            t.join(timeout=5)
        try:
            self._listener.close()
        except OSError:
            pass
        with self._lock:
            conns = list(self._conns.items())
        for cid, c in conns:
            if not _shut(c):  # no socket to shut down: take it from its reader and close it here
                with self._lock:
                    mine = self._conns.pop(cid, None) is not None
                if mine:
                    try:
                        c.close()
                    except OSError:
                        pass

    def _wake_accept(self) -> None:
        """Wake a blocked ``accept()`` (closing the listener does not) with a bare connection that
        fails its handshake. Bare: should the accept thread have left already, a connection with a
        handshake would wait for it forever."""
        family = address_type(self.address)
        if family == "AF_PIPE":  # Windows: only a client can open the pipe; never wait on it
            threading.Thread(target=self._connect_and_drop, daemon=True).start()
            return
        try:
            with socket.socket(getattr(socket, family)) as sock:
                sock.settimeout(1.0)
                sock.connect(self.address)
        except OSError:
            pass

    def _connect_and_drop(self) -> None:
        try:
            Client(self.address, authkey=self._authkey).close()
        except Exception:
            pass

    def __enter__(self) -> PerceptionServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- threads ------------------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._closed:
            try:
                conn = self._listener.accept()
            # OSError: the listener closed; AuthenticationError (a ProcessError) and EOFError: a
            # client that failed the handshake. Neither may stop the server accepting the others.
            except Exception:
                if self._closed:
                    return
                continue
            with self._lock:  # checked under the lock: close() collects the table under it
                if self._closed:
                    conn.close()
                    return
                cid = next(self._ids)
                self._conns[cid] = conn
            threading.Thread(target=self._read, args=(cid, conn), name=f"perception-read-{cid}", daemon=True).start()

    def _read(self, cid: int, conn: Connection) -> None:
        while True:
            try:
                msg = conn.recv()
            # TypeError: the handle was closed under a blocked read (the server closing)
            except (EOFError, OSError, TypeError):
                with self._lock:
                    mine = self._conns.pop(cid, None) is not None
                    self._last_ask.pop(cid, None)
                if mine:  # one closer per connection: a second close() could close a reused fd
                    try:
                        conn.close()
                    except OSError:
                        pass
                return
            self._queue.put((cid, msg))

    def _serve(self) -> None:
        stop = False
        while not stop:
            item = self._queue.get()
            if item is _STOP:
                break
            pending = [item]
            stop = item[1][0] == "predict" and self._gather(pending)
            predicts = []
            for cid, msg in pending:
                if msg[0] == "predict":
                    predicts.append((cid, msg))
                else:
                    self._reply(cid, self._answer(msg))
            if predicts:
                self._predict(predicts)
        # Closed: whoever still waits gets an error rather than waiting forever.
        closed = ("error", RuntimeError("perception server closed"), "")
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not _STOP:
                self._reply(item[0], closed)

    def _gather(self, pending: list) -> bool:
        """Add the frames of the other active clients that arrive within ``max_wait`` (and any
        control message that comes between). True if the server was closed meanwhile."""
        now = time.monotonic()
        with self._lock:
            active = {c for c, t in self._last_ask.items() if now - t <= self.active_window and c in self._conns}
        asking = {pending[0][0]}
        deadline = now + self.max_wait
        while not active <= asking:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                item = self._queue.get(timeout=left)
            except queue.Empty:
                break
            if item is _STOP:
                return True
            pending.append(item)
            if item[1][0] == "predict":
                asking.add(item[0])
        return False

    def _answer(self, msg: tuple):
        """Reply to a control message: ``adapt`` (train, or reuse the adaptation of the same support)."""
        try:
            if msg[0] == "adapt":
                _, key, rgb, scan, mask = msg
                if key in self._known and self._has(key):
                    self.stats.shared_adaptations += 1
                else:
                    support = [SupportFrame(r, s, m) for r, s, m in zip(rgb, scan, mask)]
                    self.perception.adapt(support, key=key)
                    self._known.add(key)
                    self.stats.adaptations += 1
                return ("ok",)
            raise ValueError(f"unknown request {msg[0]!r}")
        except Exception as exc:  # the client re-raises it; the server serves on
            return ("error", exc, traceback.format_exc())

    def _has(self, key: str) -> bool:
        """Whether the perception still holds the adaptation ``key`` (a bounded cache may drop one)."""
        try:
            self.perception.select(key)
        except KeyError:
            return False
        return True

    def _predict(self, predicts: list) -> None:
        """One ``predict_batch`` per adaptation key among the waiting frames."""
        now = time.monotonic()
        groups: dict[str | None, list] = defaultdict(list)
        for cid, msg in predicts:
            with self._lock:
                if cid in self._conns:  # not one that left while its frame waited
                    self._last_ask[cid] = now
            groups[msg[1]].append((cid, msg))
        start = time.perf_counter()
        for key, items in groups.items():
            try:
                if key is not None and self.perception.needs_support and not self._has(key):
                    for cid, _ in items:
                        self._reply(cid, ("missing",))
                    continue
                rgb = np.concatenate([m[2] for _, m in items])
                scan = np.concatenate([m[3] for _, m in items])
                truth = None if items[0][1][4] is None else np.concatenate([m[4] for _, m in items])
                masks = self.perception.predict_batch(rgb, scan, truth)
            except Exception as exc:
                reply = ("error", exc, traceback.format_exc())
                for cid, _ in items:
                    self._reply(cid, reply)
                continue
            n = len(rgb)
            self.stats.frames += n
            self.stats.batches += 1
            self.stats.batch_sizes[n] = self.stats.batch_sizes.get(n, 0) + 1
            i = 0
            for cid, msg in items:
                k = len(msg[2])
                self._reply(cid, ("ok", masks[i : i + k]))
                i += k
        self.stats.predict_seconds += time.perf_counter() - start

    def _reply(self, cid: int, reply: tuple) -> None:
        with self._lock:
            conn = self._conns.get(cid)
        if conn is None:  # the client went away while its request waited
            return
        if reply[0] == "error":
            try:  # the client must be able to rebuild it (an __init__ of several arguments cannot)
                pickle.loads(pickle.dumps(reply[1]))
            except Exception:
                reply = ("error", RuntimeError(f"{type(reply[1]).__name__}: {reply[1]}"), reply[2])
        try:
            conn.send(reply)
        except Exception:  # gone meanwhile (its reader drops it); the server serves on
            pass


def support_key(key: str | None, support: Sequence[SupportFrame]) -> str:
    """The server's key of an adaptation: the domain key and a digest of its support frames (two
    envs that adapt the same domain from the same frames share the adaptation; from other
    frames, they do not)."""
    h = hashlib.blake2b(digest_size=12)
    for s in support:
        for a in (s.rgb, s.scan, s.mask):
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())
    return f"{key}#{h.hexdigest()}"


class ServedPerception(Perception):
    """A perception plug-in whose segmenter runs in a :class:`PerceptionServer` (made by
    :meth:`PerceptionServer.client`). It connects on first use; its errors are the served
    perception's, re-raised here with the server's traceback as their cause."""

    def __init__(self, address, authkey: bytes, needs_truth: bool, needs_support: bool, max_kept: int = 32):
        self.address, self.authkey = address, authkey
        self.needs_truth, self.needs_support = needs_truth, needs_support
        self.max_kept = max_kept
        self._conn: Connection | None = None
        self._pid = os.getpid()  # the process that made the connection
        self._supports: OrderedDict[str | None, tuple[str, tuple]] = OrderedDict()  # key → (server key, frames)
        self._current: str | None = None  # the selected domain key

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_conn"] = None  # a connection does not travel; the copy connects on its first call
        return state

    def detached(self) -> ServedPerception:
        """A new client of the same server with none of this one's state (the adaptation an env
        selected is the env's own: :func:`~ncl_nav.nav.perception.make_perception` gives every
        env that is handed this instance its own detached copy)."""
        return ServedPerception(self.address, self.authkey, self.needs_truth, self.needs_support, self.max_kept)

    def _call(self, *msg):
        # A connection made before a fork belongs to the parent: the child connects anew.
        if self._conn is None or self._pid != os.getpid():
            try:
                self._conn, self._pid = Client(self.address, authkey=self.authkey), os.getpid()
            except OSError as exc:
                raise RuntimeError(f"perception server at {self.address!r} is not reachable ({exc})") from None
        try:
            self._conn.send(msg)
            reply = self._conn.recv()
        except (EOFError, OSError) as exc:
            self._conn = None
            raise RuntimeError(f"perception server at {self.address!r} closed the connection ({exc!r})") from None
        except BaseException:  # interrupted between request and reply: a late reply must not be
            self._conn = None  # read as the answer to the next request, so drop the connection
            raise
        if reply[0] == "error":
            raise reply[1] from RemoteTraceback(reply[2])
        return reply

    def adapt(self, support: Sequence[SupportFrame], key: str | None = None) -> None:
        if not support:
            raise ValueError("adaptation needs at least one support frame")
        frames = tuple(np.stack([getattr(s, a) for s in support]) for a in ("rgb", "scan", "mask"))
        server_key = support_key(key, support)
        self._call("adapt", server_key, *frames)
        self._supports[key] = (server_key, frames)
        self._supports.move_to_end(key)
        while len(self._supports) > self.max_kept:
            self._supports.popitem(last=False)
        self._current = key

    def select(self, key: str) -> None:
        if key not in self._supports:
            kept = ", ".join(sorted(map(str, self._supports))) or "none"
            raise KeyError(f"no adaptation for {key!r}; adapted: {kept}")
        self._supports.move_to_end(key)
        self._current = key

    def predict(self, rgb, scan, truth=None):
        return self.predict_batch(rgb[None], scan[None], None if truth is None else truth[None])[0]

    def predict_batch(self, rgb, scan, truth=None):
        server_key = None
        if self.needs_support:
            if self._current not in self._supports:
                raise RuntimeError("served perception must adapt() to support frames before predicting")
            server_key, frames = self._supports[self._current]
        msg = ("predict", server_key, np.asarray(rgb), np.asarray(scan), None if truth is None else np.asarray(truth))
        reply = self._call(*msg)
        if reply[0] == "missing":  # the server dropped this adaptation: make it again, identically
            self._call("adapt", server_key, *frames)
            reply = self._call(*msg)
            if reply[0] == "missing":
                raise RuntimeError(f"perception server dropped adaptation {server_key!r} twice in a row")
        return reply[1]
