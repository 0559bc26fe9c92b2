"""On a fresh machine, give the job its finished Table V items back from the stash
(partial/table-v-calibrated): each stashed item's weights and training record go into
runs/reproduce-cpu/items/<key>/, with the done marker (item.json) the job would have written,
its result the stashed result.json. The key is checked against the preset's own items, so only
items of the current preset are restored; one already done is left alone. Without it the job
scores them again, which needs every frame representation's feature cache of the policy
dataset (hours of encoding on 2 cores).

    uv run python results/reproduce-cpu/table_v/restore.py
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

from push_env.io import write_json_atomic
from slots4robots.reproduce import cache, stages
from slots4robots.reproduce.presets import cpu

RUN = Path("runs/reproduce-cpu")
STASH = Path("results/reproduce-cpu/partial/table-v-calibrated")

config = replace(cpu(), out=RUN)
ctx, a = stages.Context(config, RUN, None), config.action
items = {i.key: i for i in (stages.action(ctx, rep, f, s) for s in a.seeds for f in a.fractions
                            for rep in (*a.representations, *a.references))}
for stashed in sorted(STASH.iterdir()):
    item, folder = items.get(stashed.name), cache.item_folder(RUN, stashed.name)
    if item is None:
        print(f"{stashed.name}: not an item of the cpu preset, skipped")
        continue
    if cache.cached_result(RUN, item) is not None:
        print(f"{stashed.name}: done already")
        continue
    for part in ("train", "selected"):
        if (stashed / part).is_dir():
            shutil.rmtree(folder / part, ignore_errors=True)
            shutil.copytree(stashed / part, folder / part)
    for name in ("selection.json",):
        if (stashed / name).is_file():
            shutil.copy(stashed / name, folder / name)
    # no wall_s: the stash did not keep it, and the report's run-time sums skip what lacks one
    write_json_atomic(folder / cache.ITEM_FILE, {
        "key": item.key, "hash": item.hash, "spec": item.spec,
        "result": json.loads((stashed / "result.json").read_text()),
        "restored_from": str(stashed)}, indent=1)
    print(f"{stashed.name}: restored")
