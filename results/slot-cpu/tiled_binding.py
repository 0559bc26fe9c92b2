"""A crop-trained model run on whole frames by tiling: does it bind there? (results/slot-cpu)

    uv run python results/slot-cpu/tiled_binding.py --run RUN/step_N --data data/bp4-96x192

A prototype of the "tile the frozen encoder" next step: the model sees crops of its training
size at half-crop strides over the whole frame (each with its place in the frame, as in
training); every pixel takes the argmax slot of the tile whose centre is nearest, and two
slots of overlapping tiles are one segment when their argmax regions agree on the overlap
(IoU > --merge-iou). On held-out frames: the best-segment IoU of every GT object, and FG-ARI
over the blocks, rod and effector, beside the same scores of as many fixed regions as the
frame has segments (the trivial partition with the same count).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from heldout import heldout_frames, scored_objects
from PIL import Image

from slot_repr.checkpoint import load_model
from slot_repr.metrics import best_overlap, fg_ari, region_masks
from slot_repr.modules import to_model_input
from slot_repr.slot_autoencoder import crop_frames


def tile_offsets(size: tuple[int, int], crop: tuple[int, int]) -> np.ndarray:
    """Top-left corners at half-crop strides, the last row and column flush with the edge."""
    axes = [sorted(set(list(range(0, full - c + 1, c // 2)) + [full - c]))
            for full, c in zip(size, crop, strict=True)]
    return np.array([(t, s) for t in axes[0] for s in axes[1]])


def find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def tiled_segments(model, image: torch.Tensor, merge_iou: float) -> np.ndarray:
    """``[B, H, W]`` segment ids of whole frames from the model's masks on tiles."""
    c = model.config
    (h, w), (ch, cw), k = c.image_size, c.train_crop, c.num_slots
    corners = tile_offsets((h, w), (ch, cw))
    centres = corners + np.array([ch, cw]) / 2
    ys, xs = np.mgrid[0:h, 0:w]
    top, left = corners[:, 0, None, None], corners[:, 1, None, None]
    inside = (ys[None] >= top) & (ys[None] < top + ch) & (xs[None] >= left) & (xs[None] < left + cw)
    distance = ((ys[None] - centres[:, 0, None, None]) ** 2
                + (xs[None] - centres[:, 1, None, None]) ** 2)
    owner = np.where(inside, distance, np.inf).argmin(axis=0)  # [H, W]
    offset = torch.from_numpy(corners).long()
    out = np.zeros((len(image), h, w), dtype=np.int64)
    for b in range(len(image)):
        crops = crop_frames(image[b:b + 1].expand(len(corners), -1, -1, -1), offset, (ch, cw))
        with torch.no_grad():
            labels = model(crops, offset)["masks"][:, :k].argmax(dim=1).numpy()  # [T, ch, cw]
        full = np.full((len(corners), h, w), -1)
        for t, (y, x) in enumerate(corners):
            full[t, y:y + ch, x:x + cw] = labels[t]
        parent = list(range(len(corners) * k))
        for i in range(len(corners)):
            for j in range(i + 1, len(corners)):
                both = (full[i] >= 0) & (full[j] >= 0)
                if not both.any():
                    continue
                a, bb = full[i][both], full[j][both]
                for s in np.unique(a):
                    for r in np.unique(bb[a == s]):
                        inter = np.sum((a == s) & (bb == r))
                        union = np.sum((a == s) | (bb == r))
                        if inter / union > merge_iou:
                            parent[find(parent, i * k + s)] = find(parent, j * k + r)
        label = owner * k + full[owner, ys, xs]
        roots = np.array([find(parent, v) for v in range(len(parent))])
        out[b] = np.unique(roots[label], return_inverse=True)[1].reshape(h, w)
    return out


def one_hot(segments: np.ndarray) -> np.ndarray:
    n = int(segments.max()) + 1
    return (segments[:, None] == np.arange(n)[None, :, None, None]).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--merge-iou", type=float, default=0.5)
    parser.add_argument("--png", help="write the first 6 frames beside their segments here")
    args = parser.parse_args()
    model, _ = load_model(args.run)
    model.eval()
    c = model.config
    frames, truth, layout = heldout_frames(args.data, c.image_size, args.frames)
    segments = tiled_segments(model, to_model_input(torch.from_numpy(frames)), args.merge_iou)
    counts = segments.reshape(len(segments), -1).max(axis=1) + 1
    if args.png:
        palette = np.random.default_rng(0).integers(40, 256, (int(counts.max()), 3))
        rows = [np.concatenate([f, palette[s].astype(np.uint8)], axis=1)
                for f, s in zip(frames[:6], segments[:6], strict=True)]
        Image.fromarray(np.concatenate(rows, axis=0)).save(args.png)
    masks = one_hot(segments)
    fixed = np.stack([np.pad(region_masks(int(n), *c.image_size), ((0, masks.shape[1] - n),
                                                                    (0, 0), (0, 0)))
                      for n in counts])
    names, ids, scored = scored_objects(layout)
    print(f"{args.run}: {len(frames)} held-out frames, tiles of {c.train_crop} at half strides, "
          f"K={c.num_slots} a tile; segments a frame: mean {counts.mean():.1f} "
          f"(min {counts.min()}, max {counts.max()})")
    print(f"{'object':<18}{'segments':>9}{'fixed':>8}")
    for name, iou, base in zip(names, best_overlap(truth, masks, ids).T,
                               best_overlap(truth, fixed, ids).T, strict=True):
        print(f"{name:<18}{np.nanmean(iou):>9.3f}{np.nanmean(base):>8.3f}")
    for label, m in (("segments", masks), ("fixed", fixed)):
        ari = fg_ari(truth, m, object_ids=scored, scored_ids=scored)
        print(f"FG-ARI over blocks, rod and effector ({label}): {np.mean(ari):.3f}")


if __name__ == "__main__":
    main()
