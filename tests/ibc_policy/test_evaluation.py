"""The evaluation loop counts every episode once and scores it right."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from ibc_policy import (
    ObservationActionPolicy,
    RandomPolicy,
    across_seeds,
    evaluate,
    summarise,
    wilson_interval,
)


class Corridor(gym.Env):
    """Walk right from 0 to 3 in steps of at most 1; even seeds only can reach the goal (odd
    seeds put it out of reach), so a perfect policy succeeds on exactly the even seeds."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (2, 2, 3), np.uint8), "target": spaces.Discrete(3),
            "oracle_action": spaces.Box(-1, 1, (1,), np.float32)})
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)

    def _obs(self):
        frame = np.full((2, 2, 3), self.t, np.uint8)
        return {"rgb": frame, "target": self.target, "oracle_action": np.ones(1, np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t, self.target = 0.0, 0, (seed or 0) % 3
        self.goal = 3.0 if seed is not None and seed % 2 == 0 else 99.0
        return self._obs(), {}

    def step(self, action):
        self.x += float(np.clip(action[0], -1, 1))
        self.t += 1
        success = self.x >= self.goal
        return self._obs(), float(success), success, self.t >= 10, {"is_success": success}


def _envs(n):
    return SyncVectorEnv([Corridor] * n, autoreset_mode=AutoresetMode.DISABLED)


@pytest.mark.parametrize("num_envs", [1, 3])
def test_the_perfect_policy_succeeds_exactly_where_it_can(num_envs):
    seeds = [4, 7, 10, 3, 8, 12, 5]
    results = evaluate(ObservationActionPolicy(), _envs(num_envs), seeds)
    assert [r.seed for r in results] == seeds
    assert [r.success for r in results] == [s % 2 == 0 for s in seeds]
    assert [r.length for r in results] == [3 if s % 2 == 0 else 10 for s in seeds]
    summary = summarise(results)
    assert summary["successes"] == 4 and summary["success_rate"] == 4 / 7
    assert [r.target for r in results] == [s % 3 for s in seeds]  # read at each reset
    assert summary["by_target"] == {"0": [1, 2], "1": [2, 3], "2": [1, 2]}


def test_a_random_policy_is_scored_by_the_same_loop():
    space = spaces.Box(-1, 1, (1,), np.float32)
    results = evaluate(RandomPolicy(space, seed=0), _envs(2), list(range(0, 200, 2)))
    rate = summarise(results)["success_rate"]
    assert 0.02 < rate < 0.3  # a random walk reaches 3 in 10 steps about 9% of the time


def test_recorded_episodes_keep_their_frames_and_callbacks_see_each_episode():
    seen = []
    results = evaluate(ObservationActionPolicy(), _envs(2), [0, 2, 4], record=2,
                       on_episode=seen.append)
    assert sorted(r.index for r in seen) == [0, 1, 2]
    assert [len(r.frames) for r in results] == [4, 4, 0]  # reset frame + 3 steps
    assert [int(f[0, 0, 0]) for f in results[0].frames] == [0, 1, 2, 3]


def test_an_autoresetting_vector_env_is_refused():
    envs = SyncVectorEnv([Corridor])
    with pytest.raises(ValueError, match="autoreset_mode=DISABLED"):
        evaluate(ObservationActionPolicy(), envs, [0])


def test_wilson_interval_matches_a_hand_computation():
    low, high = wilson_interval(8, 10)
    z = 1.96
    centre = (0.8 + z * z / 20) / (1 + z * z / 10)
    half = z * math.sqrt(0.8 * 0.2 / 10 + z * z / 400) / (1 + z * z / 10)
    assert math.isclose(low, centre - half) and math.isclose(high, centre + half)
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0


def test_across_seeds_gives_the_mean_the_sample_std_and_the_pooled_interval():
    runs = [{"success_rate": 0.5, "successes": 5, "num_episodes": 10},
            {"success_rate": 0.7, "successes": 7, "num_episodes": 10}]
    summary = across_seeds(runs)
    assert math.isclose(summary["mean"], 0.6) and math.isclose(summary["std"], math.sqrt(0.02))
    assert summary["pooled_rate"] == 0.6 and summary["pooled_ci95"] == list(wilson_interval(12, 20))
    assert across_seeds(runs[:1])["std"] == 0.0
    with pytest.raises(ValueError, match="at least one"):
        across_seeds([])


class Walk(gym.Env):
    """A walk in the plane read by a state policy: success once x reaches 0.3 (three net
    steps of the 0.1 action box), so every sampled action changes an episode's length."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "state": spaces.Box(-9, 9, (4,), np.float32), "target": spaces.Discrete(2)})
        self.action_space = spaces.Box(-0.1, 0.1, (2,), np.float32)

    def _obs(self):
        return {"state": np.array([*self.xy, *self.goal], np.float32), "target": self.target}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.xy, self.t = np.zeros(2), 0
        self.goal, self.target = self.np_random.uniform(-1, 1, 2), int(self.np_random.integers(2))
        return self._obs(), {}

    def step(self, action):
        self.xy = self.xy + np.clip(action, -0.1, 0.1)
        self.t += 1
        success = bool(self.xy[0] >= 0.3 - 1e-6)
        return self._obs(), float(success), success, self.t >= 15, {"is_success": success}


def test_a_stochastic_policys_episodes_depend_on_their_seeds_alone():
    import torch
    from policy_cases import state_config

    from ibc_policy import SamplerConfig, make_policy

    # best of 4 uniform candidates: the sampler, not the (untrained) network, picks actions
    torch.set_num_threads(1)
    torch.manual_seed(3)  # weights under which the episodes' lengths vary (7 distinct)
    policy = make_policy(state_config(), SamplerConfig(samples=4, iterations=1))
    seeds = list(range(100, 112))

    def run(num_envs, episodes):
        envs = SyncVectorEnv([Walk] * num_envs, autoreset_mode=AutoresetMode.DISABLED)
        return [(r.seed, r.success, r.length) for r in evaluate(policy, envs, episodes)]

    one = run(1, seeds)
    assert len({length for _, _, length in one}) > 2  # the draws matter
    assert run(2, seeds) == one and run(3, seeds) == one
    assert run(2, seeds[5:]) == one[5:]  # a resumed evaluation runs the rest as the whole did
    action, _ = policy.predict(Walk().reset(seed=0)[0])  # the policy's own generator again
    assert action.shape == (2,)


def test_the_random_baselines_episodes_depend_on_their_seeds_alone():
    random = RandomPolicy(Walk().action_space, seed=0)
    seeds = list(range(100, 112))

    def run(num_envs, episodes):
        envs = SyncVectorEnv([Walk] * num_envs, autoreset_mode=AutoresetMode.DISABLED)
        return [(r.seed, r.length) for r in evaluate(random, envs, episodes)]

    one = run(1, seeds)
    assert len({length for _, length in one}) > 1  # the draws matter
    assert run(2, seeds) == one and run(3, seeds) == one and run(2, seeds[5:]) == one[5:]
    assert random.predict({"target": 0})[0].shape == (2,)  # its own generator again


class Shoves(gym.Env):
    """Three blocks, the first the goal (out of reach): the seed decides what the scripted
    action does, shove another block (seed % 3 == 0), the goal block (1) or nothing (2)."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "target": spaces.Discrete(3), "oracle_action": spaces.Box(-1, 1, (1,), np.float32)})
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)

    def _obs(self):
        return {"target": 0, "oracle_action": np.full(1, self.mode, np.float32)}

    def _info(self):
        return {"block_translations": self.blocks.copy(),
                "distance_to_goal": float(np.linalg.norm(self.blocks[0] - (1.0, 0.0)))}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.blocks, self.t, self.mode = np.zeros((3, 2)), 0, (seed or 0) % 3
        return self._obs(), self._info()

    def step(self, action):
        block = {0: 2, 1: 0}.get(int(round(float(action[0]))))
        if block is not None:
            self.blocks[block, 0] += 0.01
        self.t += 1
        return self._obs(), 0.0, False, self.t >= 5, {**self._info(), "is_success": False}


def test_failures_are_told_apart_by_what_moved():
    from ibc_policy.evaluation import episode_record, episode_result, failure_modes

    envs = SyncVectorEnv([Shoves] * 2, autoreset_mode=AutoresetMode.DISABLED)
    results = evaluate(ObservationActionPolicy(), envs, [0, 1, 2, 3, 4])
    assert [(round(r.goal_moved, 3), round(r.other_moved, 3)) for r in results] == [
        (0.0, 0.05), (0.05, 0.0), (0.0, 0.0), (0.0, 0.05), (0.05, 0.0)]
    assert results[1].final_distance == pytest.approx(0.95)
    summary = summarise(results)
    assert summary["failures"] == {"another block pushed": 2,
                                   "goal block pushed, not delivered": 2, "no block pushed": 1}
    record = summary["episodes"][0]
    assert record["other_moved"] == 0.05 and episode_result(record).other_moved == 0.05
    # episodes recorded before motion was: no tally, and their records stay as they were
    old = [episode_result({k: v for k, v in episode_record(r).items()
                           if k not in ("goal_moved", "other_moved", "final_distance")})
           for r in results]
    assert failure_modes(old) is None and "failures" not in summarise(old)
    assert "goal_moved" not in summarise(old)["episodes"][0]
