"""train_policy.py / eval_policy.py on frozen-encoder features (slot, rgb+slot, ae, rgb+ae,
moco, slot-tokens): one float16 encoding for the dataset's cache and the env, end to end."""

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig, save_checkpoint
from slot_repr.autoencoder import AutoencoderConfig
from slot_repr.moco import MoCoConfig
from slot_repr.registry import build
from slot_repr.wrappers.vector import FeatureWrapper

TOOLS = Path(__file__).resolve().parents[2] / "tools"
from test_policy_tools import _run  # noqa: E402

import slots4robots  # noqa: E402
import slots4robots.inputs as pi  # noqa: E402


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("frozen") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=4, image_size=(32, 64), out=out))
    return out


@pytest.fixture(scope="module")
def encoder(tmp_path_factory):
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(16, 32), num_slots=2, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(4, 8), decoder_channels=4))
    path = tmp_path_factory.mktemp("enc") / "slot"
    save_checkpoint(path, model, step=0)
    return path


@pytest.fixture(scope="module")
def crop_encoder(tmp_path_factory):
    """A crop-trained Slot Attention model (saved reading tiled, as the committed ones): what
    slot-tokens reads in tiles."""
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(SlotAttentionConfig.of(
        image_size=(16, 32), num_slots=3, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(4, 8), decoder_channels=4, train_crop=(8, 8), inference="tiled"))
    path = tmp_path_factory.mktemp("enc") / "crop"
    save_checkpoint(path, model, step=0)
    return path


TINY = ("--network.head-width", 16, "--network.spatial-channels", 4, 4,
        "--network.spatial-strides", 1, 2, "--network.spatial-keypoints", 4, "--train.steps", 3,
        "--train.batch-size", 4, "--train.counter-examples", 4, "--train.device", "cpu",
        "--feature-size", 16, 32)


def _eval(policy, out, episodes=2, check=True):
    return _run("eval_policy", "--policy", policy, "--env", "BlockPush1-v0", "--num-episodes",
                episodes, "--workers", 1, "--videos", 0, "--device", "cpu", "--out", out,
                check=check, here=True)


