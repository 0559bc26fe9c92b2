"""Copy the Table V items made ahead of the job (action_item.py; runs/reproduce-cpu/ahead) into
results/reproduce-cpu/partial/table-v-early-stopping/<key>/: their result, selection,
chosen weights and training record (no checkpoint, no final weights); print the table.

    uv run results/reproduce-cpu/stash_ahead.py
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

DEST = Path("results/reproduce-cpu/partial/table-v-early-stopping")
NAMES = {"rgb": "RGB", "slot": "Slot Attention phi(I)", "rgb+slot": "RGB + Slot Attention",
         "slot-tokens": "slot tokens", "state": "GT state + the goal block's entries (reference)"}
results = {}
for path in sorted(Path("runs/reproduce-cpu/ahead").glob("action-*.json")):
    key, r = path.stem, json.loads(path.read_text())
    item, out = Path("runs/reproduce-cpu/items") / key, DEST / key
    shutil.rmtree(out, ignore_errors=True)
    (out / "train").mkdir(parents=True)
    shutil.copy(path, out / "result.json")
    shutil.copy(item / "selection.json", out / "selection.json")
    shutil.copytree(item / "selected", out / "selected")
    for name in ("metrics.jsonl", "run.json"):
        shutil.copy(item / "train" / name, out / "train" / name)
    results[(r["representation"], r["fraction"])] = r
fractions = sorted({f for _, f in results})
print("| input | " + " | ".join(f"{f:g}" for f in fractions) + " |")
print("|---|" + "---|" * len(fractions))
for rep, name in NAMES.items():
    cells = [results.get((rep, f)) for f in fractions]
    if any(cells):
        print(f"| {name} | " + " | ".join(
            f"{c['mse_cm2']:.2f} ({c['final_mse_cm2']:.2f}; stop {c['selected_step']})" if c
            else "" for c in cells) + " |")
