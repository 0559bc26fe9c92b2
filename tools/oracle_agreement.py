"""How a learned policy's actions compare with the demonstrator's in the states it reaches:
per step the oracle's action in the same state (a GT diagnostic, not a results row).

    uv run tools/oracle_agreement.py --policy results/policies-cpu/bp8/slot-tokens-ego-n1000-s0 \
        --action-gain 1.3 --num-episodes 20 --out out/agreement.json

Prints, per episode and pooled over successes and failures, the median cosine between the
two actions, the share of steps pointing against the oracle's, the median length ratio and
the share of steps that reverse the policy's previous one (a swinging set-point).
"""

from __future__ import annotations

from slots4robots.cli import run_tool
from slots4robots.jobs.oracle_agreement import Args, main

if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
