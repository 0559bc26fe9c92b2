"""Do a crop-trained Slot Attention model's slots bind objects on crops? (results/slot-cpu)

    uv run python results/slot-cpu/crop_binding.py --run RUN/step_N --data data/bp4-96x192

On held-out frames (the test split tools/train_repr.py holds out) and one crop of each,
drawn as in training (seeded): the best-slot IoU of every GT object in view of the crop, and
the same for K fixed regions of the crop (K = the model's slots on a crop), the trivial
partition to read it against; FG-ARI over the crop's objects for both. This is what the model
learns before any transfer to whole frames (crop_transfer.py measures that).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from heldout import heldout_frames, scored_objects

from slot_repr.checkpoint import load_model
from slot_repr.metrics import best_overlap, fg_ari, region_masks
from slot_repr.modules import crop_frames, to_model_input


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--frames", type=int, default=256)
    args = parser.parse_args()
    model, _ = load_model(args.run)
    c = model.config
    frames, segmentation, layout = heldout_frames(args.data, c.image_size, args.frames)
    image = to_model_input(torch.from_numpy(frames))
    with torch.no_grad():
        model.train()  # crops are drawn in training mode; nothing is updated
        offset = model.crop_offsets(image, torch.Generator().manual_seed(0))
        model.eval()
        crops = crop_frames(image, offset, c.training.train_crop)
        masks = torch.cat([model(crops[i:i + 32], offset[i:i + 32])["masks"][:, :c.num_slots]
                           for i in range(0, len(crops), 32)]).numpy()
    crop = c.training.train_crop
    truth = crop_frames(torch.from_numpy(segmentation)[:, None], offset, crop)[:, 0]
    truth = truth.numpy()
    regions = np.broadcast_to(region_masks(c.num_slots, *c.training.train_crop), masks.shape)
    names, ids, scored = scored_objects(layout)
    print(f"{args.run}: {len(crops)} held-out crops of {c.training.train_crop}, K={c.num_slots}")
    print(f"{'object':<18}{'slots':>8}{'fixed':>8}{'in view':>9}")
    for name, slot_iou, fixed_iou in zip(names, best_overlap(truth, masks, ids).T,
                                         best_overlap(truth, regions, ids).T, strict=True):
        seen = ~np.isnan(slot_iou)
        print(f"{name:<18}{np.nanmean(slot_iou):>8.3f}{np.nanmean(fixed_iou):>8.3f}"
              f"{int(seen.sum()):>9}")
    for label, m in (("slots", masks), ("fixed", regions)):
        ari = fg_ari(truth, m, object_ids=scored, scored_ids=scored)
        print(f"FG-ARI over blocks, rod and effector ({label}): {np.mean(ari):.3f} "
              f"({len(ari)} crops with >= 2 of them)")


if __name__ == "__main__":
    main()
