import re

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from slot_repr import (
    AutoencoderConfig,
    AutoencoderFeatureWrapper,
    ConvAutoencoder,
    GTSegmentationWrapper,
    MoCo,
    MoCoConfig,
    MoCoFeatureWrapper,
    SlotAttentionAutoEncoder,
    SlotAttentionConfig,
    SlotFeatureWrapper,
    SlotMaskWrapper,
    SlotTokenWrapper,
    load_encoder,
    save_checkpoint,
    with_reading,
    wrappers,
)
from slot_repr.modules import to_model_input

SIZE = (16, 32)


class FakeEnv(gym.Env):
    """A Dict-observation env with a random uint8 frame, like BlockPush's."""

    def __init__(self, size=(24, 48)):
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (*size, 3), np.uint8), "target": spaces.Discrete(4)})
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def _obs(self):
        return {"rgb": self.np_random.integers(0, 256, self.observation_space["rgb"].shape,
                                               dtype=np.uint8), "target": np.int64(1)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        return self._obs(), 0.0, False, False, {}


def _encoder(kind, tmp_path):
    torch.manual_seed(0)
    model = {
        "slot": lambda: SlotAttentionAutoEncoder(SlotAttentionConfig(
            image_size=SIZE, num_slots=3, channels=8, slot_dim=8, mlp_hidden=8,
            decoder_grid=(4, 8), decoder_channels=8)),
        "ae": lambda: ConvAutoencoder(AutoencoderConfig(
            image_size=SIZE, channels=8, latent_dim=8, decoder_grid=(4, 8), decoder_channels=8)),
        "moco": lambda: MoCo(MoCoConfig(image_size=SIZE, channels=8, hidden_dim=8, embed_dim=8,
                                        queue_size=16)),
    }[kind]()
    save_checkpoint(tmp_path / kind, model, step=0)
    return load_encoder(tmp_path / kind)


@pytest.mark.parametrize(("wrapper", "kind", "key", "shape"), [
    (SlotFeatureWrapper, "slot", "slot_features", (8, 24, 48)),
    (SlotMaskWrapper, "slot", "slot_masks", (3, 24, 48)),
    (AutoencoderFeatureWrapper, "ae", "ae_features", (8, 24, 48)),
    (MoCoFeatureWrapper, "moco", "moco_features", (8, 24, 48)),
])
def test_wrapper_adds_a_key_and_keeps_the_others(tmp_path, wrapper, kind, key, shape):
    env = wrapper(FakeEnv(), _encoder(kind, tmp_path), device="cpu")
    assert isinstance(env, gym.ObservationWrapper)
    assert env.observation_space[key].shape == shape
    assert env.observation_space[key].dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"rgb", "target", key} and obs[key].shape == shape
    assert env.observation_space.contains(obs)
    check_env(env, skip_render_check=True)
    if key == "slot_masks":
        np.testing.assert_allclose(obs[key].sum(0), 1.0, atol=1e-5)


def _expected(encoder, rgb, read, size):
    """What a wrapper should add for uint8 frames ``[N, H, W, 3]``, computed from the encoder
    directly: the frames area-resized to the model, ``read``, bilinear to ``size``."""
    x = F.interpolate(to_model_input(torch.from_numpy(rgb)), size=SIZE, mode="area")
    with torch.no_grad():
        maps = read(encoder, x)
    if size is not None:
        maps = F.interpolate(maps, size=size, mode="bilinear", align_corners=False)
    return maps.numpy()


READ = {"slot_features": lambda model, x: model.features(x),
        "slot_masks": lambda model, x: model.masks(x)}


@pytest.mark.parametrize("key", ["slot_features", "slot_masks"])
@pytest.mark.parametrize(("feature_size", "size"), [(None, (24, 48)), ("native", None),
                                                    ((8, 12), (8, 12))])
