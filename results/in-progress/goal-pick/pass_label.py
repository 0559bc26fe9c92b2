"""Prototype of a self-supervised goal label, scored against GT: the goal block is the
frame-0 token (farther than FAR from the effector then) whose spot the effector later passes
within THROUGH of; of several, the closest pass (`closest`) or the first (`earliest`). Each
step before the effector comes within CONTACT of that spot is labelled with the token
nearest the spot (within STAY). Only the effector's proprioception and the tokens are read;
GT classes (goal_pick.token_classes) only score the labels.

    uv run python results/in-progress/goal-pick/pass_label.py RUN EPISODES \
        [FAR THROUGH STAY CONTACT closest|earliest]      # metres; 0.06 0.015 0.01 0.045 closest
"""
import sys
from pathlib import Path

import numpy as np

from push_env.observations import demo_observations

sys.path.insert(0, str(Path(__file__).parent))
from goal_pick import token_classes  # noqa: E402


def main(run: str, episodes: int, far: float, through: float, stay: float, contact: float,
         rule: str) -> None:
    t = token_classes(run, episodes)
    homography = np.array(t.policy.config.tokens.board_from_image).reshape(3, 3)
    yx = t.raw[..., -4:-2].numpy().astype(np.float64)
    board = np.concatenate([yx, np.ones_like(yx[..., :1])], -1) @ homography.T
    board = board[..., :2] / board[..., 2:]
    effector = demo_observations(t.sub, ["effector_translation"])["effector_translation"]
    labels, picks = np.full(t.n, -1), []
    for e in np.unique(t.episode):
        rows = np.flatnonzero(t.episode == e)
        v = np.flatnonzero(t.valid[rows[0]])
        spots = board[rows[0], v]
        d = np.linalg.norm(effector[rows][:, None] - spots[None], axis=-1)  # [T, tokens]
        candidates = np.flatnonzero((d[0] > far) & (d[1:].min(0) < through))
        if not len(candidates):
            continue
        score = d[1:].min(0) if rule == "closest" else d[1:].argmin(0)
        g = candidates[np.argmin(score[candidates])]
        picks.append(t.cls[rows[0], v[g]])
        reached = np.flatnonzero(d[:, g] < contact)
        for r in rows[:reached[0] if len(reached) else len(rows)]:
            w = np.flatnonzero(t.valid[r])
            gap = np.linalg.norm(board[r, w] - spots[g], axis=-1)
            if gap.min() < stay:
                labels[r] = w[gap.argmin()]
    labelled = labels >= 0
    right = labelled & (t.cls[np.arange(t.n), np.maximum(labels, 0)] == "goal")
    print(f"{rule}: a pick in {len(picks)} of {len(np.unique(t.episode))} episodes, its GT class "
          f"{dict(sorted({c: picks.count(c) for c in set(picks)}.items()))}; labelled "
          f"{labelled.mean():.3f} of steps, {right.sum() / max(labelled.sum(), 1):.3f} of them "
          f"right")


if __name__ == "__main__":
    a = sys.argv[1:]
    numbers = [float(x) for x in a[2:6]] if len(a) >= 6 else [0.06, 0.015, 0.01, 0.045]
    main(a[0], int(a[1]), *numbers, a[6] if len(a) > 6 else "closest")
