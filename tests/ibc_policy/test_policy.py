"""predict, save and load: batches, histories, determinism, files and bad input."""

import json

import numpy as np
import pytest
import torch
from policy_cases import image_config, image_data, state_config, state_data

from ibc_policy import (
    IBCPolicy,
    MSEPolicy,
    PolicyConfig,
    PolicyFileError,
    SamplerConfig,
    TrainConfig,
    load_policy,
    make_policy,
    train,
)
from ibc_policy.inputs import stack_inputs
from ibc_policy.training import fit_statistics


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("policy") / "run"
    data = state_data(40, 10)
    config = TrainConfig(steps=300, batch_size=64, counter_examples=64, log_every=50,
                         device="cpu")
    return train(state_config(), config, data, out), data


def _obs(data, rows):
    return {k: data.observations[k][rows] for k in ("state", "target")}


def test_predict_on_a_batch_matches_one_by_one(trained):
    policy, data = trained
    rows = np.arange(6)
    policy.seed(0)
    batch, _ = policy.predict(_obs(data, rows))
    single = []
    for r in rows:
        action, _ = policy.predict({k: v[r] for k, v in _obs(data, rows).items()})
        single.append(action)
    assert batch.shape == (6, 2) and single[0].shape == (2,)
    # DFO draws other candidates for a batch than for one observation: same optimum, up to
    # the sampler's resolution (actions span about 0.1).
    assert np.abs(batch - np.stack(single)).max() < 0.01


def test_embedding_and_scores_of_a_batch_equal_those_of_each_row(trained):
    policy, data = trained
    rows = np.arange(5)
    x = stack_inputs(data.histories(rows, policy.config.keys, 2), policy.config)
    actions = torch.rand(5, 7, 2) * 0.2 - 0.1
    with torch.no_grad():
        emb = policy.embed(x)
        scores = policy.network.head(emb, actions)
        for r in range(5):
            xr = stack_inputs(data.histories(rows[r:r + 1], policy.config.keys, 2),
                              policy.config)
            er = policy.embed(xr)
            assert torch.allclose(er, emb[r:r + 1], atol=1e-6)
            assert torch.allclose(policy.network.head(er, actions[r:r + 1]), scores[r:r + 1],
                                  atol=1e-5)


def test_predict_is_deterministic_under_a_seed(trained):
    policy, data = trained
    policy.seed(3)
    a, _ = policy.predict(_obs(data, np.arange(4)))
    policy.seed(3)
    b, _ = policy.predict(_obs(data, np.arange(4)))
    policy.seed(4)
    c, _ = policy.predict(_obs(data, np.arange(4)))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_the_trained_policy_imitates_better_than_the_mean_action(trained):
    policy, data = trained
    rows = np.arange(len(data))[-100:]
    action, _ = policy.predict(_obs(data, rows))
    error = np.abs(action - data.actions[rows]).mean()
    baseline = np.abs(data.actions.mean(0) - data.actions[rows]).mean()
    assert error < 0.3 * baseline  # about 0.1 measured


def test_history_repeats_the_first_frame_and_restarts_at_an_episode_start():
    policy = make_policy(state_config())
    first = {"state": np.ones((2, 4), np.float32), "target": np.zeros(2, int)}
    _, state = policy.predict(first)
    assert np.array_equal(state["state"][:, 0], state["state"][:, 1])
    second = {"state": np.full((2, 4), 2, np.float32), "target": np.zeros(2, int)}
    _, state = policy.predict(second, state, episode_start=np.array([False, True]))
    assert state["state"][0, 0, 0] == 1 and state["state"][0, 1, 0] == 2
    assert state["state"][1, 0, 0] == 2 and state["state"][1, 1, 0] == 2


def test_images_are_stacked_channels_first_frame_by_frame():
    config = image_config(history=2)
    rgb = torch.zeros(1, 2, 16, 16, 3, dtype=torch.uint8)
    rgb[0, 0, ..., 1] = 7   # frame 0, green
    rgb[0, 1, ..., 2] = 9   # frame 1, blue
    x = stack_inputs({"rgb": rgb, "target": torch.zeros(1, 2, dtype=torch.long)}, config)
    assert x.images.shape == (1, 6, 16, 16)
    assert x.images[0, :, 0, 0].tolist() == [0, 7, 0, 0, 0, 9]