def test_wrapper_values_are_the_encoders_output(tmp_path, key, feature_size, size):
    encoder = _encoder("slot", tmp_path)
    single = {"slot_features": SlotFeatureWrapper, "slot_masks": SlotMaskWrapper}[key]
    env = single(FakeEnv(), encoder, feature_size=feature_size, device="cpu")
    obs, _ = env.reset(seed=0)
    expected = _expected(encoder, obs["rgb"][None], READ[key], size)[0]
    assert expected.shape[-2:] == (size or SIZE)  # "native": the model's own 16 x 32 map
    assert env.observation_space[key].shape == expected.shape
    np.testing.assert_allclose(obs[key], expected, atol=1e-5)

    # The vector twin, encoding 3 frames in calls of 2: the same values as one env at a time.
    envs = getattr(wrappers.vector, single.__name__)(
        gym.vector.SyncVectorEnv([FakeEnv] * 3), encoder, feature_size=feature_size,
        device="cpu", batch_size=2)
    batch, _ = envs.reset(seed=1)
    assert envs.observation_space[key].shape == (3, *expected.shape)
    assert envs.observation_space.contains(batch)
    np.testing.assert_allclose(batch[key], _expected(encoder, batch["rgb"], READ[key], size),
                               atol=1e-5)
    for i in range(3):
        one = env.observation({"rgb": batch["rgb"][i], "target": batch["target"][i]})
        np.testing.assert_allclose(batch[key][i], one[key], atol=1e-5)


@pytest.mark.parametrize("bad", [(0, 12), (8,), (8.0, 12), "frame", 16, (True, 4)])
def test_a_bad_feature_size_is_refused_by_name(tmp_path, bad):
    with pytest.raises(ValueError, match=rf"feature_size .*got {re.escape(repr(bad))}"):
        SlotFeatureWrapper(FakeEnv(), _encoder("slot", tmp_path), feature_size=bad,
                           device="cpu")


@pytest.mark.parametrize(("feature_size", "size"), [(None, (24, 48)), ("native", SIZE)])
def test_concat_rgb_prepends_the_scaled_frame(tmp_path, feature_size, size):
    env = SlotFeatureWrapper(FakeEnv(), _encoder("slot", tmp_path), concat_rgb=True,
                             feature_size=feature_size, device="cpu")
    obs, _ = env.reset(seed=0)
    assert obs["slot_features"].shape == (11, *size)
    rgb = torch.from_numpy(obs["rgb"]).permute(2, 0, 1)[None].float() / 255.0
    rgb = F.interpolate(rgb, size=size, mode="area")[0].numpy()  # the identity at (24, 48)
    np.testing.assert_allclose(obs["slot_features"][:3], rgb, atol=1e-6)


def test_vector_wrappers_are_their_own_named_classes(tmp_path):
    encoder = _encoder("slot", tmp_path)
    envs = gym.vector.SyncVectorEnv([FakeEnv for _ in range(2)])
    wrapped = wrappers.vector.SlotFeatureWrapper(envs, encoder, device="cpu")
    assert isinstance(wrapped, wrappers.vector.SlotFeatureWrapper)
    assert isinstance(wrapped, gym.vector.VectorObservationWrapper)
    assert wrapped.single_observation_space["slot_features"].shape == (8, 24, 48)
    obs, _ = wrapped.reset(seed=0)
    assert obs["slot_features"].shape == (2, 8, 24, 48)
    single = SlotFeatureWrapper(FakeEnv(), encoder, device="cpu")
    assert isinstance(single, SlotFeatureWrapper) and isinstance(single, gym.ObservationWrapper)
    with pytest.raises(TypeError, match=r"use slot_repr\.wrappers\.vector\.SlotMaskWrapper"):
        SlotMaskWrapper(envs, encoder)
    with pytest.raises(TypeError, match=r"use slot_repr\.wrappers\.SlotFeatureWrapper"):
        wrappers.vector.SlotFeatureWrapper(FakeEnv(), encoder)


