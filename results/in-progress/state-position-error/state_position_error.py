"""A GT diagnostic, never a table row: the MSE state recipe when every block's and the rod's
xy in the state is off by an offset drawn once per episode, or afresh every frame (MODE
episode / frame; N(0, sigma) per axis, metres), in training and in acting alike. How much of
the gap between the GT state (83%) and the token reading (49%) can a position error of the
token reading's size explain?

    uv run python results/in-progress/state-position-error/state_position_error.py SIGMA OUT \
        [MODE [WHAT]]

WHAT: all (every block and the rod, the default) or rod (the rod alone). MODE swap reads
SIGMA as a probability: on that share of frames the goal block's xy and another block's
(drawn at random) trade places, as a goal query that attends to the wrong block would.

Trains 20,000 steps (the settings of ../../policies-cpu/bp8/state-mse-n1000-s0, seed 0),
then evaluates the 200 held-out configurations of evaluation seed 0 at the run's own
shrinkage gain; writes OUT/result.json.
"""

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ibc_policy import NetworkConfig, PolicyConfig, PolicyData, TrainConfig, summarise, train
from ibc_policy.training import shrinkage_gain
from push_env.collect import evaluation_seed
from push_env.data import open_demos
from push_env.observations import BLOCK_WIDTH, BLOCKS_OFFSET, STATE_KEY
from slots4robots.inputs import Evaluator, policy_data, policy_inputs


def positions(num_blocks: int, what: str = "all") -> np.ndarray:
    """Indices of the state's x entries that are positions: each block's, then the rod's
    (``what="rod"``: the rod's alone)."""
    rod = BLOCKS_OFFSET + BLOCK_WIDTH * num_blocks
    if what == "rod":
        return np.array([rod])
    return np.r_[BLOCKS_OFFSET + BLOCK_WIDTH * np.arange(num_blocks), rod]


def swap_goal(state: np.ndarray, target: np.ndarray, share: float,
              rng: np.random.Generator) -> np.ndarray:
    """``state [N, D]`` with, on ``share`` of the rows, the goal block's xy traded with a
    random other block's."""
    state = state.copy()
    n = (state.shape[1] - 6) // 5  # state_dim(n) = 6 + 5 n
    rows = np.flatnonzero(rng.random(len(state)) < share)
    other = (target[rows] + rng.integers(1, n, len(rows))) % n
    goal_x = BLOCKS_OFFSET + BLOCK_WIDTH * target[rows]
    other_x = BLOCKS_OFFSET + BLOCK_WIDTH * other
    for d in (0, 1):
        a, b = state[rows, goal_x + d].copy(), state[rows, other_x + d].copy()
        state[rows, goal_x + d], state[rows, other_x + d] = b, a
    return state


class Offset:
    """A predictor whose state observations are misread as in training: each env's offsets
    (redrawn at every episode start, or every frame), or the goal block swapped (``swap``)."""

    def __init__(self, policy, sigma: float, x: np.ndarray, per_frame: bool, seed: int = 0,
                 swap: bool = False):
        self.policy, self.sigma, self.x = policy, sigma, x
        self.per_frame, self.swap = per_frame, swap
        self.rng, self.offsets = np.random.default_rng(seed), None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = dict(observation)
        b = len(obs[STATE_KEY])
        if self.offsets is None:
            self.offsets = np.zeros((b, len(self.x), 2), np.float32)
        new = np.ones(b, bool) if self.per_frame or episode_start is None else episode_start
        for i in np.flatnonzero(new):
            self.offsets[i] = self.rng.normal(0, self.sigma, (len(self.x), 2))
        s = np.array(obs[STATE_KEY], np.float32)
        if self.swap:  # after the (unused) offsets' draws: the committed results' random stream
            obs[STATE_KEY] = swap_goal(s, np.asarray(obs["target"]), self.sigma, self.rng)
            return self.policy.predict(obs, state, episode_start, deterministic)
        s[:, self.x] += self.offsets[..., 0]
        s[:, self.x + 1] += self.offsets[..., 1]
        obs[STATE_KEY] = s
        return self.policy.predict(obs, state, episode_start, deterministic)


def main(sigma: float, out: Path, mode: str = "episode", what: str = "all") -> None:
    if mode not in ("episode", "frame", "swap") or what not in ("all", "rod"):
        raise SystemExit(f"error: MODE must be episode, frame or swap and WHAT all or rod, "
                         f"got {mode!r} / {what!r}")
    torch.set_num_threads(1)
    ds = open_demos("data/bp8-64x128").select(first=1000)
    n = len(ds.block_names)
    network = NetworkConfig(kind="mse", head_width=256, state_width=512, state_layers=3,
                            history=1)
    config = PolicyConfig.build(network, **policy_inputs("state", ds))
    data, _ = policy_data(ds, config)
    rng, x = np.random.default_rng(1), positions(n, what)
    draws = data.num_episodes if mode == "episode" else len(data)
    offsets = rng.normal(0, sigma, (draws, len(x), 2)).astype(np.float32)
    row = np.arange(len(data))
    if mode == "episode":
        row = np.searchsorted(data.episode_starts, row, side="right") - 1
    state = data.observations[STATE_KEY].copy()
    if mode == "swap":
        state = swap_goal(state, data.observations["target"], sigma, rng)
    else:
        state[:, x] += offsets[row, :, 0]
        state[:, x + 1] += offsets[row, :, 1]
    data = PolicyData({**data.observations, STATE_KEY: state}, data.actions, data.episode)
    train_config = TrainConfig(steps=20000, batch_size=64, checkpoint_every=500, ema=0.999,
                               seed=0)
    policy = train(config, train_config, data, out / "run", resume=True)
    gain = shrinkage_gain(policy, data)
    policy.sampler = replace(policy.sampler, action_gain=gain)
    seeds = [evaluation_seed(0, i) for i in range(200)]
    with Evaluator(ds.env_id, None, config.keys, False, 1) as evaluator:
        reader = Offset(policy, sigma, x, mode != "episode", swap=mode == "swap")
        result = summarise(evaluator(reader, seeds))
    result = {"sigma": sigma, "mode": mode, "what": what, "shrinkage_gain": gain, **result}
    result.pop("episodes", None)
    (out / "result.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({k: result[k] for k in ("sigma", "shrinkage_gain", "success_rate")}))


if __name__ == "__main__":
    main(float(sys.argv[1]), Path(sys.argv[2]), *sys.argv[3:5])
