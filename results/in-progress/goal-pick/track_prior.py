"""Offline: would a tracking prior on the goal heads cut their wrong picks? Each head's
logits plus -|token centroid - the head's attended centroid in the previous frame|^2 /
(2 sigma^2), frame after frame along the demonstrations (GT only scores).

    uv run python results/in-progress/goal-pick/track_prior.py RUN [EPISODES]
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from goal_pick import token_classes  # noqa: E402


def main(run: str, episodes: int) -> None:
    t = token_classes(run, episodes)
    log_w = np.log(np.maximum(t.weights, 1e-12))
    for sigma in (None, 8.0, 4.0, 2.0):
        parts = []
        for k in range(t.encoder.goal_heads):
            previous, right, wrong, near = None, [], [], []
            for f in range(t.n):
                if f == 0 or t.episode[f] != t.episode[f - 1]:
                    previous = None
                logits = log_w[f, k].copy()
                if sigma is not None and previous is not None:
                    logits -= ((t.yx[f] - previous) ** 2).sum(-1) / (2 * sigma ** 2)
                logits[~t.valid[f]] = -1e9
                p = np.exp(logits - logits.max())
                p /= p.sum()
                previous = (p[:, None] * t.yx[f]).sum(0)
                near.append(np.linalg.norm(previous - t.goal_centroid[f]) <= 3)
                top = t.cls[f, p.argmax()]
                right.append(top == "goal")
                wrong.append(top in ("sibling", "other"))
            parts.append(f"head {k}: top goal {np.mean(right):.3f} wrong block "
                         f"{np.mean(wrong):.3f} within 3 px {np.mean(near):.3f}")
        print(f"sigma {sigma}: " + "; ".join(parts))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 60)
