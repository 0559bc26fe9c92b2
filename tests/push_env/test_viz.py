from pathlib import Path

import numpy as np
import pytest

from push_env.viz import PALETTE, colour_segmentation, overlay_segmentation, save_video


def test_colours_and_overlay():
    ids = np.array([[0, 1], [2, 0]])
    rgb = np.full((2, 2, 3), 100, np.uint8)
    np.testing.assert_array_equal(colour_segmentation(ids)[0, 1], PALETTE[1])
    blended = overlay_segmentation(rgb, ids, alpha=1.0)
    np.testing.assert_array_equal(blended[0, 0], rgb[0, 0])  # background untouched
    np.testing.assert_array_equal(blended[1, 0], PALETTE[2])
    with pytest.raises(ValueError, match="alpha"):
        overlay_segmentation(rgb, ids, alpha=2.0)


def test_save_video_checks_the_suffix(tmp_path):
    with pytest.raises(ValueError, match="mp4 or .gif"):
        save_video(tmp_path / "a.avi", np.zeros((2, 8, 8, 3), np.uint8))
    save_video(tmp_path / "a.mp4", np.zeros((3, 16, 16, 3), np.uint8))
    assert (tmp_path / "a.mp4").stat().st_size > 0


@pytest.mark.parametrize("fps", [0, -5])
def test_save_video_refuses_a_frame_rate_below_1(tmp_path, fps):
    with pytest.raises(ValueError, match=f"fps must be >= 1, got {fps}"):
        save_video(tmp_path / "a.gif", np.zeros((2, 8, 8, 3), np.uint8), fps=fps)
    assert list(tmp_path.iterdir()) == []


def test_a_video_that_fails_midway_leaves_no_file(tmp_path, monkeypatch):
    import imageio.v2 as imageio

    def killed_while_writing(path, frames, **kwargs):
        Path(path).write_bytes(b"half a GIF")
        raise KeyboardInterrupt

    monkeypatch.setattr(imageio, "mimsave", killed_while_writing)
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    with pytest.raises(KeyboardInterrupt):
        save_video(tmp_path / "new.gif", frames)
    (tmp_path / "old.gif").write_bytes(b"mine")
    with pytest.raises(KeyboardInterrupt):
        save_video(tmp_path / "old.gif", frames)
    assert [p.name for p in tmp_path.iterdir()] == ["old.gif"]  # replaced whole or kept
    assert (tmp_path / "old.gif").read_bytes() == b"mine"
