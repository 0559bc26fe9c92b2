"""Oracle demonstrations into a Minari dataset: parallel, resumable, exactly N episodes.

Attempt ``a`` of a collection seeded ``s`` is the episode reset with seed
``episode_seed(s, a)``. Workers run attempts and write each kept episode, JPEG encoding
included, into a scratch Minari storage of their own in ``DIR/.staging/``, so that work runs
in parallel. The main process takes finished attempts in attempt order, moves each kept
episode into ``DIR/data/<id>`` with one atomic rename, and records its progress in
``DIR/collection.json`` (written atomically): that file is the truth.

Killed at any moment, a rerun of the same command reads ``collection.json``, deletes what lies
past it (a moved episode not yet counted, staging leftovers), rewrites Minari's metadata from
it, and goes on from the next attempt. The result holds exactly the first N kept attempts,
whatever the number of workers or interruptions.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import shutil
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from push_env.data import (
    DATA_DIR,
    GT_KEYS,
    METADATA_KEY,
    SEGMENTATION_KEY,
    STATE_FILE,
    _import_minari,
)
from push_env.registration import BLOCK_SETS

logger = logging.getLogger(__name__)

STATE_VERSION = 1
STAGING_DIR = ".staging"
# Minari's metadata.json (megabytes: it holds the serialised spaces) is brought up to date
# every this many episodes and at the end; collection.json is the truth in between, and a
# reader of an unfinished folder sees a consistent prefix.
METADATA_EVERY = 50


def episode_seed(collection_seed: int, attempt: int) -> int:
    """The reset seed of an attempt: distinct streams for distinct collection seeds."""
    return int(np.random.SeedSequence([collection_seed, attempt]).generate_state(1)[0])


@dataclass(frozen=True)
class CollectConfig:
    """What to collect and where (the CLI of tools/collect_demos.py is this dataclass)."""

    env: str = "BlockPush8-v0"
    """Environment id: BlockPush1-v0, BlockPush4-v0 or BlockPush8-v0."""
    episodes: int = 100
    """Episodes in the finished dataset (a rerun with a larger number extends it)."""
    out: Path = Path("data/blockpush8")
    """Dataset folder; a rerun into the same folder resumes."""
    image_size: tuple[int, int] = (180, 320)
    """Frame size (H, W)."""
    workers: int = 1
    """Worker processes (1 runs in this process)."""
    seed: int = 0
    """Collection seed; episode seeds derive from it and the attempt number."""
    segmentation: bool = False
    """Store GT segmentation (PNG-encoded uint8 ids) at every step."""
    noise_std: float = 0.0
    """Gaussian noise on the oracle's actions (m), for more diverse demonstrations."""
    keep_failed: bool = False
    """Keep episodes in which the oracle failed (dropped and counted by default)."""
    lossless: bool = False
    """Store raw frames instead of JPEG (about 25x larger on disk)."""

    def __post_init__(self) -> None:
        if self.env not in BLOCK_SETS:
            raise ValueError(f"env must be one of {list(BLOCK_SETS)}, got {self.env!r}")
        for name in ("episodes", "workers"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return {"image_size": list(self.image_size), "segmentation": self.segmentation}

    def settings(self) -> dict[str, Any]:
        """Everything that decides the data (a resumed collection must match it)."""
        return {
            "env_id": self.env, "env_kwargs": self.env_kwargs, "seed": self.seed,
            "noise_std": self.noise_std, "keep_failed": self.keep_failed,
            "lossless": self.lossless,
        }


@dataclass
class CollectProgress:
    """Where a collection stands; passed to the progress callback after each attempt."""

    episodes: int
    target: int
    attempts: int
    failures: int

    @property
    def success_rate(self) -> float:
        return 1.0 - self.failures / self.attempts if self.attempts else 1.0


@dataclass
class _State:
    settings: dict[str, Any]
    minari_metadata: dict[str, Any]
    episodes: int = 0
    next_attempt: int = 0
    failures: int = 0
    total_steps: int = 0
    episode_seeds: list[int] = field(default_factory=list)
    episode_success: list[bool] = field(default_factory=list)
    version: int = STATE_VERSION


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# --------------------------------------------------------------------------------- workers
class _Actor:
    """An env, its oracle and a scratch Minari storage: what one worker needs.

    Each kept episode is written into the scratch storage under its attempt number
    (``DIR/.staging/<name>/<attempt>/``) and then moved to ``DIR/.staging/ready/``, from where
    the main process moves it into the dataset. The scratch
    storage's own metadata.json is cut down to the totals Minari's writer updates: the full
    one holds the serialised spaces (megabytes for an image Box) and would be re-read and
    rewritten twice per episode.
    """

    def __init__(self, config: CollectConfig, name: str):
        from minari.dataset.minari_storage import MinariStorage

        import push_env  # noqa: F401  (registers the envs in a fresh process)
        from push_env.oracle import OracleConfig, PushOracle

        self.config = config
        self.env = gym.make(config.env, **{**config.env_kwargs, "image_size": config.image_size})
        self.oracle = PushOracle(self.env, OracleConfig(noise_std=config.noise_std))
        self.staging = config.out / STAGING_DIR / name
        shutil.rmtree(self.staging, ignore_errors=True)
        self.staging.parent.mkdir(parents=True, exist_ok=True)
        self.storage = MinariStorage.new(
            self.staging, self.env.observation_space, self.env.action_space,
            data_format="arrow", jpeg_encoding=not config.lossless)
        _write_json_atomic(self.staging / "metadata.json", {"total_episodes": 0, "total_steps": 0})

    def run(self, attempt: int) -> dict[str, Any]:
        """One oracle episode; a kept one is written to the scratch storage."""
        from minari.data_collector import EpisodeBuffer

        env, oracle, config = self.env, self.oracle, self.config
        seed = episode_seed(config.seed, attempt)
        obs, info = env.reset(seed=seed)
        oracle.reset(seed=seed)
        observations, infos, actions, rewards, terms, truncs = [obs], [info], [], [], [], []
        while True:
            action = oracle.act(obs, info)
            obs, reward, terminated, truncated, info = env.step(action)
            observations.append(obs)
            infos.append(info)
            actions.append(action)
            rewards.append(reward)
            terms.append(terminated)
            truncs.append(truncated)
            if terminated or truncated:
                break
        success = bool(info["success"])
        result = {"attempt": attempt, "seed": seed, "success": success, "steps": len(actions)}
        if not (success or config.keep_failed):
            return result
        shutil.rmtree(self.staging / str(attempt), ignore_errors=True)
        self.storage.update_episodes([EpisodeBuffer(
            id=attempt, seed=seed,
            observations={k: np.stack([o[k] for o in observations]) for k in observations[0]},
            actions=np.stack(actions), rewards=rewards, terminations=terms, truncations=truncs,
            infos=_step_infos(infos, config.segmentation),
        )])
        # Hand the episode over outside the scratch storage: Minari's writer lists that folder
        # (for its size) while the main process moves episodes away.
        ready = self.staging.parent / "ready" / f"attempt-{attempt}"
        ready.parent.mkdir(exist_ok=True)
        shutil.rmtree(ready, ignore_errors=True)
        os.rename(self.staging / str(attempt), ready)
        result["episode_dir"] = str(ready)
        return result

    def close(self) -> None:
        self.env.close()


def _step_infos(infos: list[dict[str, Any]], segmentation: bool) -> dict[str, Any]:
    out: dict[str, Any] = {k: np.stack([i[k] for i in infos]).astype(np.float32)
                           for k in GT_KEYS}
    if segmentation:
        out[SEGMENTATION_KEY] = [_png(i["segmentation"]) for i in infos]
    return out


def _png(ids: np.ndarray) -> bytes:
    import io

    from PIL import Image

    if ids.max() > 255:
        raise ValueError(f"segmentation ids must fit in uint8, got max {ids.max()}")
    buffer = io.BytesIO()
    Image.fromarray(ids.astype(np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def _worker_main(config: CollectConfig, name: str, tasks, results) -> None:
    actor = _Actor(config, name)
    while (attempt := tasks.get()) is not None:
        try:
            results.put(actor.run(attempt))
        except Exception:  # report, so the main process fails loudly instead of waiting
            results.put({"attempt": attempt, "error": traceback.format_exc()})
    actor.close()


# --------------------------------------------------------------------------------- dataset
class _Dataset:
    """The dataset folder: its state file, Minari storage and the moves that fill it."""

    def __init__(self, config: CollectConfig):
        self.config = config
        self.root = config.out
        self.data = self.root / DATA_DIR
        self.state_path = self.root / STATE_FILE
        self.state = self._open()

    def _open(self) -> _State:
        cfg = self.config
        if self.state_path.exists():
            try:
                raw = json.loads(self.state_path.read_text())
                state = _State(**raw)
            except (ValueError, TypeError) as e:
                raise ValueError(f"{self.state_path} is corrupt ({e}): not resumable") from e
            if state.settings != cfg.settings():
                diff = {k: (state.settings.get(k), v) for k, v in cfg.settings().items()
                        if state.settings.get(k) != v}
                raise ValueError(
                    f"{self.root} holds a dataset collected with other settings "
                    + ", ".join(f"{k}={old!r} (now {new!r})" for k, (old, new) in diff.items())
                    + ": rerun with the same settings to resume, or choose another --out")
            self._repair(state)
            return state
        if self.root.exists() and any(self.root.iterdir()):
            raise ValueError(
                f"{self.root} exists and is not a collection of this tool (no {STATE_FILE}): "
                "choose an empty or new --out")
        return self._create()

    def _create(self) -> _State:
        from minari import __version__ as minari_version
        from minari.dataset.minari_storage import MinariStorage

        import push_env

        cfg = self.config
        self.root.mkdir(parents=True, exist_ok=True)
        env = gym.make(cfg.env, **{**cfg.env_kwargs, "image_size": cfg.image_size})
        shutil.rmtree(self.data, ignore_errors=True)
        storage = MinariStorage.new(self.data, env.observation_space, env.action_space,
                                    env_spec=env.spec, data_format="arrow",
                                    jpeg_encoding=not cfg.lossless)
        storage.update_metadata({
            "dataset_id": f"{cfg.env.removesuffix('-v0').lower()}-oracle-v0",
            "minari_version": minari_version,
            "algorithm_name": "push_env.PushOracle",
            METADATA_KEY: {
                **cfg.settings(),
                "block_names": list(env.unwrapped.block_names),
                "segmentation_names": list(env.unwrapped.segmentation_names),
                "push_env_version": push_env.__version__,
            },
        })
        env.close()
        template = json.loads((self.data / "metadata.json").read_text())
        state = _State(settings=cfg.settings(), minari_metadata=template)
        _write_json_atomic(self.state_path, asdict(state))
        return state

    def _repair(self, state: _State) -> None:
        """Make the folder agree with the state file after an interruption."""
        shutil.rmtree(self.root / STAGING_DIR, ignore_errors=True)
        self.data.mkdir(exist_ok=True)
        for child in self.data.iterdir():
            if child.is_dir() and (not child.name.isdigit() or int(child.name) >= state.episodes):
                shutil.rmtree(child)
        self._write_minari_metadata(state, final=False)

    def _write_minari_metadata(self, state: _State, final: bool) -> None:
        metadata = dict(state.minari_metadata)
        metadata.update(total_episodes=state.episodes, total_steps=state.total_steps,
                        dataset_size=round(_folder_megabytes(self.data), 1))
        if final:
            block = dict(metadata[METADATA_KEY])
            block.update(episode_seeds=state.episode_seeds, episode_success=state.episode_success,
                         attempts=state.next_attempt, failures=state.failures)
            metadata[METADATA_KEY] = block
        _write_json_atomic(self.data / "metadata.json", metadata)

    def take(self, result: dict[str, Any]) -> bool:
        """Record a finished attempt (in attempt order); True if it became an episode."""
        state = self.state
        if result["attempt"] != state.next_attempt:
            raise RuntimeError(f"attempt {result['attempt']} out of order ({state.next_attempt})")
        kept = "episode_dir" in result
        if kept:
            episode_id = state.episodes
            source = Path(result["episode_dir"])
            meta_path = source / "metadata.json"
            meta = json.loads(meta_path.read_text())
            meta.update(id=episode_id, success=result["success"], attempt=result["attempt"])
            _write_json_atomic(meta_path, meta)
            target = self.data / str(episode_id)
            shutil.rmtree(target, ignore_errors=True)
            os.rename(source, target)
            state.episodes += 1
            state.total_steps += result["steps"]
            state.episode_seeds.append(result["seed"])
            state.episode_success.append(result["success"])
        if not result["success"]:
            state.failures += 1
        state.next_attempt += 1
        if kept and state.episodes % METADATA_EVERY == 0:
            self._write_minari_metadata(state, final=False)  # megabytes: not every episode
        _write_json_atomic(self.state_path, asdict(state))
        return kept

    def finish(self) -> None:
        self._write_minari_metadata(self.state, final=True)
        shutil.rmtree(self.root / STAGING_DIR, ignore_errors=True)


def _folder_megabytes(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20


# --------------------------------------------------------------------------------- driver
def collect(config: CollectConfig,
            progress: Callable[[CollectProgress], None] | None = None) -> CollectProgress:
    """Collect (or resume collecting) ``config.episodes`` oracle episodes into ``config.out``.

    Raises:
        ValueError: ``config.out`` holds a collection with other settings, or something else.
        RuntimeError: a worker failed (its traceback is in the message).
    """
    _import_minari()
    dataset = _Dataset(config)
    state = dataset.state

    def report() -> CollectProgress:
        status = CollectProgress(state.episodes, config.episodes, state.next_attempt,
                                 state.failures)
        if progress is not None:
            progress(status)
        return status

    report()
    if state.episodes < config.episodes:
        if config.workers == 1:
            actor = _Actor(config, "main")
            while state.episodes < config.episodes:
                dataset.take(actor.run(state.next_attempt))
                report()
            actor.close()
        else:
            _collect_parallel(config, dataset, report)
    dataset.finish()
    return report()


def _next_result(results, workers) -> dict[str, Any]:
    """The next finished attempt; fails instead of waiting forever if a worker died."""
    import queue

    while True:
        try:
            return results.get(timeout=5.0)
        except queue.Empty:
            dead = [w.exitcode for w in workers if w.exitcode is not None]
            if dead:
                raise RuntimeError(f"a collection worker died (exit codes {dead})") from None


def _collect_parallel(config: CollectConfig, dataset: _Dataset,
                      report: Callable[[], CollectProgress]) -> None:
    state = dataset.state
    ctx = mp.get_context("spawn")  # no simulator state or threads inherited by workers
    tasks, results = ctx.Queue(), ctx.Queue()
    workers = [ctx.Process(target=_worker_main, args=(config, f"worker-{k}", tasks, results),
                           daemon=True) for k in range(config.workers)]
    for w in workers:
        w.start()
    dispatched = state.next_attempt
    pending: dict[int, dict[str, Any]] = {}
    try:
        for _ in range(2 * config.workers):
            tasks.put(dispatched)
            dispatched += 1
        while state.episodes < config.episodes:
            result = _next_result(results, workers)
            if "error" in result:
                raise RuntimeError(f"worker failed on attempt {result['attempt']}:\n"
                                   f"{result['error']}")
            pending[result["attempt"]] = result
            while state.next_attempt in pending and state.episodes < config.episodes:
                dataset.take(pending.pop(state.next_attempt))
                report()
            tasks.put(dispatched)
            dispatched += 1
    finally:
        for w in workers:
            w.terminate()
        for w in workers:
            w.join()
