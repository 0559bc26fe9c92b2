"""GT diagnostic: can a token tell which block it is? Probes trained on the GT block id of the
tokens of the first EPISODES demonstration episodes (70% of them; scored on the rest): a
linear layer and an MLP on the slot vector, and a small CNN on the frame's 9 x 9 patch at the
token's centroid (what ``--network.glimpse 9`` hands the policy). Prints the held-out
accuracy on the block id and on its colour, on all block tokens and on each block's largest
token of a frame (the one a goal head should pick).

    uv run python results/in-progress/goal-pick/identity_probe.py [EPISODES [RUN]]   # RUN: whose
        reading (feature cache) to read; default the ego slot-tokens row
"""
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))
from goal_pick import patches, token_classes  # noqa: E402

RUN = "results/policies-cpu/bp8/slot-tokens-ego-n1000-s0"  # its reading (the cache); any run
PATCH = 9


def fit(net: nn.Module, x: torch.Tensor, y: torch.Tensor, train: np.ndarray,
        steps: int = 4000) -> torch.Tensor:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    optimiser = torch.optim.Adam(net.parameters(), 1e-3)
    rows = np.flatnonzero(train)
    for _ in range(steps):
        b = rng.choice(rows, 256)
        loss = nn.functional.cross_entropy(net(x[b]), y[b])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        return torch.cat([net(x[i:i + 4096]).argmax(1) for i in range(0, len(x), 4096)])


def main(episodes: int, run: str = RUN) -> None:
    torch.set_num_threads(1)
    t = token_classes(run, episodes)
    f, s = np.nonzero(np.isin(t.labels, t.blocks) & t.valid)
    y = torch.from_numpy(t.labels[f, s] - t.blocks[0])
    held_out = t.episode[f] >= np.quantile(np.unique(t.episode), 0.7)
    area = t.raw[..., -2].numpy()[f, s]
    key = f * 100 + y.numpy()
    order = np.lexsort((-area, key))
    main_token = np.zeros(len(y), bool)
    main_token[order[np.r_[True, key[order][1:] != key[order][:-1]]]] = True
    slot = torch.from_numpy(t.raw[..., :-4].numpy()[f, s])
    patch = patches(t, PATCH)[torch.from_numpy(f), torch.from_numpy(s)]
    colours = len(t.blocks) // 2  # blocks k and k + 4 share a colour (BlockPush8's order)
    probes = {
        "slot vector, linear": (slot, nn.Linear(slot.shape[1], 8)),
        "slot vector, MLP 128": (slot, nn.Sequential(nn.Linear(slot.shape[1], 128), nn.ReLU(),
                                                     nn.Linear(128, 8))),
        f"{PATCH}x{PATCH} patch, CNN": (patch, nn.Sequential(
            nn.Conv2d(3, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 32, 3, padding=1),
            nn.ReLU(), nn.Flatten(), nn.Linear(32 * PATCH * PATCH, 128), nn.ReLU(),
            nn.Linear(128, 8))),
    }
    for name, (x, net) in probes.items():
        x = (x - x[~held_out].mean(0)) / (x[~held_out].std(0) + 1e-3)
        p = fit(net, x, y, ~held_out)
        right = (p == y).numpy()
        colour = ((p % colours) == (y % colours)).numpy()
        print(f"{name}: block id {right[held_out].mean():.3f} (each block's largest token "
              f"{right[held_out & main_token].mean():.3f}), colour {colour[held_out].mean():.3f}"
              f" on {held_out.sum()} held-out tokens")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 250, *sys.argv[2:3])
