"""Frames on disk read a batch at a time: the same rows as the array, a file only when whole,
and training on it the same as on the array."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from slot_repr.frame_file import FrameFile, write_frame_file
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.training import TrainConfig, train


def _episodes(n: int = 5, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, size=(int(rng.integers(1, 6)), 4, 6, 3), dtype=np.uint8)
            for _ in range(n)]


def test_rows_read_back_as_the_array_holds_them(tmp_path):
    parts = _episodes()
    whole = np.concatenate(parts)
    frames = write_frame_file(tmp_path / "f.npy", iter(parts), len(whole), (4, 6, 3))
    assert (len(frames), frames.shape, frames.dtype, frames.ndim) == (
        len(whole), whole.shape, np.uint8, 4)
    idx = np.array([3, 0, len(whole) - 1, 3, -1])
    np.testing.assert_array_equal(frames[idx], whole[idx])
    np.testing.assert_array_equal(frames[2:7], whole[2:7])
    np.testing.assert_array_equal(frames[::3], whole[::3])
    np.testing.assert_array_equal(frames[4], whole[4])
    np.testing.assert_array_equal(np.asarray(frames), whole)
    np.testing.assert_array_equal(np.load(tmp_path / "f.npy"), whole)  # a plain .npy
    with pytest.raises(IndexError, match="out of range"):
        frames[np.array([len(whole)])]
    grid = np.array([[0, 1], [5, 2]])
    np.testing.assert_array_equal(frames[grid], whole[grid])  # histories: [B, T] rows
    head = FrameFile(tmp_path / "f.npy", rows=4)
    assert head.shape == (4, 4, 6, 3)
    np.testing.assert_array_equal(head[np.arange(4)], whole[:4])
    with pytest.raises(IndexError, match="out of range for 4 rows"):
        head[np.array([4])]
    with pytest.raises(TypeError, match="an int array"):
        frames[np.ones(len(whole), bool)]


def test_a_source_that_fails_or_miscounts_leaves_no_file(tmp_path):
    path = tmp_path / "f.npy"

    def broken():
        yield _episodes(1)[0]
        raise KeyboardInterrupt  # a kill mid-way

    with pytest.raises(KeyboardInterrupt):
        write_frame_file(path, broken(), 100, (4, 6, 3))
    with pytest.raises(ValueError, match="expected 100 rows, the source gave 9"):
        write_frame_file(path, iter([np.zeros((9, 4, 6, 3), np.uint8)]), 100, (4, 6, 3))
    with pytest.raises(ValueError, match="rows of f.npy must be"):
        write_frame_file(path, iter([np.zeros((9, 4, 5, 3), np.uint8)]), 9, (4, 6, 3))
    assert list(tmp_path.iterdir()) == []


def test_a_killed_writers_temporary_is_removed_and_a_whole_file_reused(tmp_path):
    path = tmp_path / "f.npy"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (tmp_path / f".f.npy.{dead}.tmp").write_bytes(b"half")
    (tmp_path / f".f.npy.{os.getpid()}x.tmp").write_bytes(b"not a writer's")
    write_frame_file(path, iter(_episodes()), sum(map(len, _episodes())), (4, 6, 3))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["f.npy", f".f.npy.{os.getpid()}x.tmp"])
    before = path.stat().st_mtime_ns
    again = write_frame_file(path, iter(()), len(FrameFile(path)), (4, 6, 3))  # not re-read
    assert path.stat().st_mtime_ns == before and again.shape == FrameFile(path).shape
    with pytest.raises(ValueError, match=r"holds uint8 \(.*\), not uint8 \(3, 4, 6, 3\)"):
        write_frame_file(path, iter(()), 3, (4, 6, 3))


def test_a_cut_or_foreign_file_is_named(tmp_path):
    path = tmp_path / "f.npy"
    write_frame_file(path, iter(_episodes()), sum(map(len, _episodes())), (4, 6, 3))
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(ValueError, match=f"{path} holds .* bytes where its header says"):
        FrameFile(path)
    path.write_text("frames")
    with pytest.raises(ValueError, match=f"{path} is not a frame file"):
        FrameFile(path)


def test_training_on_a_frame_file_is_training_on_the_array(tmp_path, square_frames):
    frames, _ = square_frames
    file = write_frame_file(tmp_path / "frames.npy", iter([frames[:32]]), 32, frames.shape[1:])
    model = SlotAttentionConfig(image_size=(16, 32), num_slots=2, channels=8, slot_dim=8,
                                mlp_hidden=8, decoder_grid=(4, 8), decoder_channels=8)
    config = TrainConfig(steps=3, batch_size=4, warmup_steps=0, checkpoint_every=3,
                         eval_every=3, eval_frames=8, device="cpu")
    a = train(model, config, tmp_path / "array", frames[:32], frames[32:40])
    b = train(model, config, tmp_path / "file", file, frames[32:40])
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0, msg=k)
