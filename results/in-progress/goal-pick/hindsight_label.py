"""The self-supervised goal label of ``--goal-pick-labels hindsight``
(slots4robots.goal_labels.hindsight_goal_tokens), scored against the GT label of
``--goal-pick-labels gt`` on the first EPISODES episodes of data/bp8-64x128 (64 tokens a
frame, the tile merge's colour gate 0.15: the feature cache of the runs it trains). GT only
scores.

    uv run python results/in-progress/goal-pick/hindsight_label.py [EPISODES] [GATE]
"""
import sys
from pathlib import Path

import numpy as np

from push_env.data import open_demos
from push_env.observations import demo_observations
from slots4robots.frames import dataset_frames
from slots4robots.goal_labels import demo_hindsight_tokens, gt_goal_tokens, token_ids
from slots4robots.inputs import dataset_features, encoding_record, frozen_features

DATA, ENCODER = "data/bp8-64x128", Path("results/slot-cpu/bp8")


def main(episodes: int, gate: float | None) -> None:
    ds = open_demos(DATA).select(first=episodes)
    reading = {"tile_segments": 64, **({"tile_merge_colour": gate} if gate else {})}
    encoding = encoding_record("slot-tokens", ENCODER, ds, None, reading)
    entry = dataset_features(ds, frozen_features(encoding, "cpu"), encoding)
    arrays = demo_observations(ds, [])
    n = len(arrays["action"])
    tokens = np.asarray(entry.features[:n], np.float32)
    target = demo_observations(ds, ["target"])["target"]
    label = demo_hindsight_tokens(ds, tokens)
    gt = gt_goal_tokens(ds, tokens, target)
    ids = token_ids(tokens, dataset_frames(ds, ids=True, steps=True)[:n])
    goal_id = np.array([ds.segmentation_ids[b] for b in ds.block_names])[target]
    blocks = np.array([ds.segmentation_ids[b] for b in ds.block_names])
    wrong_block = label & np.isin(ids, blocks) & (ids != goal_id[:, None])
    labelled = label.any(1)
    episode = arrays["episode"]
    eps = np.unique(episode)
    first = np.array([np.flatnonzero(episode == e)[0] for e in eps])
    ep_labelled = np.array([labelled[episode == e].any() for e in eps])
    ep_right = np.array([(label[episode == e] & gt[episode == e]).sum() >
                         (label[episode == e] & ~gt[episode == e]).sum() for e in eps])
    has_goal = gt.any(1)
    print(f"{episodes} episodes, {n} steps; hindsight label in {ep_labelled.sum()} episodes, "
          f"mostly on the goal block in {(ep_right & ep_labelled).sum()}")
    print(f"steps labelled {labelled.mean():.3f} (GT: a token on the goal block "
          f"{has_goal.mean():.3f}); "
          f"of the labelled tokens on the goal block {(label & gt).sum() / label.sum():.3f}, "
          f"on another block {wrong_block.sum() / label.sum():.3f}")
    touches = (label & gt).any(1)[labelled].mean()
    print(f"labelled steps whose label touches the goal block {touches:.3f}, "
          f"touches another block {wrong_block.any(1)[labelled].mean():.3f}; GT goal steps "
          f"labelled {labelled[has_goal].mean():.3f}; first steps labelled "
          f"{labelled[first].mean():.3f}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(int(a[0]) if a else 100, float(a[1]) if len(a) > 1 else 0.15)
