"""Seconds an evaluation episode of a saved policy takes on one core, and where they go.

    uv run benchmarks/policy_episode_time.py \
        --policy results/policies-cpu/bp8/slot-tokens-ego-n1000-s0 --episodes 3

The policy and its env are rebuilt from the policy folder (slots4robots.load: env, wrappers,
frozen encoder), torch runs on one thread, and the episodes of evaluation seed 0 run one
after another in this process. Each step is split into the env's step (simulation and
rendering), the frozen encoder's reading of the frame (the wrapper's features or tokens) and
the policy's action; the figures are per episode (of the length each ran) and per step,
beside a full-length episode (the env's step limit) at the measured per-step cost.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro

from push_env.collect import evaluation_seed


@dataclass
class Args:
    policy: Path = Path("results/policies-cpu/bp8/slot-tokens-ego-n1000-s0")
    """A saved policy folder or training run."""
    episodes: int = 3
    """Episodes timed (evaluation seed 0, episodes 0, 1, ...)."""
    action_gain: float | None = None
    """A factor on the policy's actions (eval_policy.py --action-gain); None: as saved."""
    threads: int = 1
    """torch threads."""
    out: Path | None = None
    """Also write the figures as JSON here."""


class _Timed:
    """Adds the seconds spent in calls of ``fn`` to ``seconds``."""

    def __init__(self, fn):
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def main(args: Args) -> dict:
    import slots4robots  # here: --help answers before the packages load

    if args.episodes < 1 or args.threads < 1:
        raise SystemExit(f"error: need --episodes >= 1 and --threads >= 1, got "
                         f"{args.episodes} and {args.threads}")
    torch.set_num_threads(args.threads)
    policy, env = slots4robots.load(args.policy)
    if args.action_gain is not None:
        policy.sampler = replace(policy.sampler, action_gain=args.action_gain)
    reading = None
    if getattr(env, "features", None) is not None:  # the wrapper reads each frame with it
        reading = env.features = _Timed(env.features)
    inner_step = _Timed(env.unwrapped.step)
    env.unwrapped.step = inner_step
    act = _Timed(policy.predict)
    limit = env.spec.max_episode_steps
    rows = []
    for i in range(args.episodes):
        inner_step.seconds = act.seconds = 0.0
        if reading is not None:
            reading.seconds = 0.0
        start = time.perf_counter()
        obs, _ = env.reset(seed=evaluation_seed(0, i))
        state, steps, done, success = None, 0, False, False
        while not done:
            action, state = act(obs, state)
            obs, _, terminated, truncated, info = env.step(action)
            steps, done = steps + 1, terminated or truncated
            success = bool(info.get("is_success", terminated))
        wall = time.perf_counter() - start
        read_s = reading.seconds if reading is not None else 0.0
        rows.append({"episode": i, "steps": steps, "success": success, "wall_s": wall,
                     "env_s": inner_step.seconds, "read_s": read_s, "act_s": act.seconds})
        print(f"episode {i}: {steps} steps ({'success' if success else 'failure'}) in "
              f"{wall:.1f} s: env {inner_step.seconds:.1f} s, reading {read_s:.1f} s, "
              f"policy {act.seconds:.1f} s", flush=True)
    steps = sum(r["steps"] for r in rows)
    per_step = {k: sum(r[k] for r in rows) / steps for k in ("wall_s", "env_s", "read_s",
                                                               "act_s")}
    report = {"policy": str(args.policy), "threads": args.threads, "episodes": rows,
              "mean_episode_s": float(np.mean([r["wall_s"] for r in rows])),
              "per_step_ms": {k.removesuffix("_s"): v * 1e3 for k, v in per_step.items()},
              "full_length_episode_s": per_step["wall_s"] * limit, "step_limit": limit,
              "torch_threads": torch.get_num_threads()}
    ms = report["per_step_ms"]
    print(f"mean episode {report['mean_episode_s']:.1f} s; per step {ms['wall']:.0f} ms (env "
          f"{ms['env']:.0f}, reading {ms['read']:.0f}, policy {ms['act']:.0f}); a "
          f"{limit}-step episode {report['full_length_episode_s']:.1f} s")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    return report


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__))
