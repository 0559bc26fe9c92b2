"""The slot-tokens rows of reproduce.py: their own recipe (PolicyStage.recipes) reaches
train_policy (the token reading, the fine-tune under IBC's energy head), shrinkage_gain and
eval_policy (the measured gain), and Table V trains its token row with the same reading."""

from dataclasses import replace

from slots4robots.jobs import eval_policy, shrinkage_gain, train_policy
from slots4robots.reproduce import runners, stages
from slots4robots.reproduce.presets import TokenReading, cpu


def test_the_token_rows_of_the_cpu_preset_take_their_own_recipe(tmp_path):
    config = cpu()
    ctx = stages.Context(config, tmp_path, executor=None)
    tokens, rgb = (stages.policy(ctx, r, 1000, 0) for r in ("slot-tokens", "rgb"))
    reading = tokens.spec["training"]["token_reading"]
    assert reading == {"tile_segments": 64, "tile_merge_colour": 0.15, "token_frame": "effector"}
    assert tokens.spec["training"]["fine_tune"] == {"steps": 15000, "kind": "ibc",
                                                     "counter_examples": 64,
                                                     "eval_every": 5000,
                                                     "periodic_eval_episodes": 10}
    assert tokens.spec["training"]["network"]["kind"] == "mse"
    assert tokens.spec["training"]["sampler"]["goal_track"] == 0.04
    assert "token_reading" not in rgb.spec["training"]  # at its default: out of the key
    assert rgb.spec["training"]["network"]["kind"] == "mse"  # the frame rows' recipe
    assert rgb.spec["training"]["network"].get("glimpse", 0) == 0

    action = stages.action(ctx, "slot-tokens", 0.0625, 0)
    assert action.spec["token_reading"] == reading
    assert action.spec["network"]["kind"] == "mse" and action.spec["network"]["history"] == 1
    assert action.spec["network"]["glimpse"] == 9
    assert "token_reading" not in stages.action(ctx, "rgb", 0.0625, 0).spec


def test_each_row_is_trained_and_scored_by_its_recipe(tmp_path, monkeypatch):
    calls = {}

    def fake_train(args):
        calls.setdefault("trainings", []).append(args)
        (args.out).mkdir(parents=True)

    def fake_gain(args):
        calls["gain"] = args
        return 1.25

    def fake_eval(args):
        calls["eval"] = args
        return {"num_episodes": 2, "successes": 1, "success_rate": 0.5,
                "success_rate_ci95": [0.1, 0.9], "mean_length": 100.0}

    monkeypatch.setattr(train_policy, "main", fake_train)
    monkeypatch.setattr(shrinkage_gain, "main", fake_gain)
    monkeypatch.setattr(eval_policy, "main", fake_eval)
    training = replace(cpu().policy.training_of("slot-tokens"), measure_gain=True,
                       token_reading=TokenReading(tile_segments=12, tile_merge_colour=0.2,
                                                  token_frame="board"))
    result = runners.policy(tmp_path / "item", tmp_path, tmp_path / "data", "BlockPush8-v0",
                            "slot-tokens", tmp_path / "enc", 10, training, 3, 2, "cpu")
    first, second = calls["trainings"]
    for train in (first, second):
        assert (train.tile_segments, train.tile_merge_colour, train.token_frame) == (
            12, 0.2, "board")
        assert train.train.seed == 3 and train.encode_workers == 2
        assert train.sampler.goal_track == 0.04
    assert first.network.kind == "mse" and first.train.steps == 20_000
    # each validated at its own cadence: the token MSE run every 10,000 steps, its
    # fine-tune every 5000, 10 episodes each
    assert (first.train.eval_every, first.eval_episodes) == (10_000, 10)
    assert (second.train.eval_every, second.eval_episodes) == (5000, 10)
    # the fine-tune: IBC's energy head from the first run's encoder, and the policy that acts
    assert second.network.kind == "ibc" and second.train.steps == 15_000
    assert second.train.init_encoder == str(tmp_path / "item" / "train")
    assert second.train.counter_examples == 64 and second.out == tmp_path / "item" / "fine-tune"
    assert calls["gain"].policy == tmp_path / "item" / "fine-tune"
    assert calls["eval"].policy == str(tmp_path / "item" / "fine-tune")
    assert calls["eval"].action_gain == 1.25 and result["action_gain"] == 1.25

    calls.clear()  # rgb+gtseg: one MSE training, scored with its measured gain
    result = runners.policy(tmp_path / "other", tmp_path, tmp_path / "data", "BlockPush8-v0",
                            "rgb+gtseg", None, 10, cpu().policy.training_of("rgb+gtseg"), 0,
                            1, "cpu")
    assert len(calls["trainings"]) == 1 and calls["trainings"][0].tile_segments is None
    assert calls["gain"].policy == tmp_path / "other" / "train"
    assert calls["eval"].policy == str(tmp_path / "other" / "train")
    assert calls["eval"].action_gain == 1.25 and result["action_gain"] == 1.25

    calls.clear()  # rgb: the MSE run, then IBC's energy head from it, acting as trained
    result = runners.policy(tmp_path / "rgb", tmp_path, tmp_path / "data", "BlockPush8-v0",
                            "rgb", None, 10, cpu().policy.training, 0, 1, "cpu")
    assert "gain" not in calls and calls["eval"].action_gain is None
    assert "action_gain" not in result
    first, second = calls["trainings"]
    assert (first.network.kind, second.network.kind) == ("mse", "ibc")
    assert (first.train.eval_every, first.eval_episodes) == (1000, 20)
    assert (second.train.eval_every, second.eval_episodes) == (5000, 10)
    assert second.train.init_encoder == str(tmp_path / "rgb" / "train")
    assert calls["eval"].policy == str(tmp_path / "rgb" / "fine-tune")

    calls.clear()  # a fine-tune that names no cadence validates as the first training
    rgb = cpu().policy.training
    rgb = replace(rgb, fine_tune=replace(rgb.fine_tune, eval_every=None,
                                         periodic_eval_episodes=None))
    runners.policy(tmp_path / "rgb-own", tmp_path, tmp_path / "data", "BlockPush8-v0", "rgb",
                   None, 10, rgb, 0, 1, "cpu")
    second = calls["trainings"][1]
    assert (second.train.eval_every, second.eval_episodes) == (1000, 20)