def test_ids_are_one_hot_encoded():
    from ibc_policy import ImageInput
    config = image_config(images=(ImageInput("segmentation", 3, "ids"),), history=1)
    ids = torch.tensor([0, 2, 1]).repeat(16 * 6)[:256].reshape(1, 1, 16, 16)
    x = stack_inputs({"segmentation": ids, "target": torch.zeros(1, 1, dtype=torch.long)},
                     config)
    assert torch.equal(x.images[0].argmax(0), ids[0, 0])
    assert torch.equal(x.images.sum(1), torch.ones(1, 16, 16))


@pytest.mark.parametrize("kind", ["ibc", "mse", "mdn"])
def test_save_load_round_trip(tmp_path, kind):
    config = image_config(kind=kind)
    data = image_data()
    policy = make_policy(config, SamplerConfig(samples=64))
    fit_statistics(policy, data, 0.05, torch.Generator().manual_seed(0))
    policy.save(tmp_path / "p")
    loaded = load_policy(tmp_path / "p")
    assert type(loaded) is type(policy) and loaded.config == config
    assert loaded.sampler == policy.sampler
    for (k, v), (k2, v2) in zip(policy.state_dict().items(), loaded.state_dict().items(),
                                strict=True):
        assert k == k2 and torch.equal(v, v2)
    obs = {"rgb": data.observations["rgb"][:3], "target": data.observations["target"][:3]}
    policy.seed(0)
    loaded.seed(0)
    assert np.array_equal(policy.predict(obs)[0], loaded.predict(obs)[0])
    bounds = json.loads((tmp_path / "p" / "policy.json").read_text())["counter_example_bounds"]
    assert np.all(np.array(bounds["low"]) >= -0.1 - 1e-6)
    assert np.all(np.array(bounds["low"]) < np.array(bounds["high"]))


def test_mse_and_ibc_load_as_their_own_class(tmp_path):
    make_policy(state_config(kind="mse")).save(tmp_path / "m")
    assert isinstance(MSEPolicy.load(tmp_path / "m"), MSEPolicy)
    with pytest.raises(PolicyFileError, match="not a IBCPolicy"):
        IBCPolicy.load(tmp_path / "m")


def test_a_version_1_file_loads_with_the_same_dfo(tmp_path):
    """Version 1 counted DFO's resampling rounds, each followed by a scoring, after a first
    scoring: its iterations=3 is version 2's iterations=4."""
    make_policy(state_config(), SamplerConfig(iterations=3)).save(tmp_path / "p")
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    meta["format_version"] = 1
    (tmp_path / "p" / "policy.json").write_text(json.dumps(meta))
    assert load_policy(tmp_path / "p").sampler.iterations == 4
    assert load_policy(tmp_path / "p", sampler=SamplerConfig(iterations=2)).sampler.iterations \
        == 2  # an explicit sampler still wins


def test_bad_files_get_clear_errors(tmp_path):
    with pytest.raises(PolicyFileError, match="is not a saved policy"):
        load_policy(tmp_path / "nothing")
    make_policy(state_config()).save(tmp_path / "p")
    weights = tmp_path / "p" / "policy.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(PolicyFileError, match="damaged or not safetensors"):
        load_policy(tmp_path / "p")
    make_policy(state_config()).save(tmp_path / "q")
    meta = json.loads((tmp_path / "q" / "policy.json").read_text())
    meta["format_version"] = 99
    (tmp_path / "q" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="format version 99"):
        load_policy(tmp_path / "q")
    make_policy(state_config(head_width=32)).save(tmp_path / "r")
    meta = json.loads((tmp_path / "r" / "policy.json").read_text())
    meta["config"]["head_width"] = 64
    (tmp_path / "r" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="does not match"):
        load_policy(tmp_path / "r")
    (tmp_path / "r" / "policy.json").write_text("{not json")
    with pytest.raises(PolicyFileError, match="not a policy config"):
        load_policy(tmp_path / "r")


