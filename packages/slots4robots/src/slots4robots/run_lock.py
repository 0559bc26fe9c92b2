"""One process at a time in a run folder: the lock every writing tool holds on its ``--out``.

The lock is an ``flock`` on ``FOLDER/.lock``, so the kernel drops it when its holder dies
(SIGKILL included); the file keeps the holder's pid and tool, which a second run names in its
refusal and which a run that takes over a dead holder's lock reports.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path

logger = logging.getLogger(__name__)

LOCK_FILE = ".lock"


class FolderInUseError(ValueError):
    """Another live process holds the run folder's lock."""


def _holder(text: str) -> dict:
    try:
        holder = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return holder if isinstance(holder, dict) else {}


@contextlib.contextmanager
def run_lock(folder: str | Path, tool: str) -> Iterator[None]:
    """Hold ``folder``'s lock (creating the folder) for the body; refuse if another holds it.

    Raises:
        FolderInUseError: a live process (named in the message) holds the lock.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(os.pread(fd, 4096, 0).decode(errors="replace"))
            who = f"{holder.get('tool', 'a process')} (pid {holder.get('pid', '?')})"
            raise FolderInUseError(f"{folder} is in use by {who}; wait for it to end or use "
                                   f"another folder") from None
        previous = _holder(os.pread(fd, 4096, 0).decode(errors="replace"))
        if previous.get("pid") not in (None, os.getpid()):
            logger.warning("%s: taking over the lock of %s (pid %s), which is no longer "
                           "running", folder, previous.get("tool", "a process"),
                           previous["pid"])
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "tool": tool}).encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)  # a clean end leaves no holder to report
    finally:
        os.close(fd)  # releases the flock