def test_wrong_encoder_or_space_is_refused(tmp_path):
    with pytest.raises(TypeError, match="expected a SlotAttentionAutoEncoder, got ConvAutoencoder"):
        SlotFeatureWrapper(FakeEnv(), _encoder("ae", tmp_path))
    with pytest.raises(TypeError, match="rgb"):
        SlotFeatureWrapper(gym.make("CartPole-v1"), _encoder("slot", tmp_path))
    with pytest.raises(ValueError, match="concat_rgb"):
        SlotMaskWrapper(FakeEnv(), _encoder("slot", tmp_path), concat_rgb=True)


def test_gt_segmentation_wrapper_on_blockpush():
    import push_env  # noqa: F401

    env = GTSegmentationWrapper(gym.make("BlockPush4-v0", image_size=(24, 32), segmentation=True))
    obs, info = env.reset(seed=0)
    masks = obs["gt_masks"]
    assert masks.shape == (8, 24, 32) and masks.dtype == np.uint8
    np.testing.assert_array_equal(masks.sum(0), 1)  # one-hot
    np.testing.assert_array_equal(masks.argmax(0), info["segmentation"])
    obs, *_ = env.step(np.zeros(2, np.float32))
    assert env.observation_space.contains(obs)
    env.close()


def test_sb3_extractor_reads_every_map_channels_first():
    pytest.importorskip("stable_baselines3")
    from slot_repr.sb3 import EncodedObservationExtractor

    space = spaces.Dict({  # no key name says what the layout is
        "features": spaces.Box(-np.inf, np.inf, (5, 6, 7), np.float32),
        "gt_masks": spaces.Box(0, 1, (4, 6, 7), np.uint8),
        "effector": spaces.Box(-1, 1, (2,), np.float32)})
    extractor = EncodedObservationExtractor(space, map_features=16)
    assert extractor.extractors["features"].net[0].in_channels == 5
    assert extractor.extractors["gt_masks"].net[0].in_channels == 4
    assert extractor.features_dim == 16 + 16 + 2
    sample = {k: torch.as_tensor(np.stack([s.sample(), s.sample()])) for k, s in space.items()}
    assert extractor(sample).shape == (2, 34)


def test_ppo_runs_on_slot_features_of_blockpush(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    import push_env  # noqa: F401
    from slot_repr.sb3 import policy_kwargs

    torch.set_num_threads(1)
    env = SlotFeatureWrapper(gym.make("BlockPush4-v0", image_size=SIZE),
                             _encoder("slot", tmp_path), device="cpu")
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=16, n_epochs=1, seed=0,
                policy_kwargs=policy_kwargs(map_features=16), device="cpu")
    model.learn(total_timesteps=32)  # one rollout and one update
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(action)
    env.close()


def _tiled_encoder(tmp_path, inference="fast"):
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(SlotAttentionConfig.of(
        image_size=SIZE, num_slots=3, channels=8, slot_dim=8, mlp_hidden=8, decoder_grid=(4, 8),
        decoder_channels=8, train_crop=(8, 8), crop_context=True, inference=inference,
        tile_segments=40))
    save_checkpoint(tmp_path / inference, model, step=0)
    return load_encoder(tmp_path / inference)


def test_the_object_reading_is_added_in_its_space_with_padding_marked_invalid(tmp_path):
    env = SlotFeatureWrapper(FakeEnv(), _tiled_encoder(tmp_path), device="cpu", objects=True)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    assert space["slots"].shape == (40, 8) and space["slot_centroids"].shape == (40, 2)
    assert space["slot_areas"].shape == (40,) and space["slot_valid"].shape == (40,)
    assert all(space[key].contains(obs[key]) for key in space.spaces)
    valid = obs["slot_valid"].astype(bool)
    # a random 16x32 frame read in 8x8 tiles has some segments, fewer than the 40 entries
    assert 1 <= valid.sum() < 40 and valid[:valid.sum()].all()  # segments first, by area
    assert np.isclose(obs["slot_areas"].sum(), 1.0)  # the segments tile the frame
    assert (obs["slot_areas"][~valid] == 0).all() and (obs["slots"][~valid] == 0).all()
    assert (np.diff(obs["slot_areas"]) <= 1e-7).all()
    assert "slot_features" in obs and obs["slot_features"].shape == (8, 24, 48)


