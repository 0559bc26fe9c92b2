"""The preset cost estimate: its disk rows grow with the data a preset collects, and the
paper preset says it needs terabytes before it starts."""

from dataclasses import replace

from slots4robots.reproduce.estimate import describe, disk
from slots4robots.reproduce.presets import PRESETS


def _gb(config) -> dict[str, float]:
    return {what: gb for what, _, gb in disk(config)}


def test_disk_grows_with_the_episodes_and_the_paper_preset_needs_terabytes():
    cpu = PRESETS["cpu"]()
    more = replace(cpu, collect=replace(cpu.collect, localization_episodes=
                                        2 * cpu.collect.localization_episodes))
    small, big = _gb(cpu), _gb(more)
    assert big["datasets"] > small["datasets"] and big["frame files"] > small["frame files"]
    assert big["features"] == small["features"]  # the policy dataset did not change
    assert 1 < sum(small.values()) < 50  # GB: what this machine kind holds
    assert sum(_gb(PRESETS["paper"]()).values()) > 1000
    text = describe(PRESETS["paper"]())
    assert "and the disk it fills:" in text and "frame files" in text


def _with_recipe(config, representation, **changes):
    """``config`` with one row's recipe changed (its ``train`` fields or others)."""
    p = config.policy
    recipe = p.training_of(representation)
    train = {k: v for k, v in changes.items() if hasattr(recipe.train, k)}
    rest = {k: v for k, v in changes.items() if k not in train}
    recipe = replace(recipe, train=replace(recipe.train, **train), **rest)
    return replace(config, policy=replace(p, recipes={**p.recipes, representation: recipe}))


def test_every_row_is_costed_by_its_own_recipe():
    from slots4robots.reproduce.estimate import estimate

    cpu = PRESETS["cpu"]()
    without = replace(cpu, policy=replace(cpu.policy, representations=("rgb",)))
    hours = {stage: h for stage, _, h in estimate(cpu)}
    assert "slot-tokens" in cpu.policy.representations
    assert hours["policy"] > {stage: h for stage, _, h in estimate(without)}["policy"]
    for representation in ("slot-tokens", "rgb+gtseg"):
        longer = _with_recipe(cpu, representation, steps=40_000)
        assert {s: h for s, _, h in estimate(longer)}["policy"] > hours["policy"]
    tokens = cpu.policy.training_of("slot-tokens")
    unrefined = _with_recipe(cpu, "slot-tokens", fine_tune=replace(tokens.fine_tune, steps=0))
    assert {s: h for s, _, h in estimate(unrefined)}["policy"] < hours["policy"]
    slot = _with_recipe(cpu, "slot", steps=40_000)  # the ablation's rows read phi(I)
    assert {s: h for s, _, h in estimate(slot)}["ablation"] > hours["ablation"]
    assert "tokens" in _gb(cpu) and "tokens" not in _gb(without)
