"""GT diagnostic: is the rod (the goal) a token of its own in the slot-tokens reading, and do
the policies fail where it is not?

A frame is read as the slot-tokens policies read it (fast, posterior 0.4, 64 segments, the
colour gate 0.15, at the model's 96x192); each segment is labelled by the GT id under most of
its pixels. For the rod: whether some segment is mostly rod (else it is lost: its pixels sit
in another object's segment, and whose), the share of the rod in its largest such segment,
and that segment's centroid distance (px at 96x192) from the rod's GT centroid; the blocks'
centroid distances beside it.

    uv run python results/in-progress/token-set/rod.py demos [EPISODES]
        # the first frames of data/bp8-64x128's first EPISODES episodes
    uv run python results/in-progress/token-set/rod.py eval RESULTS.json [RESULTS.json ...]
        # the first frame of each evaluation configuration (the env reset with its seed),
        # and each evaluation's success split by how the rod was read

GT only scores.
"""
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import push_env  # noqa: F401  (registers the envs)
from push_env.data import open_demos
from slot_repr.encoding import resize_frames
from slot_repr.modules import to_model_input

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from fragments import reader  # noqa: E402

FAR = 3.0  # px at 96x192: about 1 cm on the board


def centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([ys.mean(), xs.mean()])


def read_rod(frames: np.ndarray, gts: np.ndarray, ids: dict[str, int], blocks: list[str]):
    """Per frame: (rod lost, rod centroid error px (inf when lost), its largest segment's
    share of the rod, the holder's name when lost), and every visible block's error."""
    model = reader(0.15)
    size = tuple(model.config.image_size)
    gts = resize_frames(gts, size, nearest=True)
    names = {v: k for k, v in ids.items()}
    rod, per_frame, block_errors = ids["rod"], [], []
    for start in range(0, len(frames), 16):
        rgb = resize_frames(frames[start:start + 16], size)
        with torch.no_grad():
            seg = model.read(to_model_input(torch.from_numpy(rgb)))["masks"].argmax(1).numpy()
        for s, gt in zip(seg, gts[start:start + 16], strict=True):
            n, m = s.max() + 1, len(ids)
            joint = np.bincount(s.ravel() * m + gt.ravel(), minlength=n * m).reshape(n, m)
            majority = joint.argmax(1)
            for obj in [rod] + [ids[b] for b in blocks]:
                area = joint[:, obj].sum()
                if area < 5:
                    if obj == rod:
                        per_frame.append(None)
                    continue
                mine = np.flatnonzero((majority == obj) & (joint.sum(1) >= 3))
                if mine.size == 0:
                    if obj == rod:
                        holder = names[int(joint[joint[:, obj].argmax()].argmax())]
                        per_frame.append((True, np.inf, 0.0, holder))
                    continue
                best = mine[joint[mine, obj].argmax()]
                error = float(np.linalg.norm(centroid(s == best) - centroid(gt == obj)))
                if obj == rod:
                    per_frame.append((False, error, joint[best, obj] / area, None))
                else:
                    block_errors.append(error)
    return per_frame, np.array(block_errors)


def report(per_frame, block_errors) -> None:
    seen = [r for r in per_frame if r is not None]
    lost = np.array([r[0] for r in seen])
    holders = [r[3] for r in seen if r[0]]
    found = np.array([r[1] for r in seen if not r[0]])
    print(f"{len(seen)} frames with the rod in view (of {len(per_frame)})")
    names, counts = np.unique(holders, return_counts=True)
    held = {str(k): int(v) for k, v in zip(names, counts, strict=True)}
    print(f"rod lost (no segment mostly rod): {lost.mean():.3f}; its pixels held by {held}")
    print(f"rod found: its largest segment covers {np.mean([r[2] for r in seen if not r[0]]):.3f}"
          f" of it; centroid error px median {np.median(found):.2f}, 90th pct "
          f"{np.percentile(found, 90):.2f}, > {FAR:g} px {np.mean(found > FAR):.3f}")
    print(f"blocks: centroid error px median {np.median(block_errors):.2f}, 90th pct "
          f"{np.percentile(block_errors, 90):.2f}, > {FAR:g} px "
          f"{np.mean(block_errors > FAR):.3f}")


def demos(episodes: int) -> None:
    ds = open_demos("data/bp8-64x128").select(first=episodes)
    episode, _ = ds.frame_index()
    starts = np.flatnonzero(np.r_[True, np.diff(episode) != 0])
    print(f"first frames of {episodes} episodes of data/bp8-64x128")
    report(*read_rod(ds.frames()[starts], ds.segmentations()[starts], ds.segmentation_ids,
                     list(ds.block_names)))


def evaluations(paths: list[str]) -> None:
    runs = [json.loads(Path(p).read_text())["episodes"] for p in paths]
    seeds = [e["seed"] for e in runs[0]]
    env = gym.make("BlockPush8-v0", image_size=(64, 128), segmentation=True)
    frames, gts = [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        frames.append(obs["rgb"])
        gts.append(info["segmentation"])
    base = env.unwrapped
    per_frame, block_errors = read_rod(np.stack(frames), np.stack(gts), base.segmentation_ids,
                                       list(base.block_names))
    print(f"first frames of the {len(seeds)} configurations of {paths[0]}")
    report(per_frame, block_errors)
    kind = ["lost" if r is not None and r[0] else "far" if r is not None and r[1] > FAR
            else "near" if r is not None else "out of view" for r in per_frame]
    for path, episodes in zip(paths, runs, strict=True):
        by = {seed: e["success"] for seed, e in ((e["seed"], e) for e in episodes)}
        parts = []
        for k in ("near", "far", "lost", "out of view"):
            wins = [by[s] for s, kk in zip(seeds, kind, strict=True) if kk == k]
            if wins:
                parts.append(f"rod {k}: {np.mean(wins):.1%} of {len(wins)}")
        print(f"{path}: " + "; ".join(parts))


if __name__ == "__main__":
    if sys.argv[1] == "demos":
        demos(int(sys.argv[2]) if len(sys.argv) > 2 else 200)
    else:
        evaluations(sys.argv[2:])
