"""A dataset's frames as training reads them, in memory that does not grow with the dataset.

The frames (or GT segmentation ids) of a demonstration dataset are streamed once, episode by
episode, into a frame file (:mod:`slot_repr.frame_file`) under ``DATA/frame_cache``, resized
to the size a model reads, then read a batch at a time. A file is named by what it holds
(env, frame size, the episodes' seeds, the size it was resized to, frames or steps), so every
run on the same episodes shares it; a prefix of a dataset (its first episodes) reads the
whole dataset's file when there is one (and writes its own otherwise: a run on 50 episodes
of a large dataset does not pay for all of them).

``steps``: one row per step that has an action (a policy's observations, each episode's
final frame left out) instead of every frame (representation training's).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from push_env.data import DemoDataset, open_demos
from slot_repr.encoding import resize_frames
from slot_repr.frame_file import FrameFile, write_frame_file

FRAME_CACHE = "frame_cache"
"""The folder of a dataset's frame files, inside the dataset's folder by default."""


def dataset_frames(ds: DemoDataset, cache: Path | None = None,
                   size: tuple[int, int] | None = None, ids: bool = False,
                   steps: bool = False) -> FrameFile:
    """``ds``'s frames (``ids``: its GT segmentation ids) at ``size`` (default the dataset's),
    every frame or (``steps``) every step's, from their frame file in ``cache`` (default
    ``DATA/frame_cache``), written on the first call."""
    if ids and not ds.has_segmentation:
        raise ValueError(f"{ds.path} has no GT segmentation (collect it with --segmentation)")
    h, w = tuple(size or ds.image_size)
    kind = ("ids" if ids else "rgb") + ("-steps" if steps else "")
    folder = Path(cache or ds.path / FRAME_CACHE)
    rows = ds.num_steps if steps else ds.num_frames
    if np.array_equal(ds.episode_indices, np.arange(ds.num_episodes)):  # a prefix
        whole = folder / _name(open_demos(ds.path), kind, h, w)
        if whole.exists():
            return FrameFile(whole, rows=rows)
    path = folder / _name(ds, kind, h, w)
    if not path.exists():
        print(f"writing {path} (the {'steps' if steps else 'frames'} of {ds.num_episodes} "
              f"episodes at {h}x{w})", flush=True)

    def parts():
        for episode in ds.episodes():
            frames = episode.segmentation if ids else episode.rgb
            yield resize_frames(frames[:episode.num_steps] if steps else frames, (h, w),
                                nearest=ids)

    return write_frame_file(path, parts(), rows, (h, w) if ids else (h, w, 3))


def _name(ds: DemoDataset, kind: str, h: int, w: int) -> str:
    seeds = hashlib.sha256(ds.episode_seeds.astype("<i8").tobytes()).hexdigest()
    source = hashlib.sha256(f"{ds.env_id} {list(ds.image_size)} {seeds}".encode())
    return f"{kind}-{source.hexdigest()[:16]}-{h}x{w}.npy"
