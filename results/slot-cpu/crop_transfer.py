"""Does a crop-trained Slot Attention model transfer to whole frames? (results/slot-cpu)

    uv run python results/slot-cpu/crop_transfer.py --run RUN/step_N --data data/bp4-96x192

On 16 held-out frames and one crop of each (drawn as in training), the reconstruction MSE of
the crops from slots computed on the crops, from slots computed on the whole frames (decoded
at the crops' place), and of the whole frames from their own slots. The first is what the
training loss sees; the others, what a frozen encoder gives its users.
"""

from __future__ import annotations

import argparse

import torch

from push_env.data import open_demos
from slot_repr.checkpoint import load_model
from slot_repr.modules import crop_frames, to_model_input


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--data", required=True)
    args = parser.parse_args()
    model, _ = load_model(args.run)
    model.eval()
    c = model.config
    test = open_demos(args.data).split(test_fraction=0.1).test
    x = to_model_input(torch.from_numpy(test.frames()[::40][:16]))

    with torch.no_grad():
        offset = model.crop_offsets(x, torch.Generator().manual_seed(0))
        crops = crop_frames(x, offset, c.training.train_crop)
        whole = model.bind(x)[0]

        def recon(slots, at=None):
            return model.decode(slots, at, None if at is None else c.training.train_crop)["recon"]

        rows = {"crop slots -> crops": recon(model.bind(crops, offset)[0], offset) - crops,
                "whole-frame slots -> crops": recon(whole, offset) - crops,
                "whole-frame slots -> whole frames": recon(whole) - x}
    for name, error in rows.items():
        print(f"{name:36s} MSE {float(error.pow(2).mean()):.4f}")
    print(f"{'mean frame -> whole frames':36s} MSE "
          f"{float((x - x.mean(0, keepdim=True)).pow(2).mean()):.4f}")


if __name__ == "__main__":
    main()
