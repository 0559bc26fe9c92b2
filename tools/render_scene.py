"""Render one BlockPush scene to a PNG (the README's picture), optionally beside its GT masks.

    uv run tools/render_scene.py --env BlockPush8-v0 --seed 3 --out out/scene.png
    uv run tools/render_scene.py --out docs/blockpush8.png    # the README's picture
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

import push_env  # noqa: F401  (registers the envs)
from push_env.registration import EnvId
from push_env.viz import colour_segmentation
from slots4robots.cli import run_tool


@dataclass
class Args:
    env: EnvId = "BlockPush8-v0"
    """Environment id."""
    seed: int = 3
    """Reset seed of the scene."""
    image_size: tuple[int, int] = (180, 320)
    """Frame size (H, W)."""
    segmentation: bool = True
    """Put the GT segmentation (one colour per id) beside the frame."""
    out: Path = Path("out/scene.png")
    """Picture to write: .png (or .jpg)."""


def main(args: Args) -> None:
    if args.seed < 0:  # before any work
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if args.out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ValueError(f"--out must end in .png or .jpg, got {args.out}")
    env = gym.make(args.env, image_size=args.image_size, segmentation=args.segmentation)
    obs, info = env.reset(seed=args.seed)
    picture = obs["rgb"]
    if args.segmentation:
        gap = np.full((picture.shape[0], 4, 3), 255, np.uint8)
        picture = np.concatenate([picture, gap, colour_segmentation(info["segmentation"])], 1)
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(args.out, picture)
    height, width = picture.shape[:2]
    print(f"wrote {args.out} ({width}x{height}), target: {info['target_name']}")


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
