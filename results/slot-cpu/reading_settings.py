"""Binding of one crop-trained model under several reading settings, on held-out frames.

    uv run python results/slot-cpu/reading_settings.py --run RUN --data DATA \\
        posterior_sigma=0.4 posterior_sigma=0.4,tile_merge_colour=0.15

Each argument is a set of slot_repr.SlotReading fields (k=v, comma-separated) applied on top
of ``inference fast`` and ``read_bf16``; it prints FG-ARI (blocks, rod, effector) and every
block's best-segment IoU on 64 evenly spaced frames of DATA (a dataset with GT segmentation
at the model's size, e.g. collect_demos.py ... --seed 10000 --segmentation).
"""

import argparse
import ast
from pathlib import Path

import numpy as np
import torch

from push_env.data import open_demos
from slot_repr.checkpoint import load_encoder
from slot_repr.metrics import binding

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--run", type=Path, required=True)
parser.add_argument("--data", type=Path, required=True)
parser.add_argument("--frames", type=int, default=64)
parser.add_argument("settings", nargs="+")
args = parser.parse_args()
torch.set_num_threads(1)
ds = open_demos(args.data)
frames, ids = ds.frames(), ds.segmentations()
pick = np.linspace(0, len(frames) - 1, args.frames).astype(int)
frames, ids = frames[pick], ids[pick]
layout = ds.segmentation_ids
names = list(layout)
blocks = [i for i, n in enumerate(names) if n not in ("background", "arm", "rod", "effector")]
scored = [layout[n] for n in names if n not in ("background", "arm")]
base = load_encoder(args.run).eval()
for spec in args.settings:
    fields = {k: ast.literal_eval(v) for k, v in (p.split("=") for p in spec.split(","))}
    model = type(base)(base.config.with_reading(inference="fast", read_bf16=True, **fields))
    model.load_state_dict(base.state_dict())
    s = binding(model.eval(), frames, ids, list(layout.values()), ari_ids=scored)
    per = " ".join(f"{names[i]} {s['masks'][i]:.2f}" for i in blocks)
    print(f"{spec}: FG-ARI {s['fg_ari']:.3f}, blocks' IoU min {np.nanmin(s['masks'][blocks]):.2f} "
          f"mean {np.nanmean(s['masks'][blocks]):.2f} ({per})", flush=True)
