"""GT diagnostic: how the slot-tokens reading cuts the blocks of BlockPush8 frames.

Frames of the first EPISODES episodes of data/bp8-64x128 (every STRIDE-th frame) are read as
the slot-tokens policies read them (fast, posterior 0.4, 64 segments, at the model's 96x192);
each segment is labelled by the GT id under most of its pixels. Per visible block: how many
segments it is cut into (a fragment: >= 3 px, mostly on the block), the share of the block its
largest fragment covers, and the share of blocks no segment is mostly on (lost: merged into
another object's segment). Then the same after merging neighbouring segments of similar mean
colour (``colour_merge``, no GT), at several thresholds. GT only scores.

    uv run python results/in-progress/token-set/fragments.py [EPISODES STRIDE MERGE_COLOUR
        MERGE_IOU]   # MERGE_COLOUR: none or a distance (SlotReading.tile_merge_colour)
"""
import sys

import numpy as np
import torch

from push_env.data import open_demos
from slot_repr import load_encoder, with_reading
from slot_repr.encoding import resize_frames
from slot_repr.modules import to_model_input
from slots4robots.inputs import READINGS

ENCODER = "results/slot-cpu/bp8"


def colour_merge(segment: np.ndarray, image: np.ndarray, threshold: float) -> np.ndarray:
    """Segment ids ``[H, W]`` with 4-neighbouring segments whose mean colours (``image [H, W,
    3]`` in [0, 1]) are closer than ``threshold`` (Euclidean) joined, transitively."""
    n = segment.max() + 1
    flat = segment.ravel()
    mean = np.stack([np.bincount(flat, image[..., c].ravel(), n) for c in range(3)], 1)
    mean /= np.maximum(np.bincount(flat, minlength=n), 1)[:, None]
    pairs = np.concatenate([np.stack([segment[:, :-1].ravel(), segment[:, 1:].ravel()], 1),
                            np.stack([segment[:-1].ravel(), segment[1:].ravel()], 1)])
    pairs = np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)
    close = np.linalg.norm(mean[pairs[:, 0]] - mean[pairs[:, 1]], axis=1) < threshold
    root = np.arange(n)
    for a, b in pairs[close]:
        ra, rb = root[a], root[b]
        while root[ra] != ra:
            ra = root[ra]
        while root[rb] != rb:
            rb = root[rb]
        root[max(ra, rb)] = min(ra, rb)
    for i in range(n):
        r = i
        while root[r] != r:
            r = root[r]
        root[i] = r
    return np.unique(root, return_inverse=True)[1][segment]


def score(segment: np.ndarray, gt: np.ndarray, blocks: list[int]) -> dict[str, list]:
    n, m = segment.max() + 1, gt.max() + 1
    joint = np.bincount(segment.ravel() * m + gt.ravel(), minlength=n * m).reshape(n, m)
    majority = joint.argmax(1)
    size = joint.sum(1)
    out = {"fragments": [], "coverage": [], "lost": [], "segments": [n]}
    for b in blocks:
        area = joint[:, b].sum()
        if area < 10:
            continue
        mine = (majority == b) & (size >= 3)
        out["lost"].append(not mine.any())
        out["fragments"].append(int(mine.sum()))
        out["coverage"].append(joint[mine, b].max() / area if mine.any() else 0.0)
    return out


def reader(merge_colour: float | None, merge_iou: float = 0.5):
    """The slot-tokens policies' reading (64 segments) with these merge settings."""
    return with_reading(load_encoder(ENCODER), {
        **READINGS["slot-tokens"], "tile_segments": 64, "tile_merge_iou": merge_iou,
        "tile_merge_colour": merge_colour}).eval()


def main(episodes: int, stride: int, merge_colour: float | None, merge_iou: float) -> None:
    torch.set_num_threads(2)
    ds = open_demos("data/bp8-64x128").select(first=episodes)
    model = reader(merge_colour, merge_iou)
    size = tuple(model.config.image_size)
    frames = ds.frames()[::stride]
    gts = resize_frames(ds.segmentations()[::stride], size, nearest=True)
    blocks = [ds.segmentation_ids[name] for name in ds.block_names]
    thresholds = (0.0, 0.05, 0.1)
    totals = {t: {} for t in thresholds}
    for start in range(0, len(frames), 16):
        rgb = resize_frames(frames[start:start + 16], size)
        with torch.no_grad():
            masks = model.read(to_model_input(torch.from_numpy(rgb)))["masks"]
        for seg, image, gt in zip(masks.argmax(1).numpy(), rgb / 255.0, gts[start:start + 16],
                                  strict=True):
            for t in thresholds:
                merged = colour_merge(seg, image, t) if t > 0 else seg
                for key, values in score(merged, gt, blocks).items():
                    totals[t].setdefault(key, []).extend(values)
    print(f"{len(frames)} frames of {episodes} episodes, tile merge at IoU {merge_iou}, "
          f"colour gate {merge_colour}")
    for t, v in totals.items():
        f = np.array(v["fragments"])
        print(f"colour merge {t:.2f}: segments/frame {np.mean(v['segments']):.1f}, "
              f"fragments/block {f.mean():.2f} (1: {np.mean(f == 1):.3f}, >=3: "
              f"{np.mean(f >= 3):.3f}), largest fragment covers {np.mean(v['coverage']):.3f}, "
              f"lost {np.mean(v['lost']):.3f} of {len(f)} blocks")




def lost_owners(episodes: int = 8, stride: int = 4, merge_colour: float | None = None) -> None:
    """Where the lost blocks' pixels went: the GT majority of the segment holding most of them."""
    ds = open_demos("data/bp8-64x128").select(first=episodes)
    model = reader(merge_colour)
    size = tuple(model.config.image_size)
    frames = ds.frames()[::stride]
    gts = resize_frames(ds.segmentations()[::stride], size, nearest=True)
    blocks = [ds.segmentation_ids[name] for name in ds.block_names]
    owners, areas, shares = [], [], []
    for start in range(0, len(frames), 16):
        rgb = resize_frames(frames[start:start + 16], size)
        with torch.no_grad():
            seg = model.read(to_model_input(torch.from_numpy(rgb)))["masks"].argmax(1).numpy()
        for s, gt in zip(seg, gts[start:start + 16], strict=True):
            n, m = s.max() + 1, 12
            joint = np.bincount(s.ravel() * m + gt.ravel(), minlength=n * m).reshape(n, m)
            for b in blocks:
                if joint[:, b].sum() < 10:
                    continue
                if ((joint.argmax(1) == b) & (joint.sum(1) >= 3)).any():
                    continue
                holder = joint[:, b].argmax()
                owners.append(int(joint[holder].argmax()))
                areas.append(int(joint[:, b].sum()))
                shares.append(joint[holder, b] / joint[holder].sum())
    print("lost blocks' holder majority id counts:", np.bincount(owners, minlength=12))
    print("their area px (96x192): median", np.median(areas), "share of holder", np.median(shares))


if __name__ == "__main__":
    args = sys.argv[1:] + ["8", "4", "none", "0.5"][len(sys.argv) - 1:]
    main(int(args[0]), int(args[1]), None if args[2] == "none" else float(args[2]),
         float(args[3]))
