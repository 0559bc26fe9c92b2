import gymnasium as gym
import pytest

import push_env  # noqa: F401  (registers the envs)

SMALL = (32, 64)
ENV_IDS = ("BlockPush1-v0", "BlockPush4-v0", "BlockPush8-v0")


@pytest.fixture
def make_env():
    """Make envs at a tiny image size and close them after the test."""
    made = []

    def factory(env_id: str = "BlockPush4-v0", **kwargs):
        kwargs.setdefault("image_size", SMALL)
        env = gym.make(env_id, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
