"""Frames on disk, read a batch at a time: training at any dataset size in flat memory.

:func:`write_frame_file` streams arrays (episodes of uint8 frames ``[n, H, W, 3]``, or any rows
of one shape) into one ``.npy`` file under a temporary name, renamed when whole, so a kill
leaves no file that looks finished. :class:`FrameFile` reads the rows an index asks for with
positioned reads: a training loop holds a batch, not the dataset. (A memory map reads as
little, but every page a random batch touches stays resident and counts to the process's
memory, which then grows with the dataset over a long run.)

A FrameFile stands in for the array where training reads ``frames[idx]``, ``len(frames)``,
``frames.shape``, ``frames.dtype`` and ``frames.ndim``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from slot_repr.checkpoint import replacing


class FrameFile:
    """Rows of a C-ordered ``.npy`` file, read on demand (``frames[i]``, ``frames[a:b]``,
    ``frames[index_array]`` of any shape: ``[*index.shape, *row]``); ``rows``: only the first
    this many (a prefix's view, read from the same file)."""

    def __init__(self, path: str | Path, rows: int | None = None):
        self.path = Path(path)
        try:
            with open(self.path, "rb") as f:
                version = np.lib.format.read_magic(f)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)
                shape, fortran_order, dtype = read_header(f)
                self._offset = f.tell()
        except ValueError as err:
            raise ValueError(f"{self.path} is not a frame file ({err}); remove it and rerun "
                             f"to write it again") from None
        if not shape or fortran_order or dtype.hasobject:
            raise ValueError(f"{self.path} is not a C-ordered array of rows")
        self.shape: tuple[int, ...] = tuple(shape)
        self.dtype = dtype
        self._row_bytes = int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize
        expected = self._offset + self._row_bytes * self.shape[0]
        if self.path.stat().st_size != expected:
            raise ValueError(f"{self.path} holds {self.path.stat().st_size} bytes where its "
                             f"header says {expected}; remove it and rerun")
        if rows is not None:
            if not 0 <= rows <= self.shape[0]:
                raise ValueError(f"rows must be in 0..{self.shape[0]} ({self.path}), got {rows}")
            self.shape = (rows, *self.shape[1:])

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index) -> np.ndarray:
        if isinstance(index, (int, np.integer)):
            return self[np.array([index])][0]
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if step == 1:
                return self._read_run(start, max(stop - start, 0))
            index = np.arange(start, stop, step)
        index = np.asarray(index)
        if index.dtype == bool or not np.issubdtype(index.dtype, np.integer):
            raise TypeError(f"a FrameFile is indexed by an int, a slice or an int array, got "
                            f"{index.dtype} {index.shape}")
        if index.ndim != 1:
            return self[index.reshape(-1)].reshape(*index.shape, *self.shape[1:])
        index = np.where(index < 0, index + len(self), index)
        if index.size and (index.min() < 0 or index.max() >= len(self)):
            raise IndexError(f"index out of range for {len(self)} rows: "
                             f"{index.min()}..{index.max()}")
        out = np.empty((len(index), *self.shape[1:]), self.dtype)
        with open(self.path, "rb") as f:
            fd = f.fileno()
            for k, i in enumerate(index):
                out[k] = self._row(fd, int(i))
        return out

    def _row(self, fd: int, i: int) -> np.ndarray:
        data = os.pread(fd, self._row_bytes, self._offset + i * self._row_bytes)
        return np.frombuffer(data, self.dtype).reshape(self.shape[1:])

    def _read_run(self, start: int, count: int) -> np.ndarray:
        with open(self.path, "rb") as f:
            data = os.pread(f.fileno(), count * self._row_bytes,
                            self._offset + start * self._row_bytes)
        return np.frombuffer(data, self.dtype).reshape(count, *self.shape[1:]).copy()

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """The whole file in memory (what a caller that needs an array gets)."""
        data = self[:]
        return data if dtype is None else data.astype(dtype)


def write_frame_file(path: str | Path, parts: Iterable[np.ndarray], num_rows: int,
                     row_shape: tuple[int, ...], dtype: np.dtype | type = np.uint8) -> FrameFile:
    """Write the rows of ``parts`` (arrays ``[n, *row_shape]``, ``num_rows`` in all) to
    ``path``, holding one part at a time; the file appears only when whole. An existing
    whole file of that shape is reused as it is."""
    path = Path(path)
    shape, dtype = (num_rows, *row_shape), np.dtype(dtype)
    if path.exists():
        existing = FrameFile(path)
        if existing.shape == shape and existing.dtype == dtype:
            return existing
        raise ValueError(f"{path} holds {existing.dtype} {existing.shape}, not {dtype} "
                         f"{shape}; remove it to write it again")
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    written = 0
    with replacing(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(
            dtype), "fortran_order": False, "shape": shape})
        for part in parts:
            part = np.ascontiguousarray(part, dtype=dtype)
            if part.shape[1:] != tuple(row_shape):
                raise ValueError(f"rows of {path.name} must be {tuple(row_shape)}, got "
                                 f"{part.shape[1:]}")
            written += len(part)
            if written > num_rows:
                break
            f.write(part.tobytes())
        if written != num_rows:
            raise ValueError(f"{path.name}: expected {num_rows} rows, the source gave "
                             f"{'more' if written > num_rows else written}")
    return FrameFile(path)


def _remove_stale_temporaries(path: Path) -> None:
    """The temporaries of writers of ``path`` that died (a kill -9 leaves one behind)."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".")[0]  # .NAME.<pid>.<thread>.tmp
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
