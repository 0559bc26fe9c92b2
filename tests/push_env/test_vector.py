import gymnasium as gym
import numpy as np

import push_env  # noqa: F401


def test_async_vector_env_steps_and_autoresets():
    envs = gym.vector.AsyncVectorEnv([
        lambda: gym.make("BlockPush4-v0", image_size=(16, 24), max_episode_steps=3)
        for _ in range(2)
    ])
    try:
        obs, info = envs.reset(seed=[10, 11])
        assert obs["rgb"].shape == (2, 16, 24, 3)
        assert obs["target"].shape == (2,)
        assert info["block_translations"].shape == (2, 4, 2)
        assert not np.array_equal(obs["rgb"][0], obs["rgb"][1])
        zero = np.zeros((2, 2), np.float32)
        for t in range(3):
            obs, reward, terminated, truncated, info = envs.step(zero)
            assert truncated.tolist() == [t == 2, t == 2]
        last = info["block_translations"].copy()
        # Gymnasium 1.x autoresets on the next step: a reset observation, no reward.
        obs, reward, terminated, truncated, info = envs.step(zero)
        assert reward.tolist() == [0.0, 0.0]
        assert not terminated.any() and not truncated.any()
        assert not np.allclose(info["block_translations"], last)
        obs, reward, terminated, truncated, info = envs.step(zero)
        assert not truncated.any()
    finally:
        envs.close()


def test_vector_env_matches_single_env_by_seed():
    single = gym.make("BlockPush4-v0", image_size=(16, 24))
    envs = gym.vector.AsyncVectorEnv([
        lambda: gym.make("BlockPush4-v0", image_size=(16, 24)) for _ in range(2)])
    try:
        obs, _ = envs.reset(seed=[5, 6])
        for i, seed in enumerate((5, 6)):
            ref, _ = single.reset(seed=seed)
            np.testing.assert_array_equal(obs["rgb"][i], ref["rgb"])
    finally:
        envs.close()
        single.close()