def test_bad_observations_get_clear_errors():
    policy = make_policy(state_config())
    with pytest.raises(KeyError, match="lacks keys \\['state'\\]"):
        policy.predict({"target": np.int64(0)})
    with pytest.raises(ValueError, match="'state' must be"):
        policy.predict({"state": np.zeros(3, np.float32), "target": np.int64(0)})
    with pytest.raises(ValueError, match="NaN"):
        policy.predict({"state": np.full(4, np.nan, np.float32), "target": np.int64(0)})
    with pytest.raises(ValueError, match="target must be in"):
        policy.predict({"state": np.zeros(4, np.float32), "target": np.int64(5)})


@pytest.mark.parametrize("bad, match", [
    ({"kind": "svm"}, "kind must be one of"),
    ({"history": 0}, "history must be > 0"),
    ({"images": (), "state_key": None}, "needs images, tokens or a state_key"),
    ({"image_size": (8, 8)}, "image_size must be"),
    ({"action_low": (0.1, 0.1)}, "below action_high"),
])
def test_bad_configs_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        PolicyConfig(**{"image_size": (16, 16), **bad})


def test_bf16_scoring_picks_nearly_the_same_actions(trained):
    policy, data = trained
    obs = _obs(data, np.arange(8))
    policy.seed(0)
    full, _ = policy.predict(obs)
    bf16 = make_policy(policy.config, SamplerConfig(bf16=True))
    bf16.load_state_dict(policy.state_dict())
    bf16.seed(0)
    half, _ = bf16.predict(obs)
    assert half.dtype == np.float32 and np.abs(full - half).max() < 0.01


def test_goal_slice_feeds_the_goal_objects_entries_again():
    from ibc_policy.networks import ObservationEncoder
    config = state_config(num_targets=2, goal_slice=(0, 2), history=2)
    encoder = ObservationEncoder(config)
    state = torch.arange(2 * 2 * 4, dtype=torch.float32).reshape(2, 8)  # [B, T * D]
    goal = encoder._goal_object(state, torch.tensor([0, 1]))
    # frame t of row b is state[b, 4t:4t+4]; object k is its entries 2k, 2k+1
    assert goal.tolist() == [[0, 1, 4, 5], [10, 11, 14, 15]]
    with pytest.raises(ValueError, match="does not fit"):
        state_config(num_targets=2, goal_slice=(1, 2))


def test_goal_channel_stacks_the_goal_objects_mask_again_in_every_frame():
    from ibc_policy import ImageInput
    config = image_config(images=(ImageInput("rgb", 3, "hwc"), ImageInput("seg", 4, "ids")),
                          goal_channel=4, num_targets=2, history=2)  # ids 1, 2 are blocks
    assert (config.input_channels, config.image_channels) == (7, 8)
    seg = torch.zeros(2, 2, 16, 16, dtype=torch.uint8)
    seg[:, 0, :4] = 1  # block 0 on the top rows of frame 0, block 1 on the bottom rows
    seg[:, 1, -4:] = 2
    history = {"rgb": torch.zeros(2, 2, 16, 16, 3, dtype=torch.uint8), "seg": seg,
               "target": torch.tensor([[0, 0], [1, 1]])}
    images = stack_inputs(history, config).images.reshape(2, 2, 8, 16, 16)
    goal = images[:, :, -1]
    torch.testing.assert_close(goal[0], (seg[0] == 1).float())  # row 0's goal: block 0
    torch.testing.assert_close(goal[1], (seg[1] == 2).float())
    torch.testing.assert_close(goal[0], images[0, :, 3 + 1])  # = its one-hot channel
    with pytest.raises(ValueError, match="goal_channel 6 does not fit"):
        image_config(images=config.images, goal_channel=6, num_targets=2)


def test_goal_film_starts_as_the_plain_encoder_and_learns_a_target_dependent_image_code():
    from ibc_policy.networks import ConvMaxpool
    torch.manual_seed(0)
    plain, film = ConvMaxpool(3, (4, 8)), ConvMaxpool(3, (4, 8), conditions=2)
    film.net.load_state_dict(plain.net.state_dict())  # the same names as a saved policy's
    x, target = torch.randn(2, 3, 16, 16), torch.tensor([0, 1])
    torch.testing.assert_close(film(x, target), plain(x))  # identity at initialisation
    with torch.no_grad():
        film.films[0].weight[1, 0] = 1.0  # target 1 doubles channel 0 of the first stage
    same = torch.cat([x[:1], x[:1]])
    out = film(same, target)
    assert not torch.allclose(out[0], out[1])  # one frame, two goals: two codes
    torch.testing.assert_close(out[0], plain(x[:1])[0])
    with pytest.raises(ValueError, match="goal_film and keypoints act on the image encoder"):
        state_config(goal_film=True)


