"""GT diagnostic: how well could a goal query pick the goal block if it were taught the pick
itself? A per-target query over each frame's tokens (an MLP of the slot vector, centroid and
area, and optionally a CNN of the 9 x 9 patch at the token) trained with a cross-entropy on
the GT goal token (the goal block's largest token) of the first 70% of EPISODES episodes;
scored on the rest: how often the top token is on the goal block, and a wrong block.

    uv run python results/in-progress/goal-pick/supervised_pick.py [EPISODES [RUN]]   # RUN: whose
        reading (feature cache) to read; default the ego slot-tokens row
"""
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))
from goal_pick import patches, token_classes  # noqa: E402
from identity_probe import PATCH, RUN  # noqa: E402


class Query(nn.Module):
    def __init__(self, values: int, patch: bool, targets: int = 8, width: int = 128):
        super().__init__()
        self.cnn = nn.Sequential(nn.Conv2d(3, 32, 3, 2), nn.ReLU(), nn.Flatten(),
                                 nn.Linear(32 * 4 * 4, 32), nn.ReLU()) if patch else None
        self.embed = nn.Sequential(nn.Linear(values + 32 * patch, width), nn.ReLU(),
                                   nn.Linear(width, width), nn.ReLU(), nn.Linear(width, 32))
        self.query = nn.Embedding(targets, 32)

    def forward(self, values, patches, valid, target):
        if self.cnn is not None:
            f, s = values.shape[:2]
            values = torch.cat([values, self.cnn(patches.flatten(0, 1)).view(f, s, -1)], -1)
        logits = torch.einsum("fsd,fd->fs", self.embed(values), self.query(target))
        return logits.masked_fill(~valid, -1e4)


def main(episodes: int, run: str = RUN) -> None:
    torch.set_num_threads(1)
    t = token_classes(run, episodes)
    goal = (t.cls == "goal") & t.valid
    area = np.where(goal, t.raw[..., -2].numpy(), -1.0)
    has_goal = goal.any(1)
    label = torch.from_numpy(area.argmax(1))
    values = t.raw[..., :-1].clone()
    values = (values - values[torch.from_numpy(t.valid)].mean(0)) / (
        values[torch.from_numpy(t.valid)].std(0) + 1e-3)
    cut = patches(t, PATCH)
    valid, target = torch.from_numpy(t.valid), torch.from_numpy(t.target)
    held_out = t.episode >= np.quantile(np.unique(t.episode), 0.7)
    train_rows = np.flatnonzero(~held_out & has_goal)
    for patch in (False, True):
        torch.manual_seed(0)
        rng = np.random.default_rng(0)
        model = Query(values.shape[-1], patch)
        optimiser = torch.optim.Adam(model.parameters(), 1e-3)
        for _ in range(3000):
            b = rng.choice(train_rows, 64)
            loss = nn.functional.cross_entropy(
                model(values[b], cut[b], valid[b], target[b]), label[b])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        rows = np.flatnonzero(held_out)
        with torch.no_grad():
            top = torch.cat([model(values[r], cut[r], valid[r], target[r]).argmax(1)
                             for r in np.array_split(rows, max(1, len(rows) // 256))]).numpy()
        picked = t.cls[rows, top]
        print(f"{'slot vector + 9x9 patch' if patch else 'slot vector'}: top token on the goal "
              f"block {np.mean(picked == 'goal'):.3f}, a wrong block "
              f"{np.isin(picked, ['sibling', 'other']).mean():.3f} of {len(rows)} held-out steps "
              f"({has_goal[rows].mean():.3f} of them with a goal-block token)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 250, *sys.argv[2:3])
