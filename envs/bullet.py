"""PyBullet, imported once and quietly.

PyBullet's C module prints ``pybullet build time: ...`` (to stderr in the 3.2 wheels) when it
loads, so every ``ncl-nav`` command, ``--help`` included, would open with it. Both standard streams
are pointed at the null device at the file-descriptor level while the module loads (C's buffers are
flushed inside the redirect, so nothing of it comes out later); an import error is still raised.
Every module of the packages takes ``pybullet`` from here.
"""

from __future__ import annotations

import ctypes
import os
import sys


def _import_quietly():
    saved: dict[int, int] = {}
    try:
        libc = ctypes.CDLL(None)
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
        libc.fflush(None)
        for fd in (1, 2):
            saved[fd] = os.dup(fd)
    except (OSError, AttributeError, ValueError, TypeError):  # no C library handle (Windows) or no fds
        for copy in saved.values():
            os.close(copy)
        import pybullet

        return pybullet
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(devnull, fd)
        import pybullet

        libc.fflush(None)
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
    return pybullet


p = _import_quietly()

__all__ = ["p"]
