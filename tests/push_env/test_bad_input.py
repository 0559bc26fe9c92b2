import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

from push_env import BlockPushEnv
from push_env.sampling import sample_layout


@pytest.mark.parametrize("action", [
    [np.nan, 0.0], [0.0, np.inf], [-np.inf, 0.0],
])
def test_non_finite_action_raises(action, make_env):
    env = make_env("BlockPush1-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array(action, np.float32))


@pytest.mark.parametrize("action", [[0.0], [0.0, 0.0, 0.0], [[0.0, 0.0]], "up"])
def test_wrongly_shaped_action_raises(action, make_env):
    env = make_env("BlockPush1-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape|numeric"):
        env.step(action)


@pytest.mark.parametrize("action", [
    np.array([0.01 + 0j, 0.0]), np.array([True, False]), np.array(["0.1", "0"]),
    [0.05, None],
])
def test_non_real_action_dtypes_are_refused(action, make_env):
    env = make_env("BlockPush1-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="real numeric"):
        env.step(action)


def test_integer_actions_are_accepted(make_env):
    env = make_env("BlockPush1-v0").unwrapped
    obs, _ = env.reset(seed=0)
    start = obs["effector_target_translation"].astype(np.float64)
    obs, *_ = env.step(np.array([0, 0], np.int64))
    np.testing.assert_allclose(obs["effector_target_translation"], start, atol=1e-7)


@pytest.mark.parametrize("value", ["yes", 1, None, "False"])
def test_segmentation_flag_must_be_a_bool(value):
    with pytest.raises(TypeError, match="segmentation must be a bool"):
        gym.make("BlockPush1-v0", segmentation=value)


@pytest.mark.parametrize("call", ["step", "reset", "segmentation", "state"])
def test_calls_after_close_raise_clearly(call):
    env = gym.make("BlockPush1-v0", image_size=(16, 16)).unwrapped
    env.reset(seed=0)
    env.close()
    args = {"step": (np.zeros(2, np.float32),)}.get(call, ())
    with pytest.raises(RuntimeError, match=rf"{call}\(\) called after close"):
        getattr(env, call)(*args)


@pytest.mark.parametrize("action", [[-5.0, 5.0], [5.0, -5.0], [0.3, 0.02]])
def test_action_outside_box_is_clipped(make_env, action):
    """Each axis of the action is clipped to 0.1 m, then the set-point to the board."""
    env = make_env("BlockPush1-v0")
    obs, _ = env.reset(seed=0)
    start = obs["effector_target_translation"].astype(np.float64)
    obs, *_ = env.step(np.array(action, np.float32))
    step = np.clip(np.array(action, np.float32).astype(np.float64), -0.1, 0.1)
    expected = np.clip(start + step, [0.15, -0.3048], [0.60, 0.3048])
    assert np.all(np.abs(start + step - expected) < 1e-9)  # this seed stays inside the board
    np.testing.assert_allclose(obs["effector_target_translation"], expected, atol=1e-6)


def test_setpoint_is_clipped_to_the_board_per_axis(make_env):
    env = make_env("BlockPush1-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(6):  # walk to x = 0.15 while y stays put
        obs, *_ = env.step(np.array([-0.1, 0.0], np.float32))
    y = float(obs["effector_target_translation"][1])
    np.testing.assert_allclose(obs["effector_target_translation"], [0.15, y], atol=1e-6)
    obs, *_ = env.step(np.array([-0.1, 0.07], np.float32))
    np.testing.assert_allclose(obs["effector_target_translation"], [0.15, y + 0.07], atol=1e-6)


def test_setpoint_stays_on_board(make_env):
    env = make_env("BlockPush1-v0")
    env.reset(seed=0)
    for _ in range(8):
        obs, *_ = env.step(np.array([0.1, 0.1], np.float32))
    np.testing.assert_allclose(obs["effector_target_translation"], [0.60, 0.3048], atol=1e-6)


def test_step_before_reset_raises():
    env = BlockPushEnv(image_size=(16, 16))
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(2, np.float32))
    finally:
        env.close()


def test_unknown_keyword_raises_at_make():
    with pytest.raises(TypeError, match="colour"):
        gym.make("BlockPush4-v0", colour="red")


@pytest.mark.parametrize("blocks", [("purple_cube",), ("red_triangle",), ("bluecube",), ()])
def test_bad_block_names_raise_at_make(blocks):
    with pytest.raises(ValueError, match="block"):
        gym.make("BlockPush4-v0", blocks=blocks)


def test_duplicate_blocks_raise():
    with pytest.raises(ValueError, match="distinct"):
        BlockPushEnv(blocks=("red_moon", "red_moon"), image_size=(16, 16))


def test_target_not_in_scene_raises():
    with pytest.raises(ValueError, match="yellow_star"):
        gym.make("BlockPush4-v0", target="yellow_star")


@pytest.mark.parametrize("size", [(0, 64), (64,), (32.5, 64), (-1, -1), "big", (4096, 64)])
def test_bad_image_size_raises_at_make(size):
    with pytest.raises(ValueError, match="image_size"):
        gym.make("BlockPush1-v0", image_size=size)


def test_bad_render_mode_raises():
    with pytest.raises(ValueError, match="render_mode"):
        BlockPushEnv(render_mode="video", image_size=(16, 16))


def test_impossible_layout_raises_clearly():
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError, match="could not place 80 blocks"):
        sample_layout(rng, ["cube"] * 80, target=0)


def test_a_registered_id_keeps_its_block_count():
    with pytest.raises(ValueError, match="this env id has 4 blocks.*names 1"):
        gym.make("BlockPush4-v0", blocks=("blue_cube",))
    env = gym.make("BlockPush4-v0", image_size=(8, 8),
                   blocks=("red_pentagon", "blue_moon", "green_cube", "yellow_star"))
    assert env.unwrapped.block_names[0] == "red_pentagon"  # another choice of 4 is fine
    env.close()


@pytest.mark.parametrize(("duplicate", "unwrap"), [
    (copy.deepcopy, False), (pickle.dumps, False), (copy.deepcopy, True), (pickle.dumps, True),
    (copy.copy, True),  # a shallow copy of a wrapper is only another handle on the same env
])
def test_an_env_refuses_copies_that_would_share_its_simulator(duplicate, unwrap, make_env):
    env = make_env("BlockPush1-v0")
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"BlockPush1-v0 cannot be copied or pickled.*"
                                        r"gym\.make\('BlockPush1-v0'"):
        duplicate(env.unwrapped if unwrap else env)
    env.step(np.zeros(2, np.float32))  # the original still works
