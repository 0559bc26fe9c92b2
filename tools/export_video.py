"""Export demonstration episodes to MP4 or GIF, optionally with the GT segmentation overlaid.

    uv run tools/export_video.py --data data/blockpush8 --episode-ids 0 1 2 --out out/demos.mp4
    uv run tools/export_video.py --data data/blockpush8 --overlay --out out/seg.gif
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from push_env.data import open_demos
from push_env.viz import overlay_segmentation, save_video
from slots4robots.cli import run_tool


@dataclass
class Args:
    data: Path
    """Dataset folder (made by tools/collect_demos.py)."""
    episode_ids: list[int] = field(default_factory=lambda: [0])
    """Episode indices in the dataset, played one after the other."""
    out: Path = Path("out/episode.mp4")
    """Output file, .mp4 or .gif."""
    overlay: bool = False
    """Blend the GT segmentation (needs a dataset collected with --segmentation)."""
    alpha: float = 0.5
    """Opacity of the overlay."""
    fps: int = 10
    """Frames per second of the video (the env runs at 10 Hz)."""


def main(args: Args) -> Path:
    if args.out.suffix.lower() not in (".mp4", ".gif"):  # before any work
        raise ValueError(f"--out must end in .mp4 or .gif, got {args.out}")
    if args.fps < 1:
        raise ValueError(f"--fps must be >= 1, got {args.fps}")
    if not 0.0 <= args.alpha <= 1.0:
        raise ValueError(f"--alpha must be in [0, 1], got {args.alpha}")
    if not args.episode_ids:
        raise ValueError("--episode-ids: give at least one episode")
    ds = open_demos(args.data)
    wrong = [i for i in args.episode_ids if not 0 <= i < ds.num_episodes]
    if wrong:
        raise ValueError(f"--episode-ids {wrong} out of range: {args.data} holds "
                         f"{ds.num_episodes} episodes (0 to {ds.num_episodes - 1})")
    if args.overlay and not ds.has_segmentation:
        raise ValueError(f"--overlay needs GT segmentation, and {args.data} has none: "
                         "collect with --segmentation")
    clips = []
    for index in args.episode_ids:
        ep = ds.episode(index)
        frames = ep.rgb
        if args.overlay:
            frames = overlay_segmentation(frames, ep.segmentation, args.alpha)
        clips.append(frames)
    frames = np.concatenate(clips)
    save_video(args.out, frames, fps=args.fps)
    print(f"wrote {args.out}: {len(args.episode_ids)} episodes, {len(frames)} frames")
    return args.out


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
