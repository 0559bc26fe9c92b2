"""Evaluate a policy (or the oracle, or a random policy) on held-out seeded episodes.

    uv run tools/eval_policy.py --policy runs/ibc-state-bp1 --env BlockPush1-v0 \
        --num-episodes 200 --seed 0 --workers 2 --out out/eval-state-bp1
    uv run tools/eval_policy.py --policy oracle --env BlockPush8-v0 --out out/eval-oracle

Episode i is reset with push_env.collect.evaluation_seed(seed, i): at least 2**32, where no
collection seed can be, so no evaluation episode is a demonstration (checked against the
policy's dataset too). Episodes run in --workers processes with one batched policy call per
step. Writes OUT/episodes.jsonl (one line per finished episode, so a killed evaluation
resumes where it stopped), OUT/results.json (success rate, its Wilson 95% interval, mean
episode length, per-episode seed and success, and which weights were scored: a run's best/
when it evaluated, else its final/) and videos of the first --videos episodes. Each
episode's policy randomness is seeded by its own seed, so results depend neither on
--workers nor on an interruption. A rerun with more --num-episodes extends the evaluation
(the first ones are kept); with other settings (another policy by its weights' sha256, env,
fewer episodes, seed or sampler) into the same --out it is refused unless --overwrite; one
process at a time evaluates into a --out.
"""

from __future__ import annotations

from slots4robots.cli import run_tool
from slots4robots.jobs.eval_policy import Args, main

if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
