"""Oracle demonstration datasets: reading them, with numpy and Minari only.

A dataset folder (written by ``tools/collect_demos.py``) holds a Minari dataset in ``data/``
(arrow backend: frames JPEG-encoded, or raw with ``--lossless`` or under 32x32 pixels) and
``collection.json``, the collector's resumable state. Minari reads it without this project::

    minari.MinariDataset("DIR/data")

This module adds what the experiments need: subsets by episode count or fraction, the
project's one train / val / test split (:meth:`DemoDataset.split`), transitions
with a frame history, all frames at once, the ground truth arrays and GT segmentation. It
reads Minari's arrow layout with pyarrow directly and decodes JPEG frames on a thread pool
(about twice Minari's own single-threaded decoding on 2 cores; tests check that both read
the same arrays). It imports neither PyBullet, torch nor Minari itself, so training machines
without the simulator need only numpy, pyarrow and Pillow.

Per step (``T + 1`` rows for an episode of ``T`` actions; the last has no action):
observations ``rgb``, ``target``, ``effector_translation``, ``effector_target_translation``;
infos ``block_translations [n, 2]``, ``block_yaws [n]``, ``effector_translation``,
``rod_translation`` and, when collected, ``segmentation_png`` (PNG bytes
of the ``[H, W]`` uint8 id map).
"""

from __future__ import annotations

import copy
import io
import json
import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from push_env.segmentation import segmentation_ids, segmentation_names

DATA_DIR = "data"
STATE_FILE = "collection.json"
METADATA_KEY = "push_env"  # our block in Minari's dataset metadata
# Per-step ground truth, float32. (No per-step scalars: Minari 0.5.4 cannot read back an info
# array without trailing dimensions; the distance to the goal follows from these.)
GT_KEYS = ("block_translations", "block_yaws", "effector_translation", "rod_translation")
SEGMENTATION_KEY = "segmentation_png"
# What to do about a damaged episode: the collector checks every episode when it resumes.
_REPAIR_HINT = "rerun the command that collected the dataset to repair it"


class DatasetError(ValueError):
    """A dataset folder that is missing, corrupt, truncated or not ours."""


def _import_pyarrow():
    try:
        import pyarrow
        import pyarrow.dataset
    except ImportError as e:
        raise ImportError(
            "demonstration datasets need pyarrow and Pillow: pip install 'push-env[data]'") from e
    return pyarrow


def _import_minari():
    """Minari, for writing datasets (reading needs only pyarrow)."""
    try:
        import minari
    except ImportError as e:
        raise ImportError(
            "collecting demonstration datasets needs Minari's arrow backend: "
            "pip install 'push-env[data]'") from e
    _import_pyarrow()
    return minari


_POOL: ThreadPoolExecutor | None = None


def _decode_images(blobs: list[bytes], out: np.ndarray | None = None) -> np.ndarray:
    """JPEG/PNG bytes to one stacked array, decoded in parallel (Pillow releases the GIL).

    With ``out`` the frames are decoded straight into it (no second copy).
    """
    from PIL import Image

    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=os.cpu_count() or 1,
                                   thread_name_prefix="push_env-decode")
    if out is None:
        return np.stack(list(_POOL.map(lambda b: np.asarray(Image.open(io.BytesIO(b))), blobs)))

    def decode_into(i: int) -> None:
        out[i] = np.asarray(Image.open(io.BytesIO(blobs[i])))

    list(_POOL.map(decode_into, range(len(blobs))))
    return out


def _episode_table(folder: Path):
    """The pyarrow table of one episode folder of Minari's arrow layout (``T + 1`` rows)."""
    pa = _import_pyarrow()
    return pa.dataset.dataset(folder, format="arrow",
                              ignore_prefixes=["_", ".", "metadata.json"]).to_table()


def _fixed(array, shape: tuple[int, ...]) -> np.ndarray:
    """A pyarrow FixedSizeListArray of N rows to an ``[N, *shape]`` numpy array."""
    return array.flatten().to_numpy(zero_copy_only=False).reshape(len(array), *shape)


@dataclass(frozen=True)
class Episode:
    """One demonstration; arrays over its ``T + 1`` observations unless noted."""

    index: int
    seed: int
    success: bool
    rgb: np.ndarray
    """``[T + 1, H, W, 3]`` uint8."""
    target: int
    effector_translation: np.ndarray
    effector_target_translation: np.ndarray
    actions: np.ndarray
    """``[T, 2]`` float32."""
    rewards: np.ndarray
    """``[T]``."""
    ground_truth: dict[str, np.ndarray]
    segmentation: np.ndarray | None
    """``[T + 1, H, W]`` uint8, or None when not collected."""

    @property
    def num_steps(self) -> int:
        return len(self.actions)


