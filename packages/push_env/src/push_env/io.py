"""Files that must never be seen half written: JSON replaced atomically and made durable.

PyBullet-free, so the collector, the dataset reader and any tool can use it. (slot_repr has
its own, ``slot_repr.checkpoint.write_json``: each package installs without the other.)
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any


def write_json_atomic(path: str | Path, data: Any, indent: int | None = None) -> None:
    """Write ``data`` as JSON to ``path`` so a reader sees the old file or the new, never a
    part: a private temporary beside it is written, fsynced and renamed over ``path``, then
    the folder is fsynced so the rename survives a power cut. A value that is not JSON fails
    before anything is written; a failure while writing leaves no temporary behind."""
    path = Path(path)
    text = json.dumps(data, indent=indent)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if hasattr(os, "O_DIRECTORY"):  # POSIX: make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