@pytest.mark.slow
def test_a_slot_policy_trains_and_evaluates_from_its_folder_alone(demos, encoder, tmp_path):
    out = tmp_path / "slot"
    _run("train_policy", "--data", demos, "--representation", "slot", "--encoder", encoder,
         "--out", out, "--eval-episodes", 1, "--train.eval-every", 3, "--eval-workers", 1,
         *TINY, here=True)
    metrics = [json.loads(s) for s in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("eval/success_rate" in m for m in metrics)  # rolled out with the features
    run = json.loads((out / "run.json").read_text())
    encoding = run["encoding"]
    assert encoding["output"] == "slot_features" and encoding["feature_size"] == [16, 32]
    assert (demos / "feature_cache" / f"{encoding['cache_key']}.npy").is_file()
    assert run["policy"]["images"] == [{"key": "slot_features", "channels": 4, "layout": "chw"}]
    assert run["policy"]["image_size"] == [16, 32]
    # the saved policy folder alone: its encoding.json names the encoder
    alone = tmp_path / "copied"
    shutil.copytree(out / "best", alone)
    _eval(alone, tmp_path / "eval")
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["num_episodes"] == 2
    # from Python: the policy and its env with the features added
    policy, env = slots4robots.load(alone)
    obs, _ = env.reset(seed=0)
    assert obs["slot_features"].shape == (4, 16, 32)
    assert policy.predict(obs, None, episode_start=np.array([True]))[0].shape == (2,)
    env.close()
    # a second run on the same data and encoder reads the cache (same key)
    _run("train_policy", "--data", demos, "--representation", "slot", "--encoder", encoder,
         "--out", tmp_path / "again", "--num-episodes", 2, *TINY, here=True)
    again = json.loads((tmp_path / "again" / "run.json").read_text())["encoding"]
    assert again["cache_key"] == encoding["cache_key"]
    assert len(list((demos / "feature_cache").glob("*.npy"))) == 1
    # a missing encoder is named
    moved = encoder.with_name("moved")
    encoder.rename(moved)
    try:
        missing = _eval(alone, tmp_path / "eval2", check=False)
    finally:
        moved.rename(encoder)
    assert missing.returncode == 2 and f"encoder {encoder} does not exist" in missing.stderr


@pytest.mark.slow
@pytest.mark.parametrize("frame", ["image", "effector"])
def test_a_slot_token_policy_trains_and_evaluates_from_its_folder_alone(demos, crop_encoder,
                                                                          tmp_path, frame):
    out = tmp_path / "tokens"
    _run("train_policy", "--data", demos, "--representation", "slot-tokens", "--encoder",
         crop_encoder, "--out", out, "--eval-episodes", 1, "--train.eval-every", 3,
         "--eval-workers", 1, "--network.token-width", 8, "--token-frame", frame,
         "--network.use-effector", *TINY, here=True)
    run = json.loads((out / "run.json").read_text())
    encoding = run["encoding"]
    assert encoding["output"] == "slot_tokens" and encoding["reading"] == pi.READINGS[
        "slot-tokens"] and encoding["feature_size"] is None
    tokens = run["policy"]["tokens"]
    assert run["policy"]["images"] == [] and (tokens["key"], tokens["count"], tokens[
        "width"], tokens["egocentric"]) == ("slot_tokens", 32, 4 + 4, frame == "effector")
    assert (tokens["board_from_image"] is None) == (frame == "image")  # the camera's, saved
    alone = tmp_path / "copied"
    shutil.copytree(out / "best", alone)
    _eval(alone, tmp_path / "eval")
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["num_episodes"] == 2


@pytest.fixture(scope="module")
def baselines(tmp_path_factory):
    """Tiny untrained autoencoder and MoCo encoders, by representation family."""
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("baselines")
    configs = {"ae": AutoencoderConfig(image_size=(16, 32), channels=4, latent_dim=4,
                                       decoder_grid=(4, 8), decoder_channels=4),
               "moco": MoCoConfig(image_size=(16, 32), channels=4, hidden_dim=8, embed_dim=4,
                                  queue_size=8)}
    for name, config in configs.items():
        save_checkpoint(folder / name, build(config), step=0)
    return {name: folder / name for name in configs}


@pytest.mark.parametrize("representation, channels", [("rgb+ae", 3 + 4), ("moco", 4)])
def test_autoencoder_and_moco_policies_train(demos, baselines, tmp_path, representation,
                                             channels):
    out = tmp_path / "run"
    _run("train_policy", "--data", demos, "--representation", representation, "--encoder",
         baselines[representation.split("+")[-1]], "--out", out, *TINY, here=True)
    run = json.loads((out / "run.json").read_text())
    key = representation.split("+")[-1] + "_features"
    assert run["policy"]["images"] == [{"key": key, "channels": channels, "layout": "chw"}]
    assert json.loads((out / "final" / pi.ENCODING_FILE).read_text())["output"] == key


def test_an_encoded_representation_needs_the_encoder(demos, tmp_path):
    done = _run("train_policy", "--data", demos, "--representation", "rgb+slot", "--out",
                tmp_path / "x", check=False, here=True)
    assert done.returncode == 2
    assert "--representation rgb+slot reads a frozen encoder's features: pass --encoder" \
        in done.stderr
    assert not (tmp_path / "x").exists()


def test_the_token_reading_can_be_set_and_only_for_tokens(demos, encoder, crop_encoder):
    ds = open_demos(demos)
    record = pi.encoding_record("slot-tokens", crop_encoder, ds, None, {"tile_segments": 12})
    assert record["reading"] == {**pi.READINGS["slot-tokens"], "tile_segments": 12}
    features = pi.frozen_features(record, "cpu")
    assert features.space.shape == (12, 4 + 4)
    gated = pi.encoding_record("slot-tokens", crop_encoder, ds, None,
                               {"tile_segments": 12, "tile_merge_colour": 0.15})
    assert gated["reading"]["tile_merge_colour"] == 0.15
    # another cache entry; without the gate the settings (so the cache keys) are as before it
    assert pi.frozen_features(gated, "cpu").settings()["reading"]["tile_merge_colour"] == 0.15
    assert "tile_merge_colour" not in features.settings()["reading"]
    with pytest.raises(ValueError, match="--representation slot reads no segments"):
        pi.encoding_record("slot", encoder, ds, None, {"tile_segments": 12})


def test_tokens_read_with_the_encoders_mask_head_at_another_stride(demos, crop_encoder,
                                                                    tmp_path):
    """--token-inference fast-head reads the tiles' masks with a mask head
    (tools/train_mask_head.py), --tile-stride sets the tiles' spacing; both are the encoding's
    reading, and a model without a head is refused in one line."""
    head = tmp_path / "head"
    _run("train_mask_head", "--run", crop_encoder, "--data", demos, "--out", head,
         "--episodes", 1, "--frames", 4, "--steps", 2, "--log-every", 1, here=True)
    out = tmp_path / "tokens"
    _run("train_policy", "--data", demos, "--representation", "slot-tokens", "--encoder", head,
         "--out", out, "--token-inference", "fast-head", "--tile-stride", 6,
         "--network.token-width", 8, *TINY, here=True)
    reading = json.loads((out / "run.json").read_text())["encoding"]["reading"]
    assert reading == {**pi.READINGS["slot-tokens"], "inference": "fast-head", "tile_stride": 6}
    refused = _run("train_policy", "--data", demos, "--representation", "slot-tokens",
                   "--encoder", crop_encoder, "--out", tmp_path / "x", "--token-inference",
                   "fast-head", *TINY, check=False, here=True)
    assert refused.returncode == 2 and "tools/train_mask_head.py" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


def test_encoder_kind_and_rgb_concatenation(demos, encoder):
    ds = open_demos(demos)
    with pytest.raises(ValueError, match="--representation ae cannot read the encoder"):
        pi.frozen_features(pi.encoding_record("ae", encoder, ds, (16, 32)), "cpu")
    record = pi.encoding_record("rgb+slot", encoder, ds, "native")
    inputs = pi.policy_inputs("rgb+slot", ds, pi.frozen_features(record, "cpu"))
    assert inputs["images"] == (pi.ImageInput("slot_features", 3 + 4, "chw"),)
    assert inputs["image_size"] == (16, 32)  # the encoder's own map size


class ReplayEnv(gym.Env):
    """Gives a list of frames, one per step."""

    def __init__(self, frames):
        self.frames = frames
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, frames.shape[1:], np.uint8), "target": spaces.Discrete(1)})
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return {"rgb": self.frames[0], "target": 0}, {}

    def step(self, action):
        self.t += 1
        return {"rgb": self.frames[self.t], "target": 0}, 0.0, False, False, {}


