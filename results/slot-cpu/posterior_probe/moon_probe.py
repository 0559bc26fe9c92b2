"""Where the fast reading loses blocks: each block's best segment's precision and recall, and
the GT ids of the pixels it holds beyond the block.

    uv run results/slot-cpu/posterior_probe/moon_probe.py --data runs/p38/heldout-bp8-96 fast tiled

On the benchmark's held-out frames (as probe.py reads them) and the committed BlockPush8 model.
"""

from __future__ import annotations

import sys

import numpy as np
import torch
from probe import setup

from slot_repr.modules import to_model_input

BLOCKS = ("blue_moon", "red_moon", "yellow_star", "yellow_pentagon")


def best_segments(masks: np.ndarray, ids: np.ndarray, value: int) -> tuple[np.ndarray, dict]:
    """Per frame with the id in view: IoU, precision, recall of its best segment; and the
    pixels of other ids in those segments, summed over the frames."""
    rows, spill = [], {}
    for frame_masks, frame_ids in zip(masks, ids, strict=True):
        truth = frame_ids == value
        if not truth.any():
            continue
        inter = (frame_masks * truth).sum((1, 2))
        area = frame_masks.sum((1, 2))
        iou = inter / (area + truth.sum() - inter)
        s = iou.argmax()
        rows.append((iou[s], inter[s] / area[s], inter[s] / truth.sum()))
        other = frame_ids[(frame_masks[s] > 0) & ~truth]
        for u, c in zip(*np.unique(other, return_counts=True), strict=True):
            spill[int(u)] = spill.get(int(u), 0) + int(c)
    return np.array(rows), spill


def main(argv: list[str]) -> None:
    modes, _, base, frames, ids, layout = setup(argv)
    names = {i: n for n, i in layout.items()}
    for mode in modes or ["fast", "tiled"]:
        sharpen = {"posterior_sigma": 0.4} if mode == "fast" else {}
        model = type(base)(base.config.with_reading(inference=mode, read_bf16=True, **sharpen))
        model.load_state_dict(base.state_dict())
        model.eval()
        masks = np.concatenate([model.read(to_model_input(torch.from_numpy(frames[i:i + 16])))
                                ["masks"].numpy() for i in range(0, len(frames), 16)])
        for name in BLOCKS:
            rows, spill = best_segments(masks, ids, layout[name])
            top = sorted(spill.items(), key=lambda x: -x[1])[:4]
            print(f"{mode} {name}: IoU {rows[:, 0].mean():.2f} precision {rows[:, 1].mean():.2f} "
                  f"recall {rows[:, 2].mean():.2f}; other pixels a frame: "
                  + ", ".join(f"{names.get(u, u)} {c / len(rows):.1f}" for u, c in top))


if __name__ == "__main__":
    main(sys.argv[1:])
