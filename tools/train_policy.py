"""Train an IBC (or MSE baseline) policy on oracle demonstrations.

    uv run tools/train_policy.py --data data/bp1-64x128 --representation state \
        --num-episodes 1000 --out runs/ibc-state-bp1 --eval-episodes 50
    uv run tools/train_policy.py --data data/bp4-64x128 --representation slot \
        --encoder results/slot-bp4-cpu --out runs/ibc-slot-bp4

The first --num-episodes episodes of the dataset are used (deterministic prefixes, so 1000 of
a 3000-episode dataset are the same 1000 every time). With --eval-episodes N the policy is
rolled out every --train.eval-every steps on N configurations of evaluation seed
--eval-seed (1 by default, so the final evaluation with eval_policy.py --seed 0 is on other
configurations) and OUT/best keeps the best (--eval-episodes and --train.eval-every go
together; without them there is no best/); OUT/final holds the last weights. A killed run
continues exactly with --resume; --overwrite starts over in the same --out; one process at
a time trains in a --out (a second is refused). Metrics go to
OUT/metrics.jsonl (and TensorBoard when it is installed); evaluate with
eval_policy.py --policy OUT. Frozen-encoder representations (slot, rgb+slot, ae, rgb+ae,
moco) read --encoder's features at --feature-size, encoded once per dataset into --cache
(default DATA/feature_cache, float16, keyed by the encoder's bytes and the settings); the
encoder's path and sha256 are saved with the policy, which evaluates with the same encoding.
"""

from __future__ import annotations

import logging

from slots4robots.cli import run_tool
from slots4robots.jobs.train_policy import Args, main

if __name__ == "__main__":
    run_tool(main, Args, description=__doc__, log_level=logging.INFO,
             interrupt_hint="rerun with --resume to continue")
