"""The rule of every results folder the evaluation tools write (``eval_policy.py``'s and
``eval_localization.py``'s ``--out``): results of other settings are refused unless
``--overwrite``; with it they stay until the first new result is saved, and then they go, so
a run that dies before it has one leaves the folder as it was."""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from pathlib import Path


class Superseded:
    """Paths of old results that the first new result replaces (files or folders)."""

    def __init__(self, paths: Iterable[Path] = ()):
        self.paths = [Path(p) for p in paths]

    def __bool__(self) -> bool:
        return bool(self.paths)

    def add(self, paths: Iterable[Path]) -> None:
        self.paths += [Path(p) for p in paths]

    def remove(self, keep: Iterable[Path] = ()) -> None:
        """A new result is saved (``keep``: its own paths, when they are old ones'): the old
        results go; later calls remove nothing."""
        kept = {Path(p) for p in keep}
        for path in self.paths:
            if path in kept:
                continue
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
        self.paths = []
