"""Pictures of GT segmentation (numpy only)."""

from __future__ import annotations

import os

import numpy as np

# One distinct colour per segmentation id; 0, the background, is black.
PALETTE = np.array([
    [0, 0, 0], [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
    [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212],
    [0, 128, 128], [220, 190, 255], [170, 110, 40], [128, 0, 0], [170, 255, 195],
], dtype=np.uint8)


def colour_segmentation(ids: np.ndarray) -> np.ndarray:
    """``[..., H, W]`` integer ids to ``[..., H, W, 3]`` uint8 colours."""
    return PALETTE[np.asarray(ids) % len(PALETTE)]


def overlay_segmentation(rgb: np.ndarray, ids: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Blend id colours over ``rgb [..., H, W, 3]`` wherever an object is (id > 0)."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    blend = (1 - alpha) * rgb + alpha * colour_segmentation(ids)
    return np.where((np.asarray(ids) > 0)[..., None], blend, rgb).astype(np.uint8)


def save_video(path, frames, fps: int = 10) -> None:
    """Frames ``[T, H, W, 3]`` to an MP4 (ffmpeg) or a GIF (Pillow), chosen by the suffix.

    Needs imageio (and imageio-ffmpeg for MP4), which the workspace installs; push_env alone
    does not depend on them.
    """
    from pathlib import Path

    try:
        import imageio.v2 as imageio
    except ImportError as e:
        raise ImportError("saving videos needs imageio: pip install imageio imageio-ffmpeg") from e
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"video path must end in .mp4 or .gif, got {path}")
    if fps < 1:
        raise ValueError(f"fps must be >= 1, got {fps}")
    path.parent.mkdir(parents=True, exist_ok=True)
    # Written beside it, then renamed: a failure or a kill leaves no half-written video.
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        if suffix == ".gif":  # Pillow takes a duration per frame, in ms
            imageio.mimsave(tmp, list(frames), duration=1000 / fps, loop=0)
        else:
            imageio.mimsave(tmp, list(frames), fps=fps)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