def test_keypoints_read_where_each_channel_fires():
    from ibc_policy.networks import ConvMaxpool, spatial_softmax
    x = torch.zeros(1, 2, 4, 8)
    x[0, 0, 0, 7] = 50.0  # channel 0 fires top right, channel 1 bottom left
    x[0, 1, 3, 0] = 50.0
    torch.testing.assert_close(spatial_softmax(x), torch.tensor([[-1.0, 1.0, 1.0, -1.0]]))
    flat = spatial_softmax(torch.zeros(1, 1, 4, 8))  # no peak: the centre
    torch.testing.assert_close(flat, torch.zeros(1, 2), atol=1e-6, rtol=0)
    encoder = ConvMaxpool(3, (4, 8), keypoints=True)
    assert encoder(torch.randn(2, 3, 16, 32)).shape == (2, 3 * 8) and encoder.out_dim == 24
    policy = make_policy(image_config(keypoints=True), SamplerConfig(samples=16))
    action, _ = policy.predict({"rgb": np.zeros((16, 16, 3), np.uint8), "target": 1})
    assert action.shape == (2,)


def test_a_trunk_maps_the_whole_embedding_and_none_is_the_concatenation():
    from ibc_policy.networks import ObservationEncoder
    plain = ObservationEncoder(state_config(num_targets=2))
    assert len(plain.trunk) == 0 and plain.out_dim == plain.config.state_width + 2
    deep = ObservationEncoder(state_config(num_targets=2, trunk_layers=2, trunk_width=24))
    assert deep.out_dim == 24 and sum(isinstance(m, torch.nn.Linear) for m in deep.trunk) == 2
    out = deep(None, torch.zeros(3, deep.config.state_dim * deep.config.history), None,
               torch.tensor([0, 1, 1]))
    assert out.shape == (3, 24) and (out >= 0).all()  # ends in a ReLU
    with pytest.raises(ValueError, match="trunk_layers must be >= 0, got -1"):
        state_config(trunk_layers=-1)


def test_a_trunk_policy_saves_and_loads_and_learns(tmp_path):
    data = state_data()
    config = state_config(kind="mse", trunk_layers=2, trunk_width=32)
    policy = train(config, TrainConfig(steps=60, batch_size=32, log_every=20, device="cpu"),
                   data, tmp_path / "run")
    again = load_policy(tmp_path / "run" / "final")
    assert again.config.trunk_layers == 2
    obs = _obs(data, np.arange(16))
    policy.seed(0), again.seed(0)
    np.testing.assert_allclose(again.predict(obs)[0], policy.predict(obs)[0], atol=1e-6)
    lines = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    losses = [m["train/loss"] for m in lines if "train/loss" in m]
    assert losses[-1] < losses[0], losses


def test_the_setpoint_is_read_beside_the_effector_frame_by_frame():
    config = state_config(use_effector=True, use_setpoint=True)
    assert config.keys[-2:] == ("effector_translation", "effector_target_translation")
    b, t = 2, config.history
    effector = torch.arange(b * t * 2, dtype=torch.float32).reshape(b, t, 2)
    history = {"state": torch.zeros(b, t, config.state_dim), "target": torch.zeros(b, t),
               "effector_translation": effector, "effector_target_translation": -effector}
    x = stack_inputs(history, config)
    assert x.effector.shape == (b, t * 4)
    assert x.effector[0].tolist() == [0, 1, -0, -1, 2, 3, -2, -3]
    from ibc_policy.networks import ObservationEncoder
    plain = ObservationEncoder(state_config(use_effector=True))
    assert ObservationEncoder(config).out_dim == plain.out_dim + 2 * t
    with pytest.raises(ValueError, match="use_setpoint reads the set-point beside the effector"):
        state_config(use_setpoint=True)
