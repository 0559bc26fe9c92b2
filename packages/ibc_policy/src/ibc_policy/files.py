"""Folders and JSON files of policies and runs: replaced crash-safely, read with their name.

:func:`replace_folder` puts a finished folder in place of another with two renames; a crash
between them leaves no folder at the path but the previous one under an ``.old`` name, which
:func:`saved_folder` reads and :func:`recover_folder` puts back, so a reader or a resumed run
always finds the old folder or the new one.
"""

from __future__ import annotations

import glob
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def write_json(path: str | Path, data: Any) -> None:
    """The package's one JSON writer: a reader (or a crash) sees the old file or the new one.
    The text is made first (a value that is not JSON fails before any file is touched), written
    to a temporary of this process, fsynced and renamed over ``path``, the folder fsynced so
    the rename is durable; a failure removes the temporary."""
    path = Path(path)
    text = json.dumps(data, indent=1)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_folder(path.parent)


def _fsync_folder(folder: Path) -> None:
    if hasattr(os, "O_DIRECTORY"):  # POSIX
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_json(path: str | Path) -> Any:
    """The JSON in ``path``; a ValueError naming the file when it is not JSON."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path} is not valid JSON ({err}); restore or remove it") from None


def read_json_object(path: str | Path) -> dict[str, Any]:
    """:func:`read_json` of a file that must hold an object (``{...}``)."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a JSON {type(data).__name__}, not an object")
    return data


def _siblings(path: Path, suffix: str) -> list[Path]:
    """``.NAME.*<suffix>`` beside ``path`` (any process's), the newest last."""
    found = path.parent.glob(f".{glob.escape(path.name)}.*{suffix}")
    return sorted((p for p in found if p.is_dir()), key=lambda p: p.stat().st_mtime)


def replace_folder(tmp: Path, path: Path) -> None:
    """Make the finished folder ``tmp`` durable and put it at ``path`` in place of what was
    there (a crash leaves the old folder or the new one, never a mix; see the module)."""
    for p in tmp.iterdir():
        with open(p, "rb") as f:
            os.fsync(f.fileno())
    old = path.with_name(f".{path.name}.{os.getpid()}.old")
    if path.exists():
        os.rename(path, old)
    os.rename(tmp, path)
    _fsync_folder(path.parent)
    for stale in [old, *_siblings(path, ".old")]:  # incl. those of an earlier crash
        shutil.rmtree(stale, ignore_errors=True)


def saved_folder(path: str | Path) -> Path | None:
    """``path`` when it is a folder, else the previous folder a crash inside
    :func:`replace_folder` left beside it, else None."""
    path = Path(path)
    if path.is_dir():
        return path
    old = _siblings(path, ".old")
    return old[-1] if old else None


def recover_folder(path: str | Path) -> bool:
    """Put back the folder a crash inside :func:`replace_folder` left under its ``.old``
    name when ``path`` is missing, and drop the temporaries of unfinished replaces; True when
    a folder was put back. Only for a writer that owns the folder (a run's lock holder)."""
    path = Path(path)
    found = saved_folder(path)
    recovered = found is not None and found != path
    if recovered:
        logger.warning("%s was missing (a crash while it was replaced): recovering the "
                       "previous one from %s", path, found.name)
        os.rename(found, path)
    for stale in _siblings(path, ".tmp"):
        shutil.rmtree(stale, ignore_errors=True)
    return recovered