@pytest.mark.parametrize("representation", ["slot", "rgb+slot", "ae", "rgb+ae", "moco",
                                            "slot-tokens"])
def test_dataset_frames_encode_in_an_env_as_in_the_cache(demos, encoder, crop_encoder,
                                                         baselines, tmp_path, representation):
    """The training path (policy_data's cache) and the evaluation path (load_predictor's
    FrozenFeatures around a vector env) give equal float16 values for the same frames."""
    ds = open_demos(demos)
    family = representation.split("+")[-1]
    source = crop_encoder if representation == "slot-tokens" else baselines.get(family,
                                                                                 encoder)
    record = pi.encoding_record(representation, source, ds, (16, 32))
    features = pi.frozen_features(record, "cpu")
    output = pi.ENCODED[representation][0]
    config = pi.PolicyConfig(encoder_channels=(4, 4), **pi.policy_inputs(representation, ds,
                                                                          features))
    data, key = pi.policy_data(ds, config, features, record, tmp_path / "cache")
    cached = data.observations[output]
    assert cached.dtype == np.float16 and key is not None
    # the same steps' frames, replayed through the env-side path of a saved policy
    folder = tmp_path / "policy"
    folder.mkdir()
    (folder / pi.ENCODING_FILE).write_text(json.dumps(record))
    env_side = pi.frozen_features(pi.find_encoding(str(folder)), "cpu")
    episodes = list(ds.episodes())[:2]
    envs = FeatureWrapper(gym.vector.SyncVectorEnv(
        [lambda e=e: ReplayEnv(e.rgb) for e in episodes]), env_side)
    steps = min(e.num_steps for e in episodes)
    obs, _ = envs.reset()
    got = [obs[output]]
    for _ in range(steps - 1):
        got.append(envs.step(np.zeros((2, 2), np.float32))[0][output])
    got = np.stack(got, 1)
    start = [0, episodes[0].num_steps]
    for i in range(2):
        np.testing.assert_array_equal(got[i], cached[start[i]:start[i] + steps])


@pytest.mark.slow
def test_the_readout_attention_tool_scores_a_policy_on_frozen_features(demos, encoder, tmp_path,
                                                                        load_tool, capsys):
    out = tmp_path / "slot-readout"
    _run("train_policy", "--data", demos, "--representation", "slot", "--encoder", encoder,
         "--out", out, "--network.goal-heads", 2, *TINY, here=True)
    tool = load_tool("readout_attention")
    tool.main(tool.Args(policy=str(out), env="BlockPush1-v0", episodes=1, steps=2))
    scored = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert scored["frames"] == 2 and len(scored["goal_heads_on_goal_block"]) == 2
    assert 0 < scored["goal_block_area"] < 0.2  # the env's frames at the encoding's size
