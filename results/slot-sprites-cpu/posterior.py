"""FG-ARI of a sprite run's masks read as the decoder gives them and as the mixture's posterior.

    uv run python results/slot-sprites-cpu/posterior.py \
        --run results/slot-sprites-cpu/boqsa-learned-2t/step_00015000

The model is the run's, unchanged; only how its masks are read differs
(SlotReading.posterior_sigma: 0 = the decoder's masks, > 0 = each pixel's
responsibility of each slot given the colour observed there, with a Gaussian likelihood of
that std). On frames of the training seed (to choose sigma) and of the held-out seed (to
report), beside K fixed regions.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from slot_repr.checkpoint import load_model
from slot_repr.metrics import fg_ari, region_masks
from slot_repr.modules import to_model_input
from slot_repr.sprites import SpriteConfig, make_sprites


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--frames", type=int, default=512)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    args = parser.parse_args()
    model, record = load_model(args.run)
    model.eval()
    sprites = SpriteConfig(**record["data"]["sprites"])
    seed = record["data"]["seed"]
    print(f"{args.run}: FG-ARI on {args.frames} frames per seed")
    print(f"{'sigma':>6}{'train seed':>12}{'held-out seed':>15}")
    scores = {}
    for part, s in (("train", seed), ("held-out", seed + 1)):
        frames, ids = make_sprites(args.frames, sprites, seed=s)
        x = to_model_input(torch.from_numpy(frames))
        with torch.no_grad():
            out = model(x)
        for sigma in args.sigmas:
            model.config = model.config.with_reading(posterior_sigma=sigma)
            scores[part, sigma] = fg_ari(ids, model.posterior(out, x).numpy()).mean()
        k, size = model.config.num_slots, sprites.image_size
        scores[part, "fixed"] = fg_ari(ids, np.broadcast_to(
            region_masks(k, size, size), (len(ids), k, size, size))).mean()
    for sigma in [*args.sigmas, "fixed"]:
        label = "fixed regions" if sigma == "fixed" else f"{sigma:6.2f}"
        print(f"{label:>6}{scores['train', sigma]:>12.3f}{scores['held-out', sigma]:>15.3f}")


if __name__ == "__main__":
    main()
