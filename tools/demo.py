"""Run the scripted oracle on seeded BlockPush episodes; print its success; save a video.

    uv run tools/demo.py --env BlockPush8-v0 --num-episodes 20 --out out/demo.mp4

Episode i is reset with push_env.collect.episode_seed(seed, i): attempt i of a collection
with the same --seed (tools/collect_demos.py), so any demonstration can be watched here.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from push_env import OracleConfig, PushOracle
from push_env.collect import episode_seed
from push_env.registration import EnvId
from push_env.rollout import run_episode
from push_env.viz import save_video
from slots4robots.cli import run_tool


@dataclass
class Args:
    env: EnvId = "BlockPush8-v0"
    """Environment id."""
    num_episodes: int = 20
    """Number of episodes: attempts 0 .. N-1 of --seed."""
    seed: int = 0
    """Collection seed: episode i is reset with episode_seed(seed, i), as in collect_demos."""
    image_size: tuple[int, int] = (180, 320)
    """Frame size (H, W)."""
    noise_std: float = 0.0
    """Gaussian action noise of the oracle (m)."""
    out: Path = Path("out/demo.mp4")
    """Video of the first episode (.mp4 or .gif)."""


def main(args: Args) -> float:
    if args.num_episodes < 1:
        raise ValueError(f"--num-episodes must be >= 1, got {args.num_episodes}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if not (math.isfinite(args.noise_std) and args.noise_std >= 0):
        raise ValueError(f"--noise-std must be finite and >= 0, got {args.noise_std}")
    if args.out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--out must end in .mp4 or .gif, got {args.out}")
    env = gym.make(args.env, image_size=args.image_size)
    oracle = PushOracle(env, OracleConfig(noise_std=args.noise_std))
    successes, lengths = [], []
    start = time.perf_counter()
    bar = tqdm(range(args.num_episodes), desc=args.env, unit="ep")
    for i in bar:
        episode = run_episode(env, oracle, episode_seed(args.seed, i), record=i == 0)
        successes.append(episode.success)
        lengths.append(episode.steps)
        bar.set_postfix(success=f"{np.mean(successes):.1%}")
        if i == 0:
            save_video(args.out, episode.frames)
    env.close()
    elapsed = time.perf_counter() - start
    rate = float(np.mean(successes))
    print(f"{args.env}: oracle success {rate:.1%} ({sum(successes)}/{len(successes)}), "
          f"mean episode length {np.mean(lengths):.1f} steps, "
          f"{sum(lengths) / elapsed:.0f} steps/s; video of episode 0: {args.out}")
    return rate


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__, log_level=logging.INFO)
