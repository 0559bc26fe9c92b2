"""What the Table V scripts here share: an item folder of the cpu job read back, the split
its runs were scored on, and its scorer (reproduce.action.Scorer)."""

from __future__ import annotations

import json
from pathlib import Path

from ibc_policy import load_run_policy
from push_env.data import open_demos
from slots4robots.reproduce.action import Scorer
from slots4robots.reproduce.presets import cpu

ITEMS = Path("runs/reproduce-cpu/items")


def item_scorer(item: Path, policy_dir: str = "train/final"):
    """The item's policy (``policy_dir`` under the item) and a scorer on the validation and
    scored episodes of the preset's split (its validation and heldout fractions)."""
    if not (item / "train" / "run.json").is_file():
        raise SystemExit(f"error: {item} is not a trained action item of {ITEMS}")
    a = cpu().action
    data = Path(json.loads((item / "train" / "run.json").read_text())["dataset"]["path"])
    split = open_demos(data).split(val_fraction=a.validation, test_fraction=a.heldout)
    policy = load_run_policy(item / policy_dir, device="cpu")
    return policy, Scorer(item / "train", policy, split.val, split.test, "cpu")

