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
