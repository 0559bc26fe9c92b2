"""GT diagnostic: which segment each goal head of a slot-tokens policy picks, frame by frame.

On the demonstration steps of the first EPISODES episodes of data/bp8-64x128 (the tokens of
its feature cache, as the policy trained on them), each token is labelled by the GT segment
id under its centroid (the majority of the 3x3 pixels around it that are not background when
the centre pixel is: slots4robots.goal_labels.token_ids, the rule the --goal-pick-labels gt
row trains on). Per head: the attention mass on the goal block's tokens, on its
same-colour sibling's, other blocks', the rod's, the effector's (and arm's) and the
background's; the same for the head's top token; the attention-weighted centroid's distance
to the goal block's GT mask centroid (px) and the lengths of the runs of frames where it is
more than 3 px off. GT only scores; the policy reads what it was trained on.

    uv run python results/in-progress/goal-pick/goal_pick.py RUN [EPISODES] > OUT.json
"""
import json
import sys
from types import SimpleNamespace

import numpy as np
import torch

from ibc_policy.inputs import stack_inputs, with_glimpses
from ibc_policy.tokens import TokenEncoder
from push_env.data import open_demos
from slots4robots.goal_labels import token_ids
from slots4robots.inputs import find_encoding, load_predictor, policy_data

DATA = "data/bp8-64x128"
CLASSES = ("goal", "sibling", "other", "rod", "effector", "bg")


def token_classes(run: str, episodes: int) -> SimpleNamespace:
    """The policy's attention and each token's GT class on the first ``episodes`` episodes."""
    policy, _, _, _, features = load_predictor(run)
    config = policy.config
    ds = open_demos(DATA).select(first=1000)
    data, _ = policy_data(ds, config, features, find_encoding(run))
    sub = ds.select(first=episodes)
    frame_episode, frame_step = sub.frame_index()
    steps = np.r_[frame_step[1:] != 0, False]  # each episode's last frame has no action
    segs, episode = sub.segmentations()[steps], frame_episode[steps]
    n, (h, w) = len(segs), segs.shape[1:]
    encoder = next(m for m in policy.modules() if isinstance(m, TokenEncoder))
    hist = data.histories(np.arange(n), config.keys, config.history)
    x = stack_inputs(hist, config)
    raw = hist[config.tokens.key].float()[:, -1]  # [n, S, F]: centroids (y, x) in [0, 1]
    normalised = policy.normalizer.inputs(x)
    with torch.no_grad():
        weights = torch.cat([encoder.attention(normalised.tokens[i:i + 512],
                                               normalised.target[i:i + 512])[0][:, -1].float()
                             for i in range(0, n, 512)]).numpy()  # [n, heads, S]
    target = x.target.numpy()
    yx = raw[..., -4:-2].numpy() * np.array([h, w]) - 0.5  # pixel indices
    valid = raw[..., -1].numpy() > 0.5
    labels = np.maximum(token_ids(raw.numpy(), segs), 0)  # padding: 0, masked as "pad" below
    ids, names = ds.segmentation_ids, ds.block_names
    colour = [name.split("_")[0] for name in names]
    goal = np.array([ids[names[t]] for t in target])
    sibling = np.array([ids[next(m for m in names if m != names[t] and m.startswith(colour[t]))]
                        for t in target])
    blocks = [ids[name] for name in names]
    cls = np.full(labels.shape, "bg", object)
    cls[np.isin(labels, blocks)] = "other"
    cls[labels == sibling[:, None]] = "sibling"
    cls[labels == goal[:, None]] = "goal"
    cls[labels == ids["rod"]] = "rod"
    cls[np.isin(labels, [ids["effector"], ids["arm"]])] = "effector"
    cls[~valid] = "pad"
    goal_centroid = np.stack([np.argwhere(segs[f] == goal[f]).mean(0) if (segs[f] == goal[f]).any()
                              else np.full(2, np.nan) for f in range(n)])
    return SimpleNamespace(policy=policy, encoder=encoder, weights=weights, cls=cls,
                           labels=labels, valid=valid, yx=yx, raw=raw, target=target,
                           episode=episode, goal_centroid=goal_centroid, names=names,
                           blocks=blocks, sub=sub, steps=steps, n=n)


def patches(t: SimpleNamespace, side: int) -> torch.Tensor:
    """The frame's ``side x side`` patch at every token ``[n, S, 3, side, side]`` in [0, 1],
    as ``--network.glimpse`` cuts it (``ibc_policy.inputs.with_glimpses``)."""
    frames = torch.from_numpy(t.sub.frames()[t.steps])[:, None]
    cut = with_glimpses(t.raw[:, None], frames, side)[:, 0]
    width = t.raw.shape[-1] - 4
    return cut[..., width:width + 3 * side * side].reshape(*cut.shape[:2], 3, side, side)


def miss_runs(miss: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive missed frames within each episode."""
    runs, current = [], 0
    for f in range(len(miss)):
        if f and episode[f] != episode[f - 1] and current:
            runs.append(current)
            current = 0
        if miss[f]:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    return np.array(runs + [current] * (current > 0), int)


def main(run: str, episodes: int) -> dict:
    t = token_classes(run, episodes)
    rows = np.arange(t.n)
    out = {"run": run, "episodes": episodes, "frames": t.n,
           "frames_with_a_goal_token": float(((t.cls == "goal") & t.valid).any(1).mean()),
           "heads": []}
    for k in range(t.weights.shape[1]):
        w = t.weights[:, k]
        top = t.cls[rows, w.argmax(1)]
        distance = np.linalg.norm((w[..., None] * t.yx).sum(1) - t.goal_centroid, axis=1)
        runs = miss_runs(distance > 3, t.episode)
        out["heads"].append({
            "head": k, "goal_head": k < t.encoder.goal_heads,
            "mass": {c: round(float((w * (t.cls == c)).sum(1).mean()), 4) for c in CLASSES},
            "top_token": {c: round(float((top == c).mean()), 4) for c in CLASSES},
            "centroid_error_px_median": round(float(np.nanmedian(distance)), 2),
            "within_3px": round(float(np.nanmean(distance <= 3)), 4),
            "miss_runs": {"count": len(runs),
                          "mean": round(float(runs.mean()), 2) if len(runs) else 0,
                          "share_of_missed_frames_in_runs_of_5_or_more":
                              round(float(runs[runs >= 5].sum() / max(runs.sum(), 1)), 3)}})
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 60), indent=1))