def _ranges(indices: np.ndarray) -> list[list[int]]:
    """Sorted-run compression of episode indices: ``[[start, stop), ...]``."""
    out: list[list[int]] = []
    for i in (int(i) for i in indices):
        if out and out[-1][1] == i:
            out[-1][1] = i + 1
        else:
            out.append([i, i + 1])
    return out


@dataclass(frozen=True)
class DatasetSplit:
    """The train / val / test views :meth:`DemoDataset.split` made, and its fractions."""

    val_fraction: float
    test_fraction: float
    train: DemoDataset
    val: DemoDataset
    test: DemoDataset

    def parts(self) -> dict[str, DemoDataset]:
        return {"train": self.train, "val": self.val, "test": self.test}

    def record(self) -> dict[str, Any]:
        """What a run writes down about the split it used: the rule, its fractions and each
        part's episode count and dataset episode indices (as ``[start, stop)`` ranges)."""
        return {"rule": "DemoDataset.split: by episode position, the last test_fraction "
                        "test, the val_fraction before them val, the rest train",
                "val_fraction": self.val_fraction, "test_fraction": self.test_fraction,
                "episodes": {k: {"count": v.num_episodes, "ranges": _ranges(v.episode_indices)}
                             for k, v in self.parts().items()}}


class DemoDataset:
    """A read-only view of a demonstration dataset, or of a subset of its episodes.

    Args:
        path: the dataset folder (holding ``data/``), or its ``data/`` folder itself.
        episode_indices: the episodes in this view, in order (default: all).

    Raises:
        DatasetError: the folder is missing, is not a Minari dataset of push_env, or one of its
            files is corrupt; the message names the file.
    """

    def __init__(self, path: str | Path, episode_indices: np.ndarray | None = None):
        path = Path(path)
        data_path = path if (path / "metadata.json").exists() else path / DATA_DIR
        self.path = data_path.parent
        _import_pyarrow()
        metadata_file = data_path / "metadata.json"
        if not metadata_file.exists():
            raise DatasetError(f"{path} is not a dataset: {metadata_file} does not exist")
        try:
            metadata = json.loads(metadata_file.read_text())
        except (ValueError, OSError) as e:
            raise DatasetError(f"{metadata_file} is corrupt or truncated: {e}") from e
        meta = metadata.get(METADATA_KEY)
        if not isinstance(meta, dict) or metadata.get("data_format") != "arrow":
            raise DatasetError(
                f"{metadata_file} is not a push_env dataset in Minari's arrow format")
        self.info: dict[str, Any] = meta
        total = int(metadata["total_episodes"])
        self._indices = np.arange(total) if episode_indices is None else np.asarray(
            episode_indices, dtype=np.int64)
        if len(self._indices) and (self._indices.min() < 0 or self._indices.max() >= total):
            raise ValueError(f"episode indices must be in [0, {total}), got {self._indices}")
        self._episode_meta = [self._read_episode_metadata(int(i)) for i in self._indices]

    # ----------------------------------------------------------------------------- facts
    @property
    def data_path(self) -> Path:
        return self.path / DATA_DIR

    @property
    def env_id(self) -> str:
        return self.info["env_id"]

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return dict(self.info["env_kwargs"])

    @property
    def block_names(self) -> tuple[str, ...]:
        return tuple(self.info["block_names"])

    @property
    def image_size(self) -> tuple[int, int]:
        h, w = self.info["env_kwargs"]["image_size"]
        return int(h), int(w)

    @property
    def has_segmentation(self) -> bool:
        return bool(self.info["env_kwargs"].get("segmentation", False))

    @property
    def segmentation_ids(self) -> dict[str, int]:
        """``{object name: id}`` of the GT segmentation maps (background, blocks, rod,
        effector, arm), as the collector stored them; a dataset collected before they were
        stored gets the env's layout for its block names."""
        names = self.info.get("segmentation_names") or segmentation_names(self.block_names)
        return segmentation_ids(names)

    @property
    def episode_indices(self) -> np.ndarray:
        return self._indices.copy()

    @property
    def num_episodes(self) -> int:
        return len(self._indices)

    def __len__(self) -> int:
        return self.num_episodes

    @property
    def num_steps(self) -> int:
        """Actions (transitions) over the selected episodes."""
        return int(sum(m["total_steps"] for m in self._episode_meta))

    @property
    def num_frames(self) -> int:
        """Observations over the selected episodes: steps + 1 per episode."""
        return self.num_steps + self.num_episodes

    @property
    def episode_seeds(self) -> np.ndarray:
        return np.array([m["seed"] for m in self._episode_meta], dtype=np.int64)

    @property
    def success(self) -> np.ndarray:
        return np.array([m["success"] for m in self._episode_meta], dtype=bool)

    # ----------------------------------------------------------------------------- subsets
    def select(self, first: int | None = None, fraction: float | None = None) -> DemoDataset:
        """The first ``first`` episodes, or the first ``round(fraction * n)``: deterministic.

        The paper's data regimes are prefixes (1000 / 2000 / 3000 / 10000 episodes, or
        fractions 0.0625 to 1.0 of a training set), so smaller regimes nest in larger ones.
        """
        if (first is None) == (fraction is None):
            raise ValueError("select() takes exactly one of first= or fraction=")
        if fraction is not None:
            if not 0.0 < fraction <= 1.0:
                raise ValueError(f"fraction must be in (0, 1], got {fraction}")
            first = max(1, round(fraction * self.num_episodes))
        if not 0 < first <= self.num_episodes:
            raise ValueError(
                f"first must be in [1, {self.num_episodes}] for this dataset, got {first}")
        return self.subset(np.arange(first))

    def split(self, val_fraction: float = 0.0, test_fraction: float = 0.1) -> DatasetSplit:
        """The project's one held-out rule, by episode position: the last
        ``round(test_fraction * n)`` episodes (at least one) are ``test``, the
        ``round(val_fraction * n)`` before them (at least one, none for a fraction of 0)
        ``val``, the rest ``train``. It depends on the episode count alone, so it stays the
        same as long as the dataset does; training holds out ``split(test_fraction=h).test``,
        which are the probes' test episodes when they use the same fraction.
        """
        for name, f in (("val_fraction", val_fraction), ("test_fraction", test_fraction)):
            if not 0.0 <= f < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {f}")
        if test_fraction == 0.0:
            raise ValueError("test_fraction must be > 0: the rule always holds episodes out")
        n = self.num_episodes
        n_test = max(1, round(test_fraction * n))
        n_val = max(1, round(val_fraction * n)) if val_fraction > 0 else 0
        if n_test + n_val >= n:
            raise ValueError(
                f"{n} episodes are too few to hold out {test_fraction:.0%} for test"
                + (f" and {val_fraction:.0%} for validation" if val_fraction else "")
                + " and keep the rest for training")
        n_train = n - n_val - n_test
        return DatasetSplit(val_fraction, test_fraction, self.subset(np.arange(n_train)),
                            self.subset(np.arange(n_train, n_train + n_val)),
                            self.subset(np.arange(n_train + n_val, n)))

    def subset(self, positions) -> DemoDataset:
        """The episodes at ``positions`` of this view, in that order (no files re-read)."""
        positions = np.asarray(positions, dtype=np.int64)
        if len(positions) and (positions.min() < 0 or positions.max() >= self.num_episodes):
            raise IndexError(f"positions must be in [0, {self.num_episodes}), got {positions}")
        view = copy.copy(self)
        view._indices = self._indices[positions]
        view._episode_meta = [self._episode_meta[p] for p in positions]
        return view

    # ----------------------------------------------------------------------------- reading
    def episode(self, i: int) -> Episode:
        """The ``i``-th episode of this view."""
        if not 0 <= i < self.num_episodes:
            raise IndexError(f"episode {i} out of range for {self.num_episodes} episodes")
        return next(self._iterate([i]))

    def episodes(self) -> Iterator[Episode]:
        return self._iterate(range(self.num_episodes))

    def transitions(self, history: int = 1) -> Iterator[dict[str, Any]]:
        """Every (observation, action) pair, with the ``history`` latest frames.

        Yields dicts with ``rgb [history, H, W, 3]`` (oldest first; at an episode's start the
        first frame is repeated), ``target``, ``effector_translation``,
        ``effector_target_translation`` and ``action``.
        """
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        for ep in self.episodes():
            for t in range(ep.num_steps):
                frames = [max(0, t - k) for k in range(history - 1, -1, -1)]
                yield {
                    "rgb": ep.rgb[frames],
                    "target": ep.target,
                    "effector_translation": ep.effector_translation[t],
                    "effector_target_translation": ep.effector_target_translation[t],
                    "action": ep.actions[t],
                }

    def frames(self) -> np.ndarray:
        """All observation frames of the selected episodes, ``[num_frames, H, W, 3]`` uint8."""
        out = np.empty((self.num_frames, *self.image_size, 3), dtype=np.uint8)
        start = 0
        for k, meta in enumerate(self._episode_meta):
            rows = meta["total_steps"] + 1
            self._read_episode(k, rgb_out=out[start:start + rows], with_segmentation=False)
            start += rows
        return out

    def frame_index(self) -> tuple[np.ndarray, np.ndarray]:
        """Which episode (dataset index) and step each frame of :meth:`frames` comes from,
        two ``[num_frames]`` int64 arrays; read from the metadata alone."""
        lengths = [meta["total_steps"] + 1 for meta in self._episode_meta]
        episode = np.repeat(self._indices, lengths)
        step = np.concatenate([np.arange(n) for n in lengths]) if lengths else np.zeros(0, int)
        return episode, step.astype(np.int64)

    def ground_truth(self) -> dict[str, np.ndarray]:
        """GT arrays over all frames (``[num_frames, ...]``), with ``episode``, ``step`` and
        ``target``; decodes no image.

        ``block_translations [N, n, 2]`` and ``effector_translation [N, 2]`` are what the
        localization probe regresses.
        """
        parts: dict[str, list[np.ndarray]] = {k: [] for k in (*GT_KEYS, "target")}
        for k in range(self.num_episodes):
            ep = self._read_episode(k, with_rgb=False, with_segmentation=False)
            for key in GT_KEYS:
                parts[key].append(ep.ground_truth[key])
            parts["target"].append(np.full(ep.num_steps + 1, ep.target))
        out = {k: np.concatenate(v) for k, v in parts.items()}
        out["episode"], out["step"] = self.frame_index()
        return out

    def segmentations(self) -> np.ndarray:
        """All GT segmentation maps, ``[num_frames, H, W]`` uint8; decodes no RGB frame."""
        if not self.has_segmentation:
            raise DatasetError(f"{self.path} was collected without GT segmentation")
        return np.concatenate([self._read_episode(k, with_rgb=False).segmentation
                               for k in range(self.num_episodes)])

    # ----------------------------------------------------------------------------- internals
    def _read_episode_metadata(self, index: int) -> dict[str, Any]:
        path = self.data_path / str(index) / "metadata.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path} is missing or corrupt ({e}): {_REPAIR_HINT}") from e

    def _iterate(self, positions) -> Iterator[Episode]:
        for k in positions:
            yield self._read_episode(k)

    def _read_episode(self, k: int, rgb_out: np.ndarray | None = None,
                      with_segmentation: bool = True, with_rgb: bool = True) -> Episode:
        """Episode ``k`` of this view; ``with_rgb=False`` leaves ``rgb`` empty (``[0, H, W,
        3]``) and ``with_segmentation=False`` ``segmentation`` None, so nothing is decoded
        that the caller does not read."""
        pa = _import_pyarrow()
        index = int(self._indices[k])
        folder = self.data_path / str(index)
        try:
            table = _episode_table(folder)
            obs = table.column("observations").combine_chunks()
            infos = table.column("infos").combine_chunks()
            rows = len(table)
            h, w = self.image_size
            rgb = obs.field("rgb")
            if not with_rgb:
                rgb = np.empty((0, h, w, 3), np.uint8)
            # Minari JPEG-encodes only frames of 32x32 and up, whatever the metadata says.
            elif pa.types.is_binary(rgb.type):
                rgb = _decode_images(rgb.to_pylist(), rgb_out)
            else:
                rgb = _fixed(rgb, (h, w, 3))
                if rgb_out is not None:
                    rgb_out[...] = rgb
            ground_truth = {}
            for field in infos.type:
                if field.name in GT_KEYS:
                    shape = tuple(int(d) for d in field.metadata[b"shape"].split(b","))
                    ground_truth[field.name] = _fixed(infos.field(field.name), shape)
            segmentation = None
            if with_segmentation and infos.type.get_field_index(SEGMENTATION_KEY) >= 0:
                segmentation = _decode_images(infos.field(SEGMENTATION_KEY).to_pylist())
            episode = Episode(
                index=index,
                seed=int(self._episode_meta[k]["seed"]),
                success=bool(self._episode_meta[k]["success"]),
                rgb=rgb,
                target=int(obs.field("target")[0].as_py()),
                effector_translation=_fixed(obs.field("effector_translation"), (2,)),
                effector_target_translation=_fixed(obs.field("effector_target_translation"),
                                                   (2,)),
                actions=_fixed(table.column("actions").combine_chunks(), (2,))[:rows - 1],
                rewards=table.column("rewards").to_numpy()[:rows - 1],
                ground_truth=ground_truth,
                segmentation=segmentation,
            )
        except (OSError, ValueError, KeyError, pa.ArrowException) as e:
            raise DatasetError(
                f"{folder}: the episode's data file is corrupt or truncated ({e}): "
                f"{_REPAIR_HINT}") from e
        if set(ground_truth) != set(GT_KEYS):
            raise DatasetError(f"{folder}: ground truth {sorted(ground_truth)} lacks "
                               f"{sorted(set(GT_KEYS) - set(ground_truth))}")
        return episode


def open_demos(path: str | Path) -> DemoDataset:
    """Open a demonstration dataset folder; see :class:`DemoDataset`."""
    return DemoDataset(path)
