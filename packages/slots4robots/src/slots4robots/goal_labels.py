"""Which of each step's tokens are the goal block: the labels of ``TrainConfig.goal_pick_weight``.

``gt`` reads the GT segmentation, so a policy trained with it is a privileged row (its name
must say so): a token is the goal block's when the GT id under its centroid is the goal
block's, or, where the centroid falls on the background (a thin or hollow segment), when
the goal block's id is the most common other id of the 3 x 3 pixels around it.

``file`` reads labels another program made (a ``.npy`` of bool ``[steps, tokens]``): the
run records the file's sha256, and what made it decides whether the row is privileged.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Literal

import numpy as np

from push_env.data import DemoDataset
from slots4robots.frames import dataset_frames

GoalLabels = Literal["none", "gt", "file"]
BATCH = 4096


def token_ids(tokens: np.ndarray, segmentation: np.ndarray) -> np.ndarray:
    """``[N, S]`` the GT id of each token of ``tokens [N, S, F]`` (centroid y, x in [0, 1] at
    ``-4:-2``, valid last) on its step's ``segmentation [N, H, W]``, by the rule above; -1
    for padding."""
    n, s = tokens.shape[:2]
    h, w = segmentation.shape[1:]
    yx = np.rint(tokens[..., -4:-2].astype(np.float32) * [h, w] - 0.5).astype(np.int64)
    y, x = np.clip(yx[..., 0], 0, h - 1), np.clip(yx[..., 1], 0, w - 1)
    frame = np.arange(n)[:, None]
    ids = segmentation[frame, y, x].astype(np.int64)
    counts = np.zeros((n, s, int(segmentation.max()) + 1), np.int16)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            around = segmentation[frame, np.clip(y + dy, 0, h - 1), np.clip(x + dx, 0, w - 1)]
            np.add.at(counts, (frame, np.arange(s)[None], around), 1)
    counts[..., 0] = 0  # the background never wins the vote
    voted = np.where(counts.max(-1) > 0, counts.argmax(-1), 0)
    ids = np.where(ids == 0, voted, ids)
    return np.where(tokens[..., -1] > 0.5, ids, -1)


def gt_goal_tokens(ds: DemoDataset, tokens: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``[N, S]`` bool: which tokens of each step of ``ds`` (``tokens [N, S, F]``, the goal
    block ``target [N]``, an index into ``ds.block_names``) are the goal block's, by its GT
    segmentation (read a batch at a time)."""
    segmentation = dataset_frames(ds, ids=True, steps=True)
    ids = ds.segmentation_ids
    goal_id = np.array([ids[name] for name in ds.block_names])[np.asarray(target)]
    out = np.zeros(tokens.shape[:2], bool)
    for start in range(0, len(tokens), BATCH):
        rows = slice(start, start + BATCH)
        out[rows] = token_ids(np.asarray(tokens[rows]), np.asarray(segmentation[rows])) == \
            goal_id[rows, None]
    return out


def read_goal_labels(path: Path, shape: tuple[int, int]) -> tuple[np.ndarray, str]:
    """The bool labels ``shape`` ``[steps, tokens]`` of the ``.npy`` at ``path`` and its
    sha256; a clear error for another file."""
    raw = Path(path).read_bytes()
    try:
        labels = np.load(io.BytesIO(raw), allow_pickle=False)
    except (ValueError, OSError) as e:
        raise ValueError(f"--goal-pick-file {path} is not a .npy array: {e}") from e
    if labels.dtype != np.bool_ or labels.shape != tuple(shape):
        raise ValueError(f"--goal-pick-file {path} must hold bool {list(shape)} (steps, "
                         f"tokens of the training data), got {labels.dtype} "
                         f"{list(labels.shape)}")
    return labels, hashlib.sha256(raw).hexdigest()
