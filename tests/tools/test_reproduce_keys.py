"""The cpu preset's item keys are those of its committed runs (results/reproduce-cpu): fields
added to the configs since (stages.ADDED_FIELDS) leave the keys of the runs before alone."""

from dataclasses import replace
from pathlib import Path

import pytest

COMMITTED = Path(__file__).resolve().parents[2] / "results" / "reproduce-cpu" / "partial" / \
    "items"


def _made_with_convmaxpool(config):
    """The cpu preset as results/reproduce-cpu was made: ConvMaxpool + goal FiLM under IBC's
    energy head, 4000 steps, 50 held-out configurations (the slot-tokens rows came after)."""
    from ibc_policy import TrainConfig
    from slots4robots.jobs.train_policy import NetworkOptions
    from slots4robots.reproduce.presets import PolicyTraining

    training = PolicyTraining(
        network=NetworkOptions(head_width=256, image_encoder="convmaxpool", goal_film=True,
                               goal_object=True, use_effector=True),
        train=TrainConfig(steps=4000, batch_size=32, counter_examples=64,
                          checkpoint_every=250, eval_every=2000),
        periodic_eval_episodes=10, eval_episodes=50)
    tokens = replace(config.policy.training_of("slot-tokens"), eval_episodes=50)
    action = NetworkOptions(kind="mse", history=1, head_width=256, image_encoder="convmaxpool")
    return replace(config,
                   policy=replace(config.policy, training=training,
                                  recipes={"slot-tokens": tokens}),
                   action=replace(config.action, network=action,
                                  train=TrainConfig(steps=1500, batch_size=64), shifts={},
                                  validation=0.0, select_every=0, calibrate=False))


def _items(config, tmp_path):
    from slots4robots.reproduce import stages

    ctx, c = stages.Context(config, tmp_path / "cpu", executor=None), config
    encoders = [stages.encoder(ctx, f"bp{n}", kind) for n in (1, 4, 8) for kind in c.repr.kinds]
    items = [stages.policy(ctx, r, n, s) for s in c.policy.seeds for n in c.policy.demos
             for r in c.policy.representations]
    items += [stages.reference(ctx, name) for name in c.policy.references]
    items += [stages.action(ctx, r, f, s) for s in c.action.seeds for f in c.action.fractions
              for r in (*c.action.representations, *c.action.references)]
    items += [stages.policy(ctx, c.ablation.representation, c.ablation.demos, s, slots=k)
              for k in c.ablation.slots for s in c.ablation.seeds]
    return encoders, items


@pytest.mark.skipif(not COMMITTED.is_dir(), reason="results/reproduce-cpu is not checked out")
def test_the_cpu_preset_finds_its_committed_runs(load_tool, tmp_path):
    from slots4robots.reproduce.presets import cpu

    committed = {p.name for p in COMMITTED.iterdir()}
    config = replace(cpu(), out=tmp_path / "cpu")
    encoders, items = _items(config, tmp_path)
    assert not sorted(i.key for i in encoders if i.key not in committed)  # hours each
    # what is not committed yet are runs of the frame recipe (issue 29: the report is rerun
    # with them, its runs committed as they finish): policies, action items, evaluations
    new = {i.key for i in items} - committed
    assert {k.split("-")[0] for k in new} <= {"ibc", "action", "eval"}

    old = _made_with_convmaxpool(config)  # what the committed report was made with
    encoders, items = _items(old, tmp_path)
    keys = {i.key for i in (*encoders, *items)}
    missing = sorted(k for k in keys - committed if "slot-tokens" not in k)
    assert not missing, missing
    assert sum("slot-tokens" in k for k in keys) == 2 + len(old.action.fractions)
    assert {"ibc-rgb-gtseg-n1000-s1-1d956a2a69", "action-rgb-slot-f0.0625-s0-fee51759c0",
            "action-state-f1-s0-4647976100"} <= keys


def test_the_frame_recipe_is_another_item(load_tool, tmp_path):
    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import cpu

    config = cpu()
    old = stages.policy(stages.Context(_made_with_convmaxpool(config), tmp_path, None), "rgb",
                        1000, 0)
    new = stages.policy(stages.Context(config, tmp_path, None), "rgb", 1000, 0)
    assert new.key != old.key and new.spec["training"]["network"]["image_encoder"] == "spatial"
    assert new.spec["training"]["network"]["kind"] == "mse"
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
