"""Copy the Table V items made ahead of the job (action_item.py; runs/reproduce-cpu/ahead) into
results/reproduce-cpu/partial/table-v-calibrated/<key>/ (or table-v-early-stopping/ for the
items of the preset before it refitted its predictions): their result, the weights scored
(and the early-stopped items' selection) and training record (no checkpoint); print the
table.

    uv run results/reproduce-cpu/stash_ahead.py
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

PARTIAL = Path("results/reproduce-cpu/partial")
NAMES = {"rgb": "RGB", "slot": "Slot Attention phi(I)", "rgb+slot": "RGB + Slot Attention",
         "slot-tokens": "slot tokens", "state": "GT state + the goal block's entries (reference)"}


def stash(result_path: Path) -> dict:
    key, r = result_path.stem, json.loads(result_path.read_text())
    item = Path("runs/reproduce-cpu/items") / key
    out = PARTIAL / ("table-v-calibrated" if "calibration" in r else "table-v-early-stopping") \
        / key
    shutil.rmtree(out, ignore_errors=True)
    (out / "train").mkdir(parents=True)
    shutil.copy(result_path, out / "result.json")
    if "selected_step" in r:
        shutil.copy(item / "selection.json", out / "selection.json")
        shutil.copytree(item / "selected", out / "selected")
    else:  # the last weights are the ones scored
        shutil.copytree(item / "train" / "final", out / "train" / "final")
    for name in ("metrics.jsonl", "run.json"):
        shutil.copy(item / "train" / name, out / "train" / name)
    return r


def cell(r: dict | None) -> str:
    if r is None:
        return ""
    if "calibration" in r:
        return f"{r['mse_cm2']:.2f} ({r['uncalibrated_mse_cm2']:.2f})"
    return f"{r['mse_cm2']:.2f} ({r['final_mse_cm2']:.2f}; stop {r['selected_step']})"


results: dict[str, dict] = {"calibrated": {}, "early stopping": {}}
for path in sorted(Path("runs/reproduce-cpu/ahead").glob("action-*.json")):
    r = stash(path)
    kind = "calibrated" if "calibration" in r else "early stopping"
    results[kind][(r["representation"], r["fraction"])] = r
for kind, table in results.items():
    if not table:
        continue
    fractions = sorted({f for _, f in table})
    print(f"{kind}:\n| input | " + " | ".join(f"{f:g}" for f in fractions) + " |")
    print("|---|" + "---|" * len(fractions))
    for rep, name in NAMES.items():
        cells = [table.get((rep, f)) for f in fractions]
        if any(cells):
            print(f"| {name} | " + " | ".join(cell(c) for c in cells) + " |")
