"""Held-out frames beside the segments a Slot Attention encoder reads in them (results/slot-cpu).

    uv run python results/slot-cpu/segments_grid.py --run results/slot-cpu/bp4 \
        --data data/bp4-96x192 --out results/slot-cpu/bp4/segments.png

Each row: a frame, its segments in random colours (argmax of the masks as the encoder's
config reads them: whole or tiled, decoder masks or posterior), and the frame with segment
borders drawn in white.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from heldout import heldout_frames
from PIL import Image

from slot_repr.checkpoint import load_encoder
from slot_repr.modules import to_model_input


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--frames", type=int, default=6)
    args = parser.parse_args()
    model = load_encoder(args.run)
    frames, _, _ = heldout_frames(args.data, model.config.image_size, args.frames)
    with torch.no_grad():
        segments = model.masks(to_model_input(torch.from_numpy(frames))).argmax(dim=1).numpy()
    palette = np.random.default_rng(0).integers(40, 256, (int(segments.max()) + 1, 3))
    rows = []
    for frame, seg in zip(frames, segments, strict=True):
        edge = np.zeros(seg.shape, bool)
        edge[:-1] |= seg[:-1] != seg[1:]
        edge[:, :-1] |= seg[:, :-1] != seg[:, 1:]
        outlined = frame.copy()
        outlined[edge] = 255
        rows.append(np.concatenate([frame, palette[seg].astype(np.uint8), outlined], axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out)
    print(f"wrote {args.out}: {len(frames)} held-out frames, {segments.max() + 1} segments at most")


if __name__ == "__main__":
    main()
