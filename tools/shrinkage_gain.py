"""The action gain that gives an explicit (MSE or mixture) policy's steps the demonstrator's
length, measured on its own training demonstrations.

    uv run tools/shrinkage_gain.py --policy results/policies-cpu/bp8/slot-tokens-ego-n1000-s0
    uv run tools/eval_policy.py --policy ... --action-gain GAIN

An MSE head regresses to the mean of demonstrated actions that disagree, a shorter step than
any of them; the gain is their mean length over the policy's on sampled training steps.
"""

from __future__ import annotations

from slots4robots.cli import run_tool
from slots4robots.jobs.shrinkage_gain import Args, main

if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
