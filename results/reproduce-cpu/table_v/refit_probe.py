"""Would refitting the prediction to the validation episodes lower an early-stopped Table V
item's error? For each item: its early-stopped (selected/) and its last weights, raw and
refitted per axis on the validation steps (slope and intercept, as --action.calibrate
does), on the validation and the scored steps, in cm².

    uv run python results/reproduce-cpu/table_v/refit_probe.py ITEM_FOLDER [...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from common import item_scorer

from ibc_policy import load_run_policy

for item in map(Path, sys.argv[1:]):
    final, scorer = item_scorer(item)
    line = {"item": item.name, "mean_prediction": round(scorer.mean_baseline, 3)}
    for name, policy in (("selected", load_run_policy(item / "selected", device="cpu")),
                         ("final", final)):
        fit = scorer.validate(policy, calibrate=True)
        line[name] = {"val": round(fit["val_mse_cm2"], 3),
                      "val_refit": round(fit["val_calibrated_mse_cm2"], 3),
                      "test": round(scorer.mse(policy, "test"), 3),
                      "test_refit": round(scorer.mse(policy, "test", fit["calibration"]), 3),
                      "slopes": [round(slope, 3) for slope, _ in fit["calibration"]]}
    print(json.dumps(line), flush=True)
