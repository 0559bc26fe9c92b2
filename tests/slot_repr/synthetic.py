"""Synthetic frames for the slot_repr tests (a module of its own: every test folder has a
conftest, so `from conftest import` depends on which one pytest loaded first)."""

import numpy as np


def squares(n: int, size=(16, 32), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Frames of one or two coloured squares on grey, and their id maps."""
    rng = np.random.default_rng(seed)
    h, w = size
    frames = np.full((n, h, w, 3), 60, np.uint8)
    ids = np.zeros((n, h, w), np.int64)
    colours = np.array([[230, 60, 60], [60, 60, 230], [60, 230, 60]], np.uint8)
    for i in range(n):
        for k in range(1 + i % 2):
            y, x = rng.integers(0, h - 5), rng.integers(0, w - 5)
            frames[i, y:y + 5, x:x + 5] = colours[(i + k) % 3]
            ids[i, y:y + 5, x:x + 5] = k + 1
    return frames, ids
