"""Silence PyBullet's banner: its C library prints ``pybullet build time: ...`` at import and
``argv[0]=`` at each connection straight to the process's stdout and stderr file descriptors,
past ``sys.stdout``, so every env, worker and tool log would start with it."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

_FDS = (1, 2)


def _flush_c_stdio() -> None:
    # With stdout a pipe, C stdio holds the banner in its buffer; flushed after the fds are
    # restored, it would still reach the output.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def quiet_fds() -> Iterator[None]:
    """Point fds 1 and 2 at /dev/null for the body (the C library's output included)."""
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()  # what Python printed before goes out, not to /dev/null
    saved = {fd: os.dup(fd) for fd in _FDS if _is_open(fd)}
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(null, fd)
        yield
    finally:
        _flush_c_stdio()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)


def _is_open(fd: int) -> bool:
    try:
        os.fstat(fd)
    except OSError:  # a daemon may run with its stdout closed
        return False
    return True
