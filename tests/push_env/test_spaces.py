import gymnasium as gym
import numpy as np
import pytest
from conftest import ENV_IDS, SMALL

from push_env import BLOCKS_1, BLOCKS_4, BLOCKS_8

EXPECTED_BLOCKS = dict(zip(ENV_IDS, (BLOCKS_1, BLOCKS_4, BLOCKS_8), strict=True))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_registered_with_time_limit_and_block_set(env_id, make_env):
    assert gym.spec(env_id).max_episode_steps == 200
    env = make_env(env_id)
    assert env.unwrapped.block_names == EXPECTED_BLOCKS[env_id]
    assert env.observation_space["target"].n == len(EXPECTED_BLOCKS[env_id])


def test_paper_block_sets():
    assert BLOCKS_1 == ("blue_cube",)
    assert BLOCKS_4 == ("red_moon", "blue_cube", "green_star", "yellow_pentagon")
    assert set(BLOCKS_8) == set(BLOCKS_4) | {"red_pentagon", "blue_moon", "green_cube",
                                             "yellow_star"}


@pytest.mark.parametrize("size", [SMALL, (24, 24), (40, 56)])
def test_observation_and_action_spaces(size, make_env):
    env = make_env("BlockPush4-v0", image_size=size)
    space = env.observation_space
    assert space["rgb"].shape == (*size, 3) and space["rgb"].dtype == np.uint8
    for key in ("effector_translation", "effector_target_translation"):
        assert space[key].shape == (2,) and space[key].dtype == np.float32
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    np.testing.assert_allclose(env.action_space.low, -0.1)
    np.testing.assert_allclose(env.action_space.high, 0.1)
    obs, info = env.reset(seed=0)
    assert space.contains(obs)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
        assert space.contains(obs)


def test_default_image_is_language_table_size():
    env = gym.make("BlockPush1-v0")
    try:
        assert env.observation_space["rgb"].shape == (180, 320, 3)
        obs, _ = env.reset(seed=0)
        assert obs["rgb"].shape == (180, 320, 3)
    finally:
        env.close()


def test_info_holds_ground_truth(make_env):
    env = make_env("BlockPush8-v0")
    obs, info = env.reset(seed=3)
    assert info["block_translations"].shape == (8, 2)
    assert info["block_yaws"].shape == (8,)
    assert info["effector_translation"].shape == (2,)
    assert info["rod_translation"].shape == (2,)
    assert info["target_name"] == env.unwrapped.block_names[obs["target"]]
    target_xy = info["block_translations"][obs["target"]]
    assert info["distance_to_goal"] == pytest.approx(
        np.linalg.norm(target_xy - info["rod_translation"]))
    assert info["success"] is False and info["is_success"] is False
    np.testing.assert_allclose(obs["effector_translation"], info["effector_translation"],
                               atol=1e-6)


def test_render_returns_the_observation_frame(make_env):
    env = make_env("BlockPush1-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), obs["rgb"])
    obs, *_ = env.step(np.array([0.05, 0.0], np.float32))
    np.testing.assert_array_equal(env.render(), obs["rgb"])


def test_fixed_target(make_env):
    env = make_env("BlockPush8-v0", target="green_star")
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        assert info["target_name"] == "green_star"
        assert env.unwrapped.block_names[obs["target"]] == "green_star"


def test_random_target_varies(make_env):
    env = make_env("BlockPush8-v0")
    targets = {int(env.reset(seed=s)[0]["target"]) for s in range(12)}
    assert len(targets) >= 4
