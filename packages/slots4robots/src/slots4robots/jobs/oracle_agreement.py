"""How a learned policy's actions compare with the demonstrator's in the states the policy
itself reaches, a diagnostic of why its episodes fail (it reads the GT state through the
oracle: never a row of a results table).

Each step of an episode the scripted oracle is asked what it would do in the same state
(it plans from ``info``, as when it demonstrated), and the policy's action is compared with
that one: the cosine between them, the ratio of their lengths, and whether the policy
reversed its own previous step (a cosine below -0.5 between its consecutive actions: the
set-point swinging back and forth). Episodes are the evaluation configurations of
``eval_policy.py`` (``push_env.collect.evaluation_seed``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from push_env.collect import evaluation_seed
from push_env.io import write_json_atomic
from push_env.oracle import PushOracle

REVERSAL_COSINE = -0.5
"""Consecutive actions of the policy with a cosine below this are a reversal."""


@dataclass(frozen=True)
class Args:
    policy: str
    """A training run folder (its best/ or final/ acts) or a saved policy folder."""
    num_episodes: int = 20
    """Evaluation episodes to roll out (the first of --seed's configurations)."""
    seed: int = 0
    """Evaluation seed (the configurations of eval_policy.py --seed)."""
    action_gain: float | None = None
    """A factor on the policy's actions (None: as saved)."""
    threads: int = 1
    """torch threads."""
    out: Path | None = None
    """JSON file for the per-episode and pooled figures (default: print only)."""


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))


def episode_agreement(policy, env, seed: int) -> dict:
    """Roll ``policy`` out from ``env.reset(seed=seed)``; per step compare its action with
    the oracle's in the same state."""
    if hasattr(policy, "seed_envs"):  # as in eval_policy: the sampler reseeded by the episode
        policy.seed_envs([seed])
    obs, info = env.reset(seed=seed)
    target = int(obs["target"])
    oracle = PushOracle(env)
    oracle.reset(seed=seed)
    state, previous = None, None
    cosines, ratios, reversals = [], [], []
    terminated = False
    for step in range(env.spec.max_episode_steps if env.spec else 200):
        wanted = oracle.act(obs, info)
        action, state = policy.predict(obs, state, episode_start=np.array([step == 0]))
        cosines.append(_cosine(action, wanted))
        ratios.append(float(np.linalg.norm(action) / max(np.linalg.norm(wanted), 1e-12)))
        if previous is not None:
            reversals.append(_cosine(action, previous) < REVERSAL_COSINE)
        previous = action
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    cosines = np.array(cosines)
    return {"seed": seed, "target": target,
            "success": bool(info.get("is_success", terminated)), "length": len(cosines),
            "cosine_median": float(np.median(cosines)),
            "against": float(np.mean(cosines < 0)),
            "length_ratio_median": float(np.median(ratios)),
            "reversals": float(np.mean(reversals)) if reversals else 0.0}


def _pooled(episodes: list[dict]) -> dict:
    if not episodes:
        return {"episodes": 0}
    steps = np.array([e["length"] for e in episodes], float)
    weigh = lambda k: float(np.average([e[k] for e in episodes], weights=steps))  # noqa: E731
    return {"episodes": len(episodes), "steps": int(steps.sum()),
            "against": weigh("against"), "reversals": weigh("reversals"),
            "cosine_median": float(np.median([e["cosine_median"] for e in episodes])),
            "length_ratio_median": float(np.median(
                [e["length_ratio_median"] for e in episodes]))}


def main(args: Args) -> dict:
    if args.num_episodes < 1 or args.threads < 1:
        raise ValueError(f"need --num-episodes >= 1 and --threads >= 1; got "
                         f"{args.num_episodes}, {args.threads}")
    if args.action_gain is not None and not args.action_gain > 0:
        raise ValueError(f"--action-gain must be > 0, got {args.action_gain}")
    import torch

    import slots4robots

    torch.set_num_threads(args.threads)
    policy, env = slots4robots.load(args.policy)
    if not hasattr(policy, "sampler"):
        raise ValueError(f"{args.policy} is not a learned policy")
    if args.action_gain is not None:
        policy.sampler = replace(policy.sampler, action_gain=args.action_gain)
    episodes = []
    try:
        for i in range(args.num_episodes):
            e = episode_agreement(policy, env, evaluation_seed(args.seed, i))
            episodes.append(e)
            print(f"episode {i} (seed {e['seed']}): {'success' if e['success'] else 'failure'} "
                  f"in {e['length']} steps; cosine to the oracle {e['cosine_median']:.2f} "
                  f"(median), against it {e['against']:.0%} of steps, length "
                  f"{e['length_ratio_median']:.2f}x, reversals {e['reversals']:.0%}",
                  flush=True)
    finally:
        env.close()
    result = {"policy": args.policy, "seed": args.seed, "action_gain": args.action_gain,
              "all": _pooled(episodes),
              "successes": _pooled([e for e in episodes if e["success"]]),
              "failures": _pooled([e for e in episodes if not e["success"]]),
              "episodes": episodes}
    for name in ("all", "successes", "failures"):
        p = result[name]
        if p["episodes"]:
            print(f"{name}: {p['episodes']} episodes, {p['steps']} steps: against the oracle "
                  f"{p['against']:.0%}, reversals {p['reversals']:.0%}, length "
                  f"{p['length_ratio_median']:.2f}x")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out, result, indent=1)
    return result
