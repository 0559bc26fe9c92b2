"""Self-supervised goal labels from the demonstrations, scored against the GT label of
``--goal-pick-labels gt`` (slots4robots.goal_labels): how well the goal block can be found
from what a demonstration shows a token policy anyway (tokens, frames, the effector's
proprioception), on the first EPISODES episodes of data/bp8-64x128 (64 tokens a frame, the
tile merge's colour gate 0.15). GT only scores.

Each step's tokens are read on the board (m); a token is a block's when its colour (the
3 x 3 pixels at its centroid) is saturated (the table, arm and effector are grey) and it is
off the effector. Rules, each scored on the episodes' first steps:

* ``vacated``: of the first step's block tokens away from the effector, the one whose spot
  (no token of its colour within 2 cm) is empty on most steps of the episode's second half;
  the effector's closest pass breaks ties. GT: the goal block moves most in 96.5% of
  episodes, but another block moves > 5 cm in about 40% (7.7% of the others).
* ``classifier``: an MLP on (slot vector, colour) trained to tell, from the vacated rule's
  tokens of each episode before the effector reaches them, which target each episode named
  (noisy labels: a wrong pick spreads over 7 blocks, so the right block is the plurality);
  then each episode's first-step token of highest probability for its target. Per-step labels:
  before the effector comes within 6 cm of the picked spot, the tokens of its colour within
  1.5 cm of it; after, the block tokens within 7 cm of the effector of probability > 0.5.

    uv run python results/in-progress/goal-pick/hindsight_label.py [EPISODES [OUT.npy]]

OUT.npy: the classifier rule's per-step labels, bool [steps, tokens], what
``train_policy.py --goal-pick-labels file --goal-pick-file OUT.npy`` reads (no GT in them).
"""
import sys
from pathlib import Path

import numpy as np
import torch

from push_env.data import open_demos
from push_env.observations import demo_observations
from push_env.scene import Camera
from push_env.shapes import BLOCK_HEIGHT
from slots4robots.frames import dataset_frames
from slots4robots.goal_labels import token_ids
from slots4robots.inputs import dataset_features, encoding_record, frozen_features

DATA, ENCODER = "data/bp8-64x128", Path("results/slot-cpu/bp8")
SATURATION, COLOUR, FAR, EFFECTOR = 0.35, 0.25, 0.06, 0.025
BATCH = 4096


def board_positions(tokens: np.ndarray, image_size) -> np.ndarray:
    """[N, S, 2] each token's centroid on the board (m), as --token-frame board reads it."""
    h = Camera.for_size(tuple(image_size)).board_from_image(BLOCK_HEIGHT / 2)
    yx = np.asarray(tokens[..., -4:-2], np.float64)
    board = np.concatenate([yx, np.ones_like(yx[..., :1])], -1) @ h.T
    return board[..., :2] / board[..., 2:]


def colours(tokens: np.ndarray, frames) -> np.ndarray:
    """[N, S, 3] the mean RGB in [0, 1] of the 3 x 3 pixels at each token's centroid."""
    out = np.zeros((*tokens.shape[:2], 3))
    for i in range(0, len(tokens), BATCH):
        f = np.asarray(frames[i:i + BATCH], np.float64) / 255
        n, h, w = f.shape[:3]
        yx = np.rint(tokens[i:i + BATCH, :, -4:-2] * [h, w] - 0.5).astype(int)
        rows = np.arange(n)[:, None]
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                out[i:i + n] += f[rows, np.clip(yx[..., 0] + dy, 0, h - 1),
                                  np.clip(yx[..., 1] + dx, 0, w - 1)] / 9
    return out


