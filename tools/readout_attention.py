"""Where a policy's spatial readout looks (on frames, or a frozen encoder's features of
them): on seeded episodes of the env, the share of each goal head's attention on the goal
block's cells and on the other blocks', beside the share of the map those cells cover (a
uniform softmax's share), and how peaked each keypoint and head is (its largest probability
over the uniform one: 1 is flat).

    uv run tools/readout_attention.py --policy results/policies-cpu/bp8/RUN/best \
        --env BlockPush8-v0 --episodes 20

The env's GT segmentation only scores the attention; the policy acts as it was trained.
Prints one JSON object.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

import push_env  # noqa: F401  (registers the envs)
from ibc_policy.spatial import SpatialReadout
from slot_repr.wrappers import FeatureWrapper
from slots4robots.cli import run_tool


@dataclass
class Args:
    policy: str
    """Policy folder (or run folder: its best/) of a policy with a spatial readout on frames
    (rgb) or on a frozen encoder's features (slot, ae, rgb+slot)."""
    env: str = "BlockPush8-v0"
    """Env to roll out (its block count and frame size must be the policy's)."""
    episodes: int = 20
    """Episodes, seeds seed, seed + 1, ..."""
    steps: int = 3
    """Steps scored per episode (from its first)."""
    seed: int = 1000
    """Reset seed of the first episode (not those of the held-out evaluations)."""


def _recording(readout: SpatialReadout, record: list) -> None:
    """Keep the feature map's (h, w) and what the readout's softmaxes return at every
    forward."""
    softmaxes = readout.softmaxes

    def recorded(x, *args, **kwargs):
        out = softmaxes(x, *args, **kwargs)
        record.append((tuple(x.shape[2:]), out))
        return out
    readout.softmaxes = recorded


def main(args: Args) -> None:
    from slots4robots.inputs import load_predictor

    if args.episodes < 1 or args.steps < 1:
        raise ValueError(f"--episodes and --steps must be >= 1, got {args.episodes} and "
                         f"{args.steps}")
    policy, keys, size, _, features = load_predictor(args.policy)
    config = policy.config
    readouts = [m for m in policy.modules() if isinstance(m, SpatialReadout)]
    if not readouts or not readouts[0].heads:
        raise ValueError(f"{args.policy} has no spatial readout with goal heads "
                         f"(image_encoder {config.image_encoder!r})")
    env = gym.make(args.env, image_size=tuple(size), segmentation=True)
    if features is not None:  # the frozen encoder's features added, as in evaluation
        env = FeatureWrapper(env, features)
    space = env.observation_space
    lacking = [k for k in keys if k not in space.spaces]
    if lacking:
        raise ValueError(f"{args.policy} reads {lacking}, which {args.env}'s observation "
                         f"lacks: this tool scores policies on frames and frozen features")
    blocks = len(env.unwrapped.block_names)
    if blocks != config.num_targets:
        raise ValueError(f"{args.policy} was trained for {config.num_targets} blocks, "
                         f"{args.env} has {blocks}")
    record: list = []
    _recording(readouts[0], record)
    on_goal, on_others, goal_area, others_area, peaks = [], [], [], [], []
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed + episode)
        history = None
        for step in range(args.steps):
            record.clear()
            action, history = policy.predict(obs, history, np.array([step == 0]))
            map_size, (maps, attention, _) = record[-1]
            positions = attention.shape[-1]
            seg = torch.from_numpy(info["segmentation"]).float()[None, None]
            goal = int(obs["target"]) + 1  # segmentation ids: 0 background, 1..n blocks
            goal_cells = F.adaptive_avg_pool2d((seg == goal).float(), map_size).flatten() > 0
            other_cells = F.adaptive_avg_pool2d(((seg >= 1) & (seg <= blocks) & (seg != goal))
                                                .float(), map_size).flatten() > 0
            att = attention[0].float()
            on_goal.append(att[:, goal_cells].sum(-1).numpy())
            on_others.append(att[:, other_cells].sum(-1).numpy())
            goal_area.append(goal_cells.float().mean().item())
            others_area.append(other_cells.float().mean().item())
            distributions = att if maps is None else torch.cat([maps[0].float(), att])
            peaks.append((distributions.max(-1).values * positions).numpy())
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    env.close()
    peak = np.mean(peaks, 0).astype(float)
    keypoints = 0 if readouts[0].keypoints is None else readouts[0].keypoints.out_channels
    print(json.dumps({
        "policy": args.policy, "env": args.env, "frames": len(on_goal),
        "goal_heads_on_goal_block": np.mean(on_goal, 0).astype(float).round(4).tolist(),
        "goal_block_area": round(float(np.mean(goal_area)), 4),
        "goal_heads_on_other_blocks": np.mean(on_others, 0).astype(float).round(4).tolist(),
        "other_blocks_area": round(float(np.mean(others_area)), 4),
        "keypoint_peak_over_uniform": peak[:keypoints].round(1).tolist(),
        "goal_head_peak_over_uniform": peak[keypoints:].round(1).tolist()}))


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
