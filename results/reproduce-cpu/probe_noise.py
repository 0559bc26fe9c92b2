"""How much the 8-block slot-matched PCK moves with the probe's seed and the thread count.

    uv run results/reproduce-cpu/probe_noise.py DATA ENCODER [--seeds 0 1 2 3 4]

The cpu preset's localization stage (one torch thread a worker) read 85.4 mean PCK where
results/localization-cpu/tiled-96x192 (two threads) read 86.0 with byte-identical encoder
weights. This encodes the frames once at each thread count and fits the probe of that study
(slot-matched, MLP 2 x 256, 2000 steps, frame stride 12) at several seeds, printing one line
per (threads, seed) and the spread, so the gap can be set beside the noise.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from push_env.data import open_demos
from push_env.geometry import BOARD_DEPTH
from slot_repr.localization import ProbeConfig
from slot_repr.probe_study import probe_data, probe_one, representation_inputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("encoder")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    probed = probe_data(open_demos(args.data).split(0.1, 0.1), frame_stride=12)
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        t0 = time.perf_counter()
        kind, inputs = representation_inputs("slot-matched", probed, args.encoder, {})
        encode_s = time.perf_counter() - t0
        for seed in args.seeds:
            config = ProbeConfig(hidden=256, layers=2, steps=2000, batch_size=256,
                                 eval_every=200, seed=seed)
            pck = probe_one(kind, inputs, probed, config, 0.1 * BOARD_DEPTH)["pck"]["mean"]
            rows.append({"threads": threads, "seed": seed, "mean_pck": round(pck, 2)})
            print(json.dumps({**rows[-1], "encode_s": round(encode_s)}), flush=True)
    for threads in args.threads:
        values = np.array([r["mean_pck"] for r in rows if r["threads"] == threads])
        print(f"threads {threads}: mean {values.mean():.2f}, std {values.std(ddof=1):.2f}, "
              f"range {values.min():.1f}-{values.max():.1f} over seeds {args.seeds}")


if __name__ == "__main__":
    main()
