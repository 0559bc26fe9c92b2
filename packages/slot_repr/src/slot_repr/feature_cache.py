"""A disk cache of a frozen encoder's features of a whole dataset, computed once.

Layout: ``<cache_dir>/<key>.npy`` (float16 ``[N, C, h, w]``, what
:class:`~slot_repr.wrappers.FrozenFeatures` with ``dtype=float16`` computes) and
``<cache_dir>/<key>.json`` beside it (shape, dtype, sha256 of the ``.npy`` file, the encoding
settings, the encoder's path and digest, the frames' source). The key is a hash of

- the encoder checkpoint's bytes (:func:`encoder_digest`: ``model.safetensors`` and the model
  name and config of ``config.json``), so retraining or replacing a checkpoint gives a new key,
- the encoding settings (:meth:`FrozenFeatures.settings`: output, frame size, feature size,
  ``concat_rgb``, dtype),
- the caller's ``source``, what identifies the frames (e.g. a dataset's env, episode count,
  steps and seeds), so one cache folder can serve several datasets.

An entry is written to ``.<key>.npy.partial`` and renamed into place, the ``.npy`` before
its ``.json``, so a reader sees a whole entry or none; processes that ask for one missing
entry at once encode it once (the others wait on ``.<key>.lock`` and read it). The writer
records after each chunk how far the partial file is (``.<key>.npy.progress.json``), so an
encoding killed or interrupted part-way (an hour for a large dataset) is resumed from its
last whole chunk by the next call, not started over. An entry whose ``.npy`` is missing,
truncated or differs from its recorded sha256, or whose ``.json`` is corrupt, is computed
again (and replaced). Old entries are never reused for a new key nor removed. An entry
with the frames beside the features (``concat_rgb``) is made from the entry of the same
features without them when the cache holds it whole, with no encoder call; with
``begins_with``, the frames an entry of a shorter source holds (a dataset before it was
extended) are taken from it.

A policy evaluated in an env must see the same values: wrap the env with the same
``FrozenFeatures`` (float16), :class:`slot_repr.wrappers.FeatureWrapper`.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import itertools
import json
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None

from slot_repr.checkpoint import read_config, resolve_checkpoint, weight_files, write_json
from slot_repr.wrappers import FrozenFeatures

CACHE_VERSION = 1
logger = logging.getLogger(__name__)


def _sha256_file(path: Path, h: Any = None) -> str:
    h = h or hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


def encoder_digest(path: str | Path) -> str:
    """sha256 of a checkpoint (or a run folder's latest one): its weights files' bytes (those
    of the checkpoints it was made from first) and its model name and config."""
    checkpoint = resolve_checkpoint(path)
    config = read_config(checkpoint)
    h = hashlib.sha256(json.dumps({"model": config["model"],
                                   "model_config": config.get("model_config")},
                                  sort_keys=True).encode())
    *made_from, own = weight_files(checkpoint)
    for file in made_from:
        _sha256_file(file, h)
    return _sha256_file(own, h)


def cache_key(digest: str, settings: dict[str, Any], source: dict[str, Any] | None = None
              ) -> str:
    """The entry name of an encoder digest, encoding settings and frame source."""
    text = json.dumps({"version": CACHE_VERSION, "encoder": digest, "settings": settings,
                       "source": source or {}}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass
class CachedFeatures:
    """A cache entry: ``features`` is ``[N, C, h, w]`` float16, memory-mapped read-only."""

    key: str
    path: Path
    features: np.ndarray
    computed: bool
    """True when this call encoded the frames (a miss), False on a hit."""


def _check_entry(npy: Path, meta_path: Path, shape: tuple[int, ...]) -> str | None:
    """Why the entry cannot be used (None: it can)."""
    if not (npy.is_file() and meta_path.is_file()):
        return "missing"
    try:
        meta = json.loads(meta_path.read_text())
        recorded = tuple(meta["shape"]), meta["dtype"], meta["sha256"]
    except (ValueError, KeyError, TypeError) as e:
        return f"{meta_path.name} is corrupt ({e})"
    if recorded[:2] != (shape, "float16"):
        return f"it holds {recorded[1]} {list(recorded[0])}, expected float16 {list(shape)}"
    if _sha256_file(npy) != recorded[2]:
        return f"{npy.name} is truncated or corrupt (its sha256 differs from the record)"
    return None


def cached_features(features: FrozenFeatures, frames: Callable[[], Iterable[np.ndarray]],
                    num_frames: int, cache_dir: str | Path, encoder_path: str | Path,
                    source: dict[str, Any] | None = None,
                    progress: Callable[[int], None] | None = None,
                    workers: int = 1,
                    begins_with: Callable[[dict[str, Any]], bool] | None = None
                    ) -> CachedFeatures:
    """The features of ``num_frames`` frames, from the cache or encoded and stored there.

    Args:
        features: the encoding, built with ``dtype=np.float16`` from the encoder at
            ``encoder_path``.
        frames: called on a miss; yields uint8 chunks ``[n, H, W, 3]`` (e.g. one per episode)
            totalling ``num_frames``, always in the same order.
        cache_dir: the cache folder (created when missing).
        encoder_path: the checkpoint (or run folder) the encoder was loaded from; its bytes
            are part of the key.
        source: JSON-able identity of the frames, part of the key.
        progress: called with the frames encoded by each chunk.
        workers: processes that encode chunks side by side on a miss (one thread each; 1:
            this process, with torch's threads). The values do not depend on it. Workers are
            spawned, so a script that asks for them calls this under
            ``if __name__ == "__main__":`` (multiprocessing's rule for spawn).
        begins_with: given another entry's ``source``, whether its frames are the first
            frames of these (a dataset and the same dataset extended with more episodes); on
            a miss the longest such entry of the folder with the same encoder and settings
            gives its values to those frames, once the first chunk encoded here matches it.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if features.dtype != np.float16:
        raise ValueError(f"a feature cache stores float16; build the FrozenFeatures with "
                         f"dtype=np.float16, got {features.dtype}")
    digest = encoder_digest(encoder_path)
    key = cache_key(digest, features.settings(), source)
    cache_dir = Path(cache_dir)
    npy, meta_path = cache_dir / f"{key}.npy", cache_dir / f"{key}.json"
    shape = (int(num_frames), *features.space.shape)
    if _check_entry(npy, meta_path, shape) is None:
        return CachedFeatures(key, npy, np.load(npy, mmap_mode="r"), False)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with _entry_lock(cache_dir / f".{key}.lock"):  # one encodes, the others wait and read
        problem = _check_entry(npy, meta_path, shape)
        if problem is None:
            return CachedFeatures(key, npy, np.load(npy, mmap_mode="r"), False)
        if problem != "missing":
            logger.warning("feature cache entry %s is unusable (%s): computing it again", npy,
                           problem)
        _remove_stale_temporaries(cache_dir, key)
        prefix = begins_with and _prefix_entry(features, frames, digest, cache_dir, shape,
                                               begins_with)
        return _compute(features, frames, shape, npy, meta_path, key, digest, encoder_path,
                        source, progress, workers, _maps_entry(features, digest, source,
                                                                cache_dir, shape), prefix)


def _prefix_entry(features: FrozenFeatures, frames: Callable[[], Iterable[np.ndarray]],
                  digest: str, cache_dir: Path, shape: tuple[int, ...],
                  begins_with: Callable[[dict[str, Any]], bool]) -> CachedFeatures | None:
    """The longest whole entry of ``cache_dir`` of the same encoder and settings whose
    source ``begins_with`` says starts these frames, if the first chunk of ``frames()``
    encodes to its values (else None, with a warning: the frames differ after all)."""
    best = None
    for meta_path in cache_dir.glob("*.json"):
        try:
            meta = json.loads(meta_path.read_text())
            length, found = int(meta["shape"][0]), tuple(meta["shape"])
            same = (meta["version"] == CACHE_VERSION and meta["encoder"]["sha256"] == digest
                    and meta["settings"] == features.settings())
        except (ValueError, KeyError, TypeError, IndexError):
            continue
        if (same and found[1:] == shape[1:] and length < shape[0]
                and (best is None or length > best[0]) and begins_with(meta.get("source"))):
            npy = meta_path.with_suffix(".npy")
            if _check_entry(npy, meta_path, found) is None:
                best = length, meta["key"], npy
    if best is None:
        return None
    entry = CachedFeatures(best[1], best[2], np.load(best[2], mmap_mode="r"), False)
    first = np.asarray(next(iter(frames())))
    if len(first) > len(entry.features) or not np.array_equal(
            features(first), entry.features[:len(first)]):
        logger.warning("feature cache entry %s was made for these frames' first %d but "
                       "differs on their first chunk: not reused", entry.key, best[0])
        return None
    return entry


def _maps_entry(features: FrozenFeatures, digest: str, source: dict[str, Any] | None,
                cache_dir: Path, shape: tuple[int, ...]) -> CachedFeatures | None:
    """For a ``concat_rgb`` encoding, the entry of the same feature maps without the frames,
    when the cache holds it whole: the new entry is then those maps beside the frames (no
    encoder call; an hour of encoding saved on a large dataset)."""
    if not features.concat_rgb:
        return None
    key = cache_key(digest, {**features.settings(), "concat_rgb": False}, source)
    npy, meta_path = cache_dir / f"{key}.npy", cache_dir / f"{key}.json"
    if _check_entry(npy, meta_path, (shape[0], shape[1] - 3, *shape[2:])) is not None:
        return None
    return CachedFeatures(key, npy, np.load(npy, mmap_mode="r"), False)


@contextlib.contextmanager
def _entry_lock(path: Path):
    """An exclusive lock on one entry, across processes and threads (POSIX flock; it goes
    with its holder, so a killed one leaves none behind). Without fcntl: no lock."""
    if fcntl is None:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def _remove_stale_temporaries(cache_dir: Path, key: str) -> None:
    """Delete the per-process temporaries that writers of ``key`` before resumable encoding
    left when killed (under the entry's lock no other writer of it is alive)."""
    for stale in cache_dir.glob(f".{key}.npy.*.tmp"):
        logger.warning("removing %s, left by a killed writer of the entry", stale)
        stale.unlink(missing_ok=True)


def _encoded(features: FrozenFeatures, chunks: Iterable[np.ndarray], workers: int,
             start: int = 0, maps: CachedFeatures | None = None,
             prefix: CachedFeatures | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """``(frames, features)`` of each chunk in order (the first at frame ``start``), encoded
    here or by ``workers`` processes with a few chunks in flight (memory stays flat whatever
    the dataset's size), or the frames put beside the entry ``maps`` (cheap: here); the
    chunks that lie in the entry ``prefix`` are its values."""
    if prefix is not None:
        chunks = iter(chunks)
        for chunk in chunks:
            n = len(chunk)
            if start + n > len(prefix.features):
                yield from _encoded(features, itertools.chain([chunk], chunks), workers, start,
                                    maps)
                return
            yield n, np.asarray(prefix.features[start:start + n])
            start += n
        return
    if maps is not None:
        for chunk in chunks:
            n = len(chunk)
            yield n, features.with_frames(np.asarray(chunk), maps.features[start:start + n])
            start += n
        return
    if workers == 1:
        for chunk in chunks:
            yield len(chunk), features(chunk)
        return
    # spawn, not fork: a forked copy of a process that has run torch's thread pools can hang
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker,
                             initargs=(features,)) as pool:
        pending: collections.deque = collections.deque()
        for chunk in chunks:
            pending.append((len(chunk), pool.submit(_encode_chunk, np.asarray(chunk))))
            if len(pending) >= 2 * workers:
                n, done = pending.popleft()
                yield n, done.result()
        while pending:
            n, done = pending.popleft()
            yield n, done.result()


_worker_features: FrozenFeatures | None = None
"""A worker process's copy of the encoding (sent once, when the worker starts)."""


def _start_worker(features: FrozenFeatures) -> None:
    import torch

    global _worker_features
    torch.set_num_threads(1)
    _worker_features = features


def _encode_chunk(chunk: np.ndarray) -> np.ndarray:
    return _worker_features(chunk)


def _compute(features: FrozenFeatures, frames: Callable[[], Iterable[np.ndarray]],
             shape: tuple[int, ...], npy: Path, meta_path: Path, key: str, digest: str,
             encoder_path: str | Path, source: dict[str, Any] | None,
             progress: Callable[[int], None] | None, workers: int = 1,
             maps: CachedFeatures | None = None, prefix: CachedFeatures | None = None
             ) -> CachedFeatures:
    """Encode (or read from ``maps``, :func:`_maps_entry`, and ``prefix``,
    :func:`_prefix_entry`) into ``.<key>.npy.partial``,
    recording after each chunk how many chunks are on disk (``.<key>.npy.progress.json``,
    written after the data is flushed), so a writer killed or interrupted part-way is resumed
    by the next one from its last whole chunk; the finished file is checksummed and renamed
    into place."""
    num_frames = shape[0]
    partial = npy.parent / f".{key}.npy.partial"
    record = npy.parent / f".{key}.npy.progress.json"
    out, done_chunks, start = _resumed(partial, record, shape)
    if start and progress is not None:
        progress(start)
    chunks = itertools.islice(frames(), done_chunks, None)
    try:
        if maps is not None:
            logger.info("%s: the feature maps of entry %s beside the frames", key, maps.key)
        if prefix is not None:
            logger.info("%s: the first %d frames from entry %s", key, len(prefix.features),
                        prefix.key)
        for n, encoded in _encoded(features, chunks, workers, start, maps, prefix):
            if start + n > shape[0]:
                raise _BadFrames(f"frames() yielded more than num_frames={num_frames} frames")
            out[start:start + n] = encoded
            start += n
            done_chunks += 1
            out.flush()
            write_json(record, {"shape": list(shape), "chunks": done_chunks, "frames": start})
            if progress is not None:
                progress(n)
        if start != shape[0]:
            raise _BadFrames(f"frames() yielded {start} frames, num_frames={num_frames}")
        del out
        with open(partial, "rb+") as f:
            os.fsync(f.fileno())
        sha = _sha256_file(partial)
        os.replace(partial, npy)
        record.unlink(missing_ok=True)
    except _BadFrames as e:  # a frames() that does not match its count: nothing to resume
        partial.unlink(missing_ok=True)
        record.unlink(missing_ok=True)
        raise ValueError(str(e)) from None
    write_json(meta_path, {"version": CACHE_VERSION, "key": key, "shape": list(shape),
                           "dtype": "float16", "sha256": sha, "settings": features.settings(),
                           "encoder": {"path": str(encoder_path), "sha256": digest},
                           "source": source or {},
                           "maps_from": maps.key if maps is not None else None,
                           "prefix_from": prefix.key if prefix is not None else None})
    return CachedFeatures(key, npy, np.load(npy, mmap_mode="r"), True)


class _BadFrames(Exception):
    """frames() gave another number of frames than it was said to."""


def _resumed(partial: Path, record: Path, shape: tuple[int, ...]
             ) -> tuple[np.ndarray, int, int]:
    """The partial file to write into, the chunks and frames already in it (0, 0 for a new
    one: a partial file of another shape, or without a readable record, starts over)."""
    try:
        done = json.loads(record.read_text())
        if tuple(done["shape"]) == shape and 0 <= done["frames"] <= shape[0]:
            out = np.load(partial, mmap_mode="r+")
            if out.shape == shape and out.dtype == np.float16:
                logger.info("resuming %s from frame %d of %d", partial.name, done["frames"],
                            shape[0])
                return out, int(done["chunks"]), int(done["frames"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    record.unlink(missing_ok=True)
    return np.lib.format.open_memmap(partial, mode="w+", dtype=np.float16, shape=shape), 0, 0


__all__ = ["CACHE_VERSION", "CachedFeatures", "cache_key", "cached_features", "encoder_digest"]
