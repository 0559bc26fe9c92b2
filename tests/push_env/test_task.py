"""Success, termination and truncation; the rod stays put; the reset distribution."""

import numpy as np
import pytest

from push_env.sampling import MIN_TARGET_TO_ROD


def _move_target_next_to_rod(env, offset):
    base = env.unwrapped
    block_xy, block_yaw = base.scene.block_poses()
    block_xy[base.target_index] = base.scene.rod_xy() + np.asarray(offset)
    base.scene.place_blocks(block_xy, block_yaw)


def test_success_terminates_with_reward_one(make_env):
    env = make_env("BlockPush4-v0")
    env.reset(seed=0)
    _move_target_next_to_rod(env, (0.04, 0.0))
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert info["distance_to_goal"] < 0.05
    assert (reward, terminated, truncated, info["success"]) == (1.0, True, False, True)


def test_just_outside_the_radius_is_not_success(make_env):
    env = make_env("BlockPush4-v0")
    env.reset(seed=0)
    _move_target_next_to_rod(env, (0.0, 0.06))
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert info["distance_to_goal"] > 0.05
    assert (reward, terminated, info["success"]) == (0.0, False, False)


def test_truncated_after_200_steps(make_env):
    env = make_env("BlockPush1-v0", image_size=(8, 8))
    env.reset(seed=1)
    for t in range(200):
        _, reward, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated and reward == 0.0
        assert truncated == (t == 199)


@pytest.mark.parametrize("env_id", ["BlockPush1-v0", "BlockPush8-v0"])
def test_no_episode_starts_solved(env_id, make_env):
    env = make_env(env_id, image_size=(8, 8))
    for seed in range(30):
        _, info = env.reset(seed=seed)
        assert info["distance_to_goal"] >= MIN_TARGET_TO_ROD - 0.005  # settling may nudge
        assert not info["success"]


def test_blocks_start_apart_and_on_the_board(make_env):
    env = make_env("BlockPush8-v0", image_size=(8, 8))
    for seed in range(10):
        _, info = env.reset(seed=seed)
        xy = info["block_translations"]
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
        assert gaps.min() > 0.04
        assert np.all((xy[:, 0] > 0.2) & (xy[:, 0] < 0.55) & (np.abs(xy[:, 1]) < 0.26))


def test_rod_cannot_be_moved(make_env):
    env = make_env("BlockPush1-v0", image_size=(8, 8))
    _, info = env.reset(seed=2)
    rod = info["rod_translation"].copy()
    # Drive the effector back and forth through the rod's position.
    for _ in range(3):
        for _ in range(12):
            toward_rod = np.clip(rod - info["effector_translation"], -0.1, 0.1)
            obs, *_, info = env.step(toward_rod.astype(np.float32))
        for _ in range(3):
            obs, *_, info = env.step(np.array([0.1, 0.1], np.float32))
    np.testing.assert_array_equal(info["rod_translation"], rod)


def test_effector_tracks_setpoint(make_env):
    env = make_env("BlockPush1-v0", image_size=(8, 8))
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.03, 0.0], np.float32))
    for _ in range(3):
        obs, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(obs["effector_translation"], obs["effector_target_translation"],
                               atol=0.01)