def vacated_pick(rows, board, block, rgb, effector) -> int:
    """The first-step token whose spot is empty most of the episode's second half."""
    first, late = rows[0], rows[len(rows) // 2:]
    away = np.linalg.norm(board[first] - effector[first], axis=-1) > FAR
    candidates = np.flatnonzero(block[first] & away)
    scores = []
    for i in candidates:
        like = block[late] & (np.linalg.norm(rgb[late] - rgb[first, i], axis=-1) <= COLOUR)
        d = np.where(like, np.linalg.norm(board[late] - board[first, i], axis=-1), np.inf)
        passed = np.linalg.norm(effector[rows] - board[first, i], axis=-1).min()
        scores.append((d.min(1) > 0.02).mean() - passed)
    return int(candidates[np.argmax(scores)]) if len(candidates) else -1


def static_tokens(rows, board, block, rgb, effector, token):
    """Per step before the effector comes within 6 cm of the token's first-step spot: the
    tokens of its colour within 1.5 cm of the spot; and that step's index in ``rows``."""
    spot, colour = board[rows[0], token], rgb[rows[0], token]
    reach = np.flatnonzero(np.linalg.norm(effector[rows] - spot, axis=-1) < 0.06)
    until = reach[0] if len(reach) else len(rows)
    near = block[rows[:until]] & (np.linalg.norm(board[rows[:until]] - spot, axis=-1) < 0.015) \
        & (np.linalg.norm(rgb[rows[:until]] - colour, axis=-1) <= COLOUR)
    return near, until


def gt_moves(ds) -> str:
    """How the blocks move in the demonstrations, by GT (the premise of the rules above)."""
    most, other_far, others = 0, 0, []
    for ep in ds.episodes():
        xy = ep.ground_truth["block_translations"]
        moved = np.linalg.norm(xy[-1] - xy[0], axis=-1)
        rest = np.delete(moved, ep.target)
        most += int(moved.argmax() == ep.target)
        other_far += int((rest > 0.05).any())
        others.append(rest)
    others = np.concatenate(others)
    return (f"GT: the goal block moves most in {most / ds.num_episodes:.3f} of episodes; "
            f"another block moves > 5 cm in {other_far / ds.num_episodes:.3f} of episodes "
            f"({(others > 0.05).mean():.3f} of the other blocks, > 1 cm "
            f"{(others > 0.01).mean():.3f})")


def main(episodes: int, out: str | None) -> None:
    ds = open_demos(DATA).select(first=episodes)
    print(gt_moves(ds))
    reading = {"tile_segments": 64, "tile_merge_colour": 0.15}
    encoding = encoding_record("slot-tokens", ENCODER, ds, None, reading)
    entry = dataset_features(ds, frozen_features(encoding, "cpu"), encoding)
    a = demo_observations(ds, ["effector_translation", "target"])
    n, target, episode = len(a["action"]), a["target"], a["episode"]
    effector = a["effector_translation"]
    tokens = np.asarray(entry.features[:n], np.float32)
    ids = token_ids(tokens, dataset_frames(ds, ids=True, steps=True)[:n])
    goal = np.array([ds.segmentation_ids[b] for b in ds.block_names])[target]
    gt = ids == goal[:, None]
    blocks = np.isin(ids, [ds.segmentation_ids[b] for b in ds.block_names])
    board = board_positions(tokens, ds.image_size)
    rgb = colours(tokens, dataset_frames(ds, steps=True))
    saturated = (rgb.max(-1) - rgb.min(-1)) / np.maximum(rgb.max(-1), 1e-3) >= SATURATION
    block = (tokens[..., -1] > 0.5) & saturated & \
        (np.linalg.norm(board - effector[:, None], axis=-1) > EFFECTOR)
    episodes_rows = [np.flatnonzero(episode == e) for e in np.unique(episode)]
    first = np.array([rows[0] for rows in episodes_rows])

    picks = np.array([vacated_pick(rows, board, block, rgb, effector) for rows in episodes_rows])
    print(f"{len(first)} episodes, {n} steps; a GT goal token on {gt.any(1).mean():.3f} of steps")
    print(f"vacated: the first-step pick on the goal block in "
          f"{(ids[first, picks] == goal[first]).mean():.3f} of episodes")

    x, y = [], []
    for rows, token in zip(episodes_rows, picks, strict=True):
        near, _ = static_tokens(rows, board, block, rgb, effector, token)
        r, s = np.nonzero(near)
        x.append(np.concatenate([tokens[rows[r], s, :-4], rgb[rows[r], s]], -1))
        y.append(np.full(len(r), target[rows[0]]))
    x, y = torch.tensor(np.concatenate(x), dtype=torch.float32), torch.tensor(np.concatenate(y))
    mu, sd = x.mean(0), x.std(0) + 1e-4
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 128), torch.nn.ReLU(),
                              torch.nn.Linear(128, 8))
    optimizer = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(1500):
        b = torch.randint(len(x), (256,))
        loss = torch.nn.functional.cross_entropy(net((x[b] - mu) / sd), y[b])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        features = torch.tensor(np.concatenate([tokens[..., :-4], rgb], -1), dtype=torch.float32)
        p = torch.softmax(net((features - mu) / sd), -1).numpy()[np.arange(n), :, target]
    away = np.linalg.norm(board[first] - effector[first][:, None], axis=-1) > FAR
    repick = np.where(block[first] & away, p[first], -1).argmax(1)
    print(f"classifier ({len(x)} noisy token labels): the first-step pick on the goal block in "
          f"{(ids[first, repick] == goal[first]).mean():.3f} of episodes")
    label = np.zeros_like(block)
    for rows, token in zip(episodes_rows, repick, strict=True):
        near, until = static_tokens(rows, board, block, rgb, effector, token)
        label[rows[:until]] = near
        later = rows[until:]
        label[later] = block[later] & (p[later] > 0.5) & \
            (np.linalg.norm(board[later] - effector[later][:, None], axis=-1) < 0.07)
    if out is not None:
        np.save(out, label)
    labelled = label.any(1)
    print(f"  steps labelled {labelled.mean():.3f}; of the labelled tokens on the goal block "
          f"{(label & gt).sum() / label.sum():.3f}, on another block "
          f"{(label & blocks & ~gt).sum() / label.sum():.3f}; labelled steps with a goal token "
          f"{(label & gt).any(1)[labelled].mean():.3f}, with another block's "
          f"{(label & blocks & ~gt).any(1)[labelled].mean():.3f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1000,
         sys.argv[2] if len(sys.argv) > 2 else None)
