"""A known-answer dataset for object discovery: coloured sprites on a plain background.

In the spirit of Multi-dSprites and Tetrominoes (where the original Slot Attention reaches
FG-ARI 91-99): 2-5 sprites of 6-14 px (square, circle, triangle, diamond), each a random
saturated colour, at random positions on a black frame, later sprites occluding earlier
ones. Every sprite stays at least ``min_visible`` visible, so each is an object a model can
find. Generated from a seed in a fraction of a second, so tests and tools need no download.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

SHAPES = ("square", "circle", "triangle", "diamond")


@dataclass(frozen=True)
class SpriteConfig:
    """What a sprite frame may hold."""

    image_size: int = 32
    """Side of the square frames."""
    min_objects: int = 2
    """Fewest sprites in a frame."""
    max_objects: int = 5
    """Most sprites in a frame (K = this + 1)."""
    min_size: int = 6
    """Smallest sprite side in pixels."""
    max_size: int = 14
    """Largest sprite side in pixels."""
    min_visible: float = 0.5
    """Fraction of each sprite's pixels that must stay unoccluded."""

    def __post_init__(self) -> None:
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError(f"need 1 <= min_objects <= max_objects, got {self.min_objects} "
                             f"and {self.max_objects}")
        if not 2 <= self.min_size <= self.max_size <= self.image_size:
            raise ValueError(f"need 2 <= min_size <= max_size <= image_size, got "
                             f"{self.min_size}, {self.max_size}, {self.image_size}")
        if not 0 < self.min_visible <= 1:
            raise ValueError(f"min_visible must be in (0, 1], got {self.min_visible}")

    @property
    def num_slots(self) -> int:
        """K for Slot Attention: the most objects in a frame + 1 (the background)."""
        return self.max_objects + 1


def sprite_mask(shape: str, size: int) -> np.ndarray:
    """A ``[size, size]`` boolean mask of one of :data:`SHAPES`."""
    c = (size - 1) / 2
    y, x = np.mgrid[0:size, 0:size]
    if shape == "square":
        return np.ones((size, size), bool)
    if shape == "circle":
        return (y - c) ** 2 + (x - c) ** 2 <= (size / 2) ** 2
    if shape == "triangle":  # apex up: the half-width grows linearly towards the base
        return np.abs(x - c) <= (y + 0.5) / 2
    if shape == "diamond":
        return np.abs(y - c) + np.abs(x - c) <= size / 2
    raise ValueError(f"unknown sprite shape {shape!r}; choose from {SHAPES}")


def make_sprites(num_frames: int, config: SpriteConfig = SpriteConfig(), seed: int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``num_frames`` frames and their GT instance ids.

    Returns:
        frames ``[N, S, S, 3]`` uint8 and segmentation ``[N, S, S]`` int64: 0 the background,
        1..n the sprites of that frame in drawing order.
    """
    if num_frames < 0:
        raise ValueError(f"num_frames must be >= 0, got {num_frames}")
    rng = np.random.default_rng(seed)
    s = config.image_size
    frames = np.zeros((num_frames, s, s, 3), np.uint8)
    segmentation = np.zeros((num_frames, s, s), np.int64)
    for i in range(num_frames):
        frames[i], segmentation[i] = _frame(config, rng)
    return frames, segmentation


def _frame(config: SpriteConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    s = config.image_size
    while True:  # resample the frame until every sprite is visible enough (a few tries)
        ids = np.zeros((s, s), np.int64)
        rgb = np.zeros((s, s, 3), np.uint8)
        areas = []
        count = int(rng.integers(config.min_objects, config.max_objects + 1))
        hues = (rng.random() + np.arange(count) / count) % 1.0  # spread: no two alike
        for k in range(count):
            size = int(rng.integers(config.min_size, config.max_size + 1))
            mask = sprite_mask(SHAPES[int(rng.integers(len(SHAPES)))], size)
            y, x = (int(v) for v in rng.integers(0, s - size + 1, 2))
            window = (slice(y, y + size), slice(x, x + size))
            ids[window][mask] = k + 1
            colour = colorsys.hsv_to_rgb(hues[k], rng.uniform(0.6, 1.0), rng.uniform(0.75, 1.0))
            rgb[window][mask] = np.round(np.array(colour) * 255).astype(np.uint8)
            areas.append(mask.sum())
        visible = np.bincount(ids.ravel(), minlength=count + 1)[1:]
        if np.all(visible >= config.min_visible * np.array(areas)):
            return rgb, ids
