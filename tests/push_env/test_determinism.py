import numpy as np


def _rollout(env, seed, n_steps=6):
    obs, info = env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-0.1, 0.1, size=(n_steps, 2)).astype(np.float32)
    frames = [obs["rgb"].copy()]
    states = [info["block_translations"].copy()]
    for a in actions:
        obs, _, _, _, info = env.step(a)
        frames.append(obs["rgb"].copy())
        states.append(np.concatenate([info["block_translations"].ravel(),
                                      info["effector_translation"]]))
    return frames, states, int(obs["target"])


def test_same_seed_same_episode_across_envs(make_env):
    a, b = make_env("BlockPush8-v0"), make_env("BlockPush8-v0")
    fa, sa, ta = _rollout(a, seed=7)
    fb, sb, tb = _rollout(b, seed=7)
    assert ta == tb
    for x, y in zip(fa, fb, strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(sa, sb, strict=True):
        np.testing.assert_array_equal(x, y)


def test_reseeding_the_same_env_replays(make_env):
    env = make_env("BlockPush4-v0")
    fa, sa, _ = _rollout(env, seed=3)
    _rollout(env, seed=4)  # something else in between
    fb, sb, _ = _rollout(env, seed=3)
    for x, y in zip(fa + sa, fb + sb, strict=True):
        np.testing.assert_array_equal(x, y)


def test_different_seeds_give_different_scenes(make_env):
    env = make_env("BlockPush8-v0")
    layouts = []
    for seed in range(5):
        _, info = env.reset(seed=seed)
        layouts.append(np.concatenate([info["block_translations"].ravel(),
                                       info["rod_translation"]]))
    for i in range(5):
        for j in range(i + 1, 5):
            assert not np.allclose(layouts[i], layouts[j])


def test_replay_after_many_episodes_of_any_length(make_env):
    """Nothing of earlier episodes (contacts, sleep timers, body order) leaks into a reset."""
    fresh = make_env("BlockPush8-v0", image_size=(8, 8))
    _, reference, _ = _rollout(fresh, seed=11, n_steps=12)
    used = make_env("BlockPush8-v0", image_size=(8, 8))
    for seed, n_steps in [(1, 3), (2, 25), (3, 1), (4, 8), (5, 2)]:
        _rollout(used, seed=seed, n_steps=n_steps)
        _, states, _ = _rollout(used, seed=11, n_steps=12)
        for x, y in zip(states, reference, strict=True):
            np.testing.assert_array_equal(x, y)
