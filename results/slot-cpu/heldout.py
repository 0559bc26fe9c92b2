"""Held-out frames for the results/slot-cpu scripts: evenly strided frames of the test split
tools/train_repr.py holds out, with their GT ids, at a model's image size."""

from __future__ import annotations

import numpy as np

from push_env.data import open_demos
from slot_repr.encoding import resize_frames


def heldout_frames(data: str, size: tuple[int, int], count: int
                   ) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """``count`` frames ``[N, H, W, 3]``, their ids ``[N, H, W]`` and the id layout."""
    test = open_demos(data).split(test_fraction=0.1).test
    frames = test.frames()  # one scan of the split
    step = max(1, len(frames) // count)
    ids = test.segmentations()[::step][:count]
    return (resize_frames(frames[::step][:count], size),
            resize_frames(ids, size, nearest=True), test.segmentation_ids)


def scored_objects(layout: dict[str, int]) -> tuple[list[str], list[int], np.ndarray]:
    """Every GT object's name and id (not the background), and the ids FG-ARI scores: the
    blocks, rod and effector (not the arm)."""
    names = [name for name in layout if name != "background"]
    return names, [layout[n] for n in names], np.array([layout[n] for n in names if n != "arm"])
