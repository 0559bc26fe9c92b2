"""The paper's localization study: probe frozen representations for block and effector xy.

    uv run tools/eval_localization.py --data data/bp1-64x128 data/bp4-64x128 \
        --slot runs/slot-bp1 runs/slot-bp4 --ae runs/ae-bp1 runs/ae-bp4 \
        --moco runs/moco-bp1 runs/moco-bp4 --out out/localization

For each dataset (one per block count) a probe regresses the robot-frame xy of the effector
and of every block from each representation (slot_repr.probe_study: moco, ae, slot,
slot-matched, pixels, gt-seg, gt-matched), scored by PCK@0.1 of the board's depth (4.5 cm)
on the test episodes.

Episodes are split by DemoDataset.split: the last --test-fraction are the test set (the
encoders' own held-out episodes when they were trained with the same --heldout), the ones
before them validation (the probe keeps its best validation weights), the rest training.
Each probe's result goes to its own file, OUT/bp<n>/<representation>.json, with its settings,
dataset, encoder and split: a rerun skips the results it has, runs into the same OUT (one
after another or side by side) keep each other's, and OUT/results.json (every result in one
file), OUT/tables.md (beside the paper's numbers) and OUT/pck_vs_blocks.png are rebuilt from
all of them.
"""

from __future__ import annotations

from slots4robots.cli import run_tool
from slots4robots.jobs.eval_localization import Args, main

if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
