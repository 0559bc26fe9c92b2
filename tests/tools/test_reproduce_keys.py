"""The cpu preset's item keys are those of its committed runs (results/reproduce-cpu): fields
added to the configs since (stages.ADDED_FIELDS) leave the keys of the runs before alone."""

from dataclasses import replace
from pathlib import Path

import pytest

COMMITTED = Path(__file__).resolve().parents[2] / "results" / "reproduce-cpu" / "partial" / \
    "items"


@pytest.mark.skipif(not COMMITTED.is_dir(), reason="results/reproduce-cpu is not checked out")
def test_the_cpu_preset_finds_its_committed_runs(load_tool, tmp_path):
    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import cpu

    config = replace(cpu(), out=tmp_path / "cpu")
    ctx, c = stages.Context(config, tmp_path / "cpu", executor=None), config
    items = [stages.encoder(ctx, f"bp{n}", kind) for n in (1, 4, 8) for kind in c.repr.kinds]
    items += [stages.policy(ctx, r, n, s) for s in c.policy.seeds for n in c.policy.demos
              for r in c.policy.representations]
    items += [stages.reference(ctx, name) for name in c.policy.references]
    items += [stages.action(ctx, r, f, s) for s in c.action.seeds for f in c.action.fractions
              for r in (*c.action.representations, *c.action.references)]
    items += [stages.policy(ctx, c.ablation.representation, c.ablation.demos, s, slots=k)
              for k in c.ablation.slots for s in c.ablation.seeds]
    committed = {p.name for p in COMMITTED.iterdir()}
    missing = sorted({i.key for i in items} - committed)
    assert not missing, missing
    # the ConvMaxpool + goal FiLM recipe those runs were made with, not the spatial default
    assert config.policy.training.network.image_encoder == "convmaxpool"
    assert config.action.network.image_encoder == "convmaxpool"
    assert {"ibc-rgb-gtseg-n1000-s1-1d956a2a69", "action-rgb-slot-f0.0625-s0-fee51759c0",
            "action-state-f1-s0-4647976100"} <= {i.key for i in items}


def test_the_spatial_encoder_is_another_item(load_tool, tmp_path):

    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import cpu

    config = cpu()
    network = replace(config.policy.training.network, image_encoder="spatial",
                      goal_film=False)
    spatial = replace(config, policy=replace(config.policy, training=replace(
        config.policy.training, network=network)))
    old = stages.policy(stages.Context(config, tmp_path, None), "rgb", 1000, 0)
    new = stages.policy(stages.Context(spatial, tmp_path, None), "rgb", 1000, 0)
    assert new.key != old.key and new.spec["training"]["network"]["image_encoder"] == "spatial"
    assert "image_encoder" not in old.spec["training"]["network"]
