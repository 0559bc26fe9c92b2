"""The Slot Attention checkpoints committed under results/ (saved in the flat layout before
the config's split, or in today's nested one) load with today's config: none used an option
removed since (those studies committed metrics, not weights)."""

import json
from pathlib import Path

import pytest

from slot_repr import SlotReading, SlotTraining, load_encoder
from slot_repr.registry import config_from_dict, config_to_dict

RESULTS = Path(__file__).resolve().parents[2] / "results"
CONFIGS = sorted(p for p in RESULTS.glob("**/step_*/config.json")
                 if json.loads(p.read_text()).get("model") == "slot")


@pytest.mark.skipif(not CONFIGS, reason="results/ is not checked out")
def test_every_committed_slot_config_loads():
    for path in CONFIGS:
        saved = json.loads(path.read_text())["model_config"]
        config = config_from_dict("slot", saved)
        if "training" in saved:  # nested: it reads back exactly as written
            assert json.loads(json.dumps(config_to_dict(config))) == saved, path
        else:
            assert config.flat_dict().keys() >= saved.keys(), path
    assert len(CONFIGS) >= 10


@pytest.mark.skipif(not (RESULTS / "slot-cpu" / "bp8").is_dir(), reason="no results/")
def test_the_committed_bp8_model_loads_into_its_parts():
    config = load_encoder(RESULTS / "slot-cpu" / "bp8").config
    assert config.training == SlotTraining(train_crop=(32, 32), slot_noise_steps=3000)
    assert config.reading == SlotReading(inference="tiled", posterior_sigma=0.2)
    assert config.implicit and config.num_slots == 8
