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
    keys = {i.key for i in items}
    # the slot-tokens rows came after that run: every other item is one it made
    missing = sorted(k for k in keys - committed if "slot-tokens" not in k)
    assert not missing, missing
    assert sum("slot-tokens" in k for k in keys) == 2 + len(c.action.fractions)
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


def _runner(folder, root, env, size, workers):
    return {}


def test_an_items_key_holds_every_argument_its_run_gets_unless_marked(tmp_path):
    import inspect

    from slots4robots.reproduce import stages

    def item(**kw):
        args = {"root": stages.Unkeyed(tmp_path), "env": "BlockPush8-v0", "size": (8, 16),
                "workers": stages.Unkeyed(2), **kw}
        return stages.call("run", "tool", _runner, **args)

    base = item()
    assert base.spec == {"tool": "tool", "env": "BlockPush8-v0", "size": [8, 16]}
    assert base.run.keywords == {"root": tmp_path, "env": "BlockPush8-v0", "size": (8, 16),
                                 "workers": 2}
    assert item(workers=stages.Unkeyed(1)).key == base.key  # where it runs: no new item
    assert item(size=(8, 8)).key != base.key and item(env="BlockPush4-v0").key != base.key
    keyed = item(size=stages.KeyedAs((8, 16), {"frame": "8x16"}))
    assert keyed.spec == {"tool": "tool", "env": "BlockPush8-v0", "frame": "8x16"}
    assert keyed.run.keywords["size"] == (8, 16)
    unset = [name for name, param in inspect.signature(base.run).parameters.items()
             if param.default is inspect.Parameter.empty]
    assert unset == ["folder"]


def test_every_stage_item_calls_its_run_with_all_its_arguments(tmp_path):
    """Each item's run is given every parameter but the folder (nothing falls back to a
    default that the key does not see)."""
    import inspect

    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import cpu

    config = replace(cpu(), out=tmp_path / "cpu")
    ctx = stages.Context(config, tmp_path / "cpu", executor=None)
    items = [*stages.datasets(ctx).values(), stages.encoder(ctx, "bp4", "slot"),
             stages.encoder(ctx, "bp4", "ae"), stages.policy(ctx, "slot", 100, 0),
             stages.policy(ctx, "rgb", 100, 0), stages.reference(ctx, "random"),
             stages.action(ctx, "state", 1.0, 0)]
    for item in items:
        run = item.run
        params = inspect.signature(run.func).parameters
        assert set(params) - {"folder"} == set(run.keywords), item.name
