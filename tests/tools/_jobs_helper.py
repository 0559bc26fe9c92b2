"""Item functions for the local executor's test: importable by name in its spawned workers."""

import os
import time
from pathlib import Path

import torch


def meet(folder: Path, others: int) -> dict:
    """Mark this item started, then wait (at most 60 s) until ``others`` more have: returns
    at once only when the items run side by side."""
    started = folder.parent / "started"
    started.mkdir(exist_ok=True)
    (started / folder.name).touch()
    deadline = time.monotonic() + 60
    while len(list(started.iterdir())) < others + 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    return {"pid": os.getpid(), "threads": torch.get_num_threads(),
            "met": len(list(started.iterdir())) > others}


def process(folder: Path) -> dict:
    return {"pid": os.getpid()}


def fail(folder: Path) -> dict:
    raise ValueError(f"item in {folder.name} failed")
