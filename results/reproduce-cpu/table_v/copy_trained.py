"""Give the cpu preset's calibrated Table V items the training their early-stopped
predecessors already did: the same train_policy call (data, episodes, network, 1500 steps),
so each new item's train/ is a copy of the old one's; the new item then only scores.
Run once (2026-12-24) on the machine whose runs/reproduce-cpu held them:

    uv run python results/reproduce-cpu/table_v/copy_trained.py
"""
import shutil
from dataclasses import replace
from pathlib import Path

from slots4robots.reproduce import stages
from slots4robots.reproduce.presets import cpu

RUN = Path("runs/reproduce-cpu")
new = replace(cpu(), out=RUN)
old = replace(new, action=replace(new.action, select_every=100, calibrate=False))
a = new.action
for f in a.fractions:
    for rep in (*a.representations, *a.references):
        items = [stages.action(stages.Context(c, RUN, None), rep, f, 0) for c in (old, new)]
        src, dst = (RUN / "items" / i.key / "train" for i in items)
        done = (src / "final").is_dir()  # also after a chunk: the new item trains on
        print(f"{rep:12s} {f:<7g} {items[0].key} -> {items[1].key}: "
              f"{'copy' if done and not dst.exists() else 'skip'}")
        if done and not dst.exists():
            shutil.copytree(src, dst)
