"""Rollout evaluation: success over a fixed list of seeded episodes, in parallel envs.

Any object with the stable-baselines3 ``predict`` runs through :func:`evaluate`: the policies
of this package and :class:`ObservationActionPolicy`, which replays an action the env puts in
its observation (the scripted oracle computed in the env's process), so the oracle is scored
by exactly the same loop as a learned policy. A predictor with ``seed_envs(seeds)`` has
each env's randomness reseeded by its episode's seed at every reset, so an episode's result
depends on its seed alone, not on the number of envs or on the episodes run before it.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv


class Predictor(Protocol):
    def predict(self, observation: dict[str, Any], state: Any = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True
                ) -> tuple[np.ndarray, Any]: ...


class ObservationActionPolicy:
    """Acts with ``observation[key]`` (e.g. ``oracle_action``, added by the env's wrapper)."""

    def __init__(self, key: str = "oracle_action"):
        self.key = key

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        if self.key not in observation:
            raise KeyError(f"the observation has no {self.key!r}; wrap the env so it adds it")
        return np.asarray(observation[self.key], dtype=np.float32), state


class RandomPolicy:
    """Uniform actions in a box (the trivial baseline). Seeded like a learned policy: under
    :func:`evaluate` each env draws from a generator reseeded by its episode's seed, so its
    episodes do not depend on the number of envs either."""

    def __init__(self, space: gym.spaces.Box, seed: int = 0):
        self.space, self.rng = space, np.random.default_rng(seed)
        self.env_rngs: list[np.random.Generator] | None = None

    def seed_envs(self, seeds: Sequence[int | None] | None) -> None:
        """As :meth:`ibc_policy.policy.BasePolicy.seed_envs`: env ``i`` draws from its own
        generator, reseeded by ``seeds[i]`` (None keeps it); None: the one generator."""
        if seeds is None:
            self.env_rngs = None
            return
        if self.env_rngs is None or len(self.env_rngs) != len(seeds):
            self.env_rngs = [np.random.default_rng(0) for _ in seeds]
        for i, seed in enumerate(seeds):
            if seed is not None:
                self.env_rngs[i] = np.random.default_rng(int(seed))

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        batch = np.shape(observation["target"])
        if self.env_rngs is None or not batch:
            return self._draw(self.rng, batch), state
        if len(self.env_rngs) != batch[0]:
            raise ValueError(f"seed_envs seeded {len(self.env_rngs)} envs, the batch holds "
                             f"{batch[0]} observations")
        return np.stack([self._draw(rng, ()) for rng in self.env_rngs]), state

    def _draw(self, rng: np.random.Generator, batch: tuple[int, ...]) -> np.ndarray:
        return rng.uniform(self.space.low, self.space.high,
                           (*batch, *self.space.shape)).astype(np.float32)


@dataclass
class EpisodeResult:
    index: int
    """Position in the seed list."""
    seed: int
    success: bool
    length: int
    frames: list[np.ndarray] = field(default_factory=list, repr=False)
    """The ``rgb`` frames when the episode was recorded, else empty."""
    target: int | None = None
    """The episode's goal block (its observation's ``target``; None where not recorded)."""
    goal_moved: float | None = None
    """How far the goal block ended from where it started (m; None where the env's info has
    no ``block_translations``)."""
    other_moved: float | None = None
    """The farthest any other block ended from where it started (m)."""
    final_distance: float | None = None
    """The goal block's last distance to the goal (the info's ``distance_to_goal``, m)."""


MOVED = 0.02
"""A block displaced by more than this (m) was pushed, in :func:`failure_modes`."""
FAILURE_MODES = ("another block pushed", "goal block pushed, not delivered", "no block pushed")


def failure_modes(episodes: Sequence[EpisodeResult]) -> dict[str, int] | None:
    """The failed episodes by what moved: another block more than the goal block (the wrong
    pick), the goal block alone (pushed, but not onto the goal), or nothing; None when the
    episodes did not record their blocks' motion."""
    failed = [e for e in episodes if not e.success]
    if any(e.goal_moved is None or e.other_moved is None for e in failed):
        return None
    counts = dict.fromkeys(FAILURE_MODES, 0)
    for e in failed:
        if e.other_moved > max(e.goal_moved, MOVED):
            counts[FAILURE_MODES[0]] += 1
        elif e.goal_moved > MOVED:
            counts[FAILURE_MODES[1]] += 1
        else:
            counts[FAILURE_MODES[2]] += 1
    return counts


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for z=1.96)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def summarise(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Success rate with its Wilson 95% interval, mean length, the failures by what moved
    (where recorded) and the per-episode records."""
    n = len(episodes)
    wins = sum(e.success for e in episodes)
    low, high = wilson_interval(wins, n)
    failures = failure_modes(episodes)
    return {"num_episodes": n, "successes": wins, "success_rate": wins / n if n else 0.0,
            "success_rate_ci95": [low, high],
            "mean_length": float(np.mean([e.length for e in episodes])) if n else 0.0,
            "by_target": _by_target(episodes),
            **({} if failures is None else {"failures": failures}),
            "episodes": [episode_record(e) for e in sorted(episodes, key=lambda e: e.index)]}


def episode_record(e: EpisodeResult) -> dict[str, Any]:
    """An episode as JSON: the motion fields only where recorded."""
    record = {"index": e.index, "seed": e.seed, "success": e.success, "length": e.length,
              "target": e.target}
    for key in ("goal_moved", "other_moved", "final_distance"):
        if getattr(e, key) is not None:
            record[key] = round(getattr(e, key), 5)
    return record


def episode_result(record: dict[str, Any]) -> EpisodeResult:
    """:func:`episode_record`'s inverse (without frames)."""
    return EpisodeResult(record["index"], record["seed"], record["success"], record["length"],
                         target=record.get("target"), goal_moved=record.get("goal_moved"),
                         other_moved=record.get("other_moved"),
                         final_distance=record.get("final_distance"))


def _by_target(episodes: Sequence[EpisodeResult]) -> dict[str, list[int]]:
    """``{target: [successes, episodes]}`` over the episodes that recorded their target."""
    counts: dict[str, list[int]] = {}
    for e in sorted((e for e in episodes if e.target is not None), key=lambda e: e.target):
        count = counts.setdefault(str(e.target), [0, 0])
        count[0] += e.success
        count[1] += 1
    return counts


def across_seeds(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean and sample std of the success rates of several training seeds' evaluations
    (each a :func:`summarise` dict), and every episode pooled with its Wilson interval."""
    if not results:
        raise ValueError("across_seeds needs at least one evaluation")
    rates = np.array([r["success_rate"] for r in results], float)
    wins, n = sum(r["successes"] for r in results), sum(r["num_episodes"] for r in results)
    return {"seeds": len(results), "mean": float(rates.mean()),
            "std": float(rates.std(ddof=1)) if len(rates) > 1 else 0.0,
            "per_seed": rates.tolist(), "pooled_rate": wins / n if n else 0.0,
            "pooled_ci95": list(wilson_interval(wins, n)), "episodes": n}


def make_vector_env(env_fns: Sequence[Callable[[], gym.Env]], import_main: bool = True
                    ) -> gym.vector.VectorEnv:
    """Worker processes for several envs, this process for one; episodes end, not restart.

    The workers ignore SIGINT (spawned processes keep an ignored signal ignored): Ctrl-C
    reaches the whole process group, and this process, which closes them, reports it once.
    A spawned worker first runs the parent's ``__main__`` script again, whose imports may be
    heavy (a tool that imports torch: seconds a worker); ``import_main=False`` skips that,
    for ``env_fns`` that need nothing defined in ``__main__`` (partials of library
    functions).
    """
    if len(env_fns) == 1:
        return SyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.DISABLED)
    with contextlib.ExitStack() as stack:
        if not import_main:
            stack.enter_context(_main_not_rerun())
        if threading.current_thread() is threading.main_thread():  # signals: main thread only
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
            stack.callback(signal.signal, signal.SIGINT, previous)
        return AsyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.DISABLED, context="spawn")


@contextlib.contextmanager
def _main_not_rerun():
    """While processes start: a ``__main__`` without file or spec, which multiprocessing's
    spawn does not run again in the child (as for an interactive session)."""
    main = sys.modules["__main__"].__dict__
    saved = {k: main[k] for k in ("__file__", "__spec__") if k in main}
    main.pop("__file__", None)
    main["__spec__"] = None
    try:
        yield
    finally:
        main.pop("__spec__", None)
        main.update(saved)


def evaluate(policy: Predictor, envs: gym.vector.VectorEnv, seeds: Sequence[int],
             record: int = 0, on_episode: Callable[[EpisodeResult], None] | None = None
             ) -> list[EpisodeResult]:
    """Run one episode per seed, ``envs.num_envs`` at a time, with one batched predict a step.

    Args:
        envs: a vector env with autoreset disabled (:func:`make_vector_env`).
        seeds: the reset seed of each episode; each is run exactly once.
        record: keep the ``rgb`` frames of the episodes at positions ``< record``.
        on_episode: called as each episode ends (e.g. to append it to a file).

    Returns:
        The episodes in the order of ``seeds``.
    """
    if envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP) != AutoresetMode.DISABLED:
        raise ValueError("evaluate needs a vector env with autoreset_mode=DISABLED")
    seed_envs = getattr(policy, "seed_envs", None)
    try:
        return _rollouts(policy, envs, seeds, record, on_episode, seed_envs)
    finally:
        if seed_envs is not None:
            seed_envs(None)  # the policy's own generator again, for its other users


def _rollouts(policy: Predictor, envs: gym.vector.VectorEnv, seeds: Sequence[int], record: int,
              on_episode: Callable[[EpisodeResult], None] | None,
              seed_envs: Callable[[list[int | None]], None] | None) -> list[EpisodeResult]:
    """:func:`evaluate`'s loop; ``seed_envs`` reseeds each env's randomness at its reset."""
    w = envs.num_envs
    queue = list(enumerate(seeds))
    slot: list[tuple[int, int] | None] = [None] * w
    lengths = np.zeros(w, int)
    frames: list[list[np.ndarray]] = [[] for _ in range(w)]
    results: list[EpisodeResult] = []
    state, obs = None, None
    restart = np.ones(w, bool)  # envs to reset before the next step
    targets: list[int | None] = [None] * w
    start: list[np.ndarray | None] = [None] * w  # the blocks' places at the reset
    while queue or any(s is not None for s in slot):
        if restart.any():
            # A finished env with no seed left is reset too (and then ignored): a vector
            # env without autoreset may not step an env whose episode ended.
            for i in np.flatnonzero(restart):
                slot[i] = queue.pop(0) if queue else None
                lengths[i], frames[i] = 0, []
            reset_seeds = [slot[i][1] if restart[i] and slot[i] else None for i in range(w)]
            if seed_envs is not None:
                seed_envs(reset_seeds)
            new, reset_info = envs.reset(seed=reset_seeds, options={"reset_mask": restart})
            obs = new if obs is None else _merge(obs, new, restart)
            for i in np.flatnonzero(restart):
                targets[i] = int(obs["target"][i]) if "target" in obs else None
                start[i] = _blocks(reset_info, i)
        for i in range(w):
            if slot[i] is not None and slot[i][0] < record:
                frames[i].append(np.array(obs["rgb"][i]))
        action, state = policy.predict(obs, state, episode_start=restart, deterministic=True)
        obs, _, terminated, truncated, info = envs.step(np.asarray(action, np.float32))
        lengths += 1
        restart = np.asarray(terminated) | np.asarray(truncated)
        for i in np.flatnonzero(restart):
            if slot[i] is None:
                continue
            success = bool(info["is_success"][i]) if "is_success" in info else bool(
                terminated[i])
            if slot[i][0] < record:
                frames[i].append(np.array(obs["rgb"][i]))
            result = EpisodeResult(slot[i][0], int(slot[i][1]), success, int(lengths[i]),
                                   frames[i], targets[i],
                                   *_motion(start[i], _blocks(info, i), targets[i]),
                                   _value(info, "distance_to_goal", i))
            results.append(result)
            if on_episode is not None:
                on_episode(result)
            slot[i] = None
    return sorted(results, key=lambda r: r.index)


def _value(info: dict[str, Any], key: str, i: int) -> Any:
    """Env ``i``'s entry of a vector env's info, None where it has none."""
    if key not in info or not info.get(f"_{key}", np.ones(i + 1, bool))[i]:
        return None
    return info[key][i]


def _blocks(info: dict[str, Any], i: int) -> np.ndarray | None:
    blocks = _value(info, "block_translations", i)
    return None if blocks is None else np.array(blocks, np.float64)


def _motion(start: np.ndarray | None, end: np.ndarray | None, target: int | None
            ) -> tuple[float | None, float | None]:
    """(goal block's displacement, the largest other block's), None where not known."""
    if start is None or end is None or target is None or start.shape != end.shape:
        return None, None
    moved = np.linalg.norm(end - start, axis=-1)
    others = np.delete(moved, target)
    return float(moved[target]), float(others.max()) if others.size else 0.0


def _merge(obs: dict[str, np.ndarray], new: dict[str, np.ndarray], mask: np.ndarray
           ) -> dict[str, np.ndarray]:
    """The newly reset envs' observations over the others'."""
    return {k: np.where(mask.reshape(-1, *([1] * (np.ndim(v) - 1))), new[k], v)
            for k, v in obs.items()}