def test_the_object_reading_of_a_whole_frame_model_has_one_entry_a_slot(tmp_path):
    env = SlotFeatureWrapper(FakeEnv(), _encoder("slot", tmp_path), device="cpu", objects=True)
    obs, _ = env.reset(seed=0)
    assert obs["slots"].shape == (3, 8) and obs["slot_valid"].all()
    assert np.isclose(obs["slot_areas"].sum(), 1.0, atol=1e-5)  # soft masks sum to 1
    envs = wrappers.vector.SlotFeatureWrapper(gym.vector.SyncVectorEnv([FakeEnv] * 2),
                                              _encoder("slot", tmp_path), device="cpu",
                                              objects=True)
    batch, _ = envs.reset(seed=0)
    assert batch["slot_centroids"].shape == (2, 3, 2)
    assert envs.single_observation_space["slot_centroids"].contains(batch["slot_centroids"][0])
    with pytest.raises(ValueError, match="objects=True reads a Slot Attention"):
        AutoencoderFeatureWrapper(FakeEnv(), _encoder("ae", tmp_path), objects=True)


def test_the_token_wrapper_packs_the_object_reading_in_its_space(tmp_path):
    encoder = _tiled_encoder(tmp_path)
    env = SlotTokenWrapper(FakeEnv(), encoder, device="cpu")
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space["slot_tokens"].shape == (40, 8 + 4)
    assert env.observation_space["slot_tokens"].contains(obs["slot_tokens"])
    objects = SlotFeatureWrapper(FakeEnv(), encoder, device="cpu", objects=True)
    reading, _ = objects.reset(seed=0)  # the same frame
    tokens = obs["slot_tokens"]
    np.testing.assert_allclose(tokens[:, :8], reading["slots"], atol=1e-6)
    np.testing.assert_allclose(tokens[:, 8:10], reading["slot_centroids"], atol=1e-6)
    np.testing.assert_allclose(tokens[:, 10], reading["slot_areas"], atol=1e-6)
    np.testing.assert_array_equal(tokens[:, 11], reading["slot_valid"])
    with pytest.raises(ValueError, match="concat_rgb applies to feature maps, not to "
                                         "slot_tokens"):
        SlotTokenWrapper(FakeEnv(), encoder, concat_rgb=True)


def test_reading_settings_change_the_reading_not_the_weights(tmp_path):
    encoder = _tiled_encoder(tmp_path, inference="tiled")
    fast = with_reading(encoder, {"inference": "fast", "tile_segments": 12})
    assert fast.config.reading.inference == "fast" and fast.config.reading.tile_segments == 12
    assert encoder.config.reading.inference == "tiled"  # the given model is left as it was
    for (name, a), b in zip(encoder.state_dict().items(), fast.state_dict().values(),
                            strict=True):
        torch.testing.assert_close(a, b, msg=name)
    assert not fast.training and not any(p.requires_grad for p in fast.parameters())
    x = to_model_input(torch.randint(0, 256, (1, *SIZE, 3), dtype=torch.uint8))
    assert fast.read(x)["masks"].shape[1] == 12
    with pytest.raises(ValueError, match=r"among \['inference'.*got \['num_slots'\]"):
        with_reading(encoder, {"num_slots": 4})
    with pytest.raises(TypeError, match="apply to a Slot Attention model, got ConvAutoencoder"):
        with_reading(_encoder("ae", tmp_path), {"inference": "fast"})
