"""Calibrated Table V items compared pair by pair on the scored episodes, and each against
predicting the scored steps' own mean: the MSE difference in cm² and its 95% interval from
10,000 bootstrap resamples of the 200 episodes (an episode's steps are not independent).

    uv run python results/reproduce-cpu/table_v/paired.py ITEM_FOLDER ITEM_FOLDER [...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from common import item_scorer

from slots4robots.reproduce.action import SQUARED_CM, calibrated

errors, episodes = {}, None
for item in map(Path, sys.argv[1:]):
    result = json.loads((item.parent.parent / "ahead" / f"{item.name}.json").read_text())
    policy, scorer = item_scorer(item)
    test = scorer.data["test"]
    predicted = calibrated(scorer.predict(policy, "test"), result["calibration"])
    errors[item.name] = ((predicted - test.actions) ** 2).mean(1) * SQUARED_CM
    episodes = test.episode  # the same scored steps for every item
errors["mean prediction"] = ((test.actions - test.actions.mean(0)) ** 2).mean(1) * SQUARED_CM
_, episode = np.unique(episodes, return_inverse=True)
count = np.bincount(episode)
sums = {k: np.bincount(episode, e) for k, e in errors.items()}
draws = np.random.default_rng(0).integers(0, len(count), (10000, len(count)))
names = list(errors)
for i, a in enumerate(names):
    for b in names[i + 1:]:
        whole = (sums[a].sum() - sums[b].sum()) / count.sum()
        diff = (sums[a][draws] - sums[b][draws]).sum(1) / count[draws].sum(1)
        low, high = np.percentile(diff, [2.5, 97.5])
        print(f"{a} - {b}: {whole:+.3f} cm² (95% {low:+.3f} .. {high:+.3f})")
