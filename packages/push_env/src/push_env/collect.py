"""Oracle demonstrations into a Minari dataset: parallel, resumable, self-repairing.

Attempt ``a`` of a collection seeded ``s`` is the episode reset with seed
``episode_seed(s, a)``. Workers run attempts and write each kept episode, JPEG encoding
included, into a scratch Minari storage of their own in ``DIR/.staging/``, so that work runs
in parallel. The main process takes finished attempts in attempt order, moves each kept
episode into ``DIR/data/<id>`` with one atomic rename, and records its progress in
``DIR/collection.json`` (written atomically): that file is the truth. For every episode it
holds the attempt the episode came from and a checksum of the episode's files.

Killed at any moment, a rerun of the same command reads ``collection.json``, deletes what lies
past it (a moved episode not yet counted, staging leftovers), rewrites Minari's metadata from
it, checks every kept episode against its checksum, collects the damaged or missing ones again
from their attempts, and goes on from the next attempt. The result holds exactly the first N
kept attempts, byte for byte the same whatever the number of workers, interruptions or
repairs. A collection only grows: asking for fewer episodes than a folder holds is refused.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import multiprocessing as mp
import os
import shutil
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import closing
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
    _episode_table,
    _import_minari,
    _import_pyarrow,
)
from push_env.env import _check_image_size
from push_env.io import write_json_atomic
from push_env.registration import BLOCK_SETS, EnvId
from push_env.rollout import run_episode

logger = logging.getLogger(__name__)

# 2 added each episode's attempt and checksum; a state of version 1 is upgraded on resume.
STATE_VERSION = 2
STAGING_DIR = ".staging"
# The run lock tools/collect_demos.py holds in the folder (slots4robots.run_lock): not the
# dataset's, so a new folder that holds only it is still empty.
LOCK_FILE = ".lock"
# Minari's metadata.json (megabytes: it holds the serialised spaces) is brought up to date
# every this many episodes and at the end; collection.json is the truth in between, and a
# reader of an unfinished folder sees a consistent prefix.
METADATA_EVERY = 50


def episode_seed(collection_seed: int, attempt: int) -> int:
    """The reset seed of an attempt: distinct streams for distinct collection seeds."""
    return int(np.random.SeedSequence([collection_seed, attempt]).generate_state(1)[0])


EVALUATION_SEED_OFFSET = 2 ** 32
"""Evaluation seeds start here; collection seeds (:func:`episode_seed`) are 32-bit words below
it, so no evaluation episode can be a training episode."""
MAX_EVALUATION_EPISODES = 2 ** 20


def evaluation_seed(seed: int, index: int) -> int:
    """The reset seed of evaluation episode ``index`` of evaluation seed ``seed``.

    Distinct for distinct ``(seed, index)`` and never a collection seed (see
    :data:`EVALUATION_SEED_OFFSET`).
    """
    if seed < 0 or not 0 <= index < MAX_EVALUATION_EPISODES:
        raise ValueError(f"need seed >= 0 and 0 <= index < {MAX_EVALUATION_EPISODES}, got "
                         f"seed={seed}, index={index}")
    return EVALUATION_SEED_OFFSET + seed * MAX_EVALUATION_EPISODES + index


def is_evaluation_seed(seed: int) -> bool:
    """Whether a reset seed is on the evaluation side of the rule (never a collection seed)."""
    return seed >= EVALUATION_SEED_OFFSET


@dataclass(frozen=True)
class CollectConfig:
    """What to collect and where (the CLI of tools/collect_demos.py is this dataclass)."""

    env: EnvId = "BlockPush8-v0"
    """Environment id: BlockPush1-v0, BlockPush4-v0 or BlockPush8-v0."""
    num_episodes: int = 100
    """Episodes in the finished dataset (a rerun with more extends it; with fewer, refused)."""
    out: Path = Path("data/blockpush8")
    """Dataset folder; a rerun into the same folder resumes and repairs it."""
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
    """Store raw frames instead of JPEG (larger on disk; see benchmarks/data_throughput.py)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "image_size", tuple(self.image_size))

    def validate(self) -> None:
        """Raise ValueError naming the first bad value (:func:`collect` calls this before it
        touches the disk)."""
        if self.env not in BLOCK_SETS:
            raise ValueError(f"env must be one of {list(BLOCK_SETS)}, got {self.env!r}")
        _check_image_size(self.image_size)
        for name in ("num_episodes", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:  # SeedSequence takes non-negative entropy only
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be finite and >= 0, got {self.noise_std}")
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f"{self.out} is a file, not a dataset folder: choose another --out")

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return {"image_size": [int(v) for v in self.image_size],
                "segmentation": self.segmentation}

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
    repaired: int = 0
    """Damaged or missing episodes this run collected again."""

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
    episode_attempts: list[int] = field(default_factory=list)
    """The attempt each episode came from: what collects it again."""
    episode_checksums: list[str | None] = field(default_factory=list)
    """:func:`_checksum` of each episode's folder as committed (None: not known, until the
    check of a version-1 state records it)."""
    version: int = STATE_VERSION


def _checksum(folder: Path) -> str | None:
    """A digest of an episode folder's file names, sizes and bytes; None if it is missing.

    Checking a dataset reads all of it back (about a second per GB), little beside
    collecting it.
    """
    digest = hashlib.blake2b(digest_size=16)
    try:
        for path in sorted(folder.iterdir()):
            data = path.read_bytes()
            digest.update(f"{path.name}\0{len(data)}\0".encode())
            digest.update(data)
    except OSError:  # no folder, or something in it that is not a readable file
        return None
    return digest.hexdigest()


def _attempts_of(collection_seed: int, seeds: list[int], attempts: int) -> list[int]:
    """The attempt each episode came from, found from its seed (a state of version 1 lacks
    them). Kept episodes are in attempt order, so one forward scan matches them all."""
    found, attempt = [], 0
    for seed in seeds:
        while episode_seed(collection_seed, attempt) != seed:
            attempt += 1
            if attempt >= attempts:
                raise ValueError(f"episode seed {seed} comes from none of the {attempts} attempts")
        found.append(attempt)
        attempt += 1
    return found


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
        # Absolute: Minari's size count joins a relative storage path to itself.
        self.staging = (config.out / STAGING_DIR / name).absolute()
        shutil.rmtree(self.staging, ignore_errors=True)
        self.staging.parent.mkdir(parents=True, exist_ok=True)
        self.storage = MinariStorage.new(
            self.staging, self.env.observation_space, self.env.action_space,
            data_format="arrow", jpeg_encoding=not config.lossless)
        write_json_atomic(self.staging / "metadata.json", {"total_episodes": 0, "total_steps": 0})

    def run(self, attempt: int) -> dict[str, Any]:
        """One oracle episode; a kept one is written to the scratch storage."""
        from minari.data_collector import EpisodeBuffer

        config = self.config
        seed = episode_seed(config.seed, attempt)
        episode = run_episode(self.env, self.oracle, seed)
        result = {"attempt": attempt, "seed": seed, "success": episode.success,
                  "steps": episode.steps}
        if not (episode.success or config.keep_failed):
            return result
        shutil.rmtree(self.staging / str(attempt), ignore_errors=True)
        self.storage.update_episodes([EpisodeBuffer(
            id=attempt, seed=seed,
            observations={k: np.stack([o[k] for o in episode.observations])
                          for k in episode.observations[0]},
            actions=np.stack(episode.actions), rewards=episode.rewards,
            terminations=episode.terminations, truncations=episode.truncations,
            infos=_step_infos(episode.infos, config.segmentation),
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


def _die_with_parent(parent: int) -> None:
    """End this worker when the main process ``parent`` dies, SIGKILL included: it would
    otherwise wait for tasks forever, holding its simulator (about 360 MB)."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1  # <linux/prctl.h>
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)

    def watch() -> None:  # elsewhere, and if the parent died before prctl
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _worker_main(config: CollectConfig, name: str, tasks, results, parent: int) -> None:
    _die_with_parent(parent)
    # Ctrl-C in a terminal interrupts every process of the group; the main process alone
    # handles it (it terminates the workers), so that no worker prints a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    actor = _Actor(config, name)
    while (attempt := tasks.get()) is not None:
        try:
            results.put(actor.run(attempt))
        except Exception:  # report, so the main process fails loudly instead of waiting
            results.put({"attempt": attempt, "error": traceback.format_exc()})
    actor.close()


# --------------------------------------------------------------------------------- dataset
class _Dataset:
    """The dataset folder: its state file, Minari storage and the moves that fill it.

    Opening a collection to resume also checks it: ``damaged`` lists the kept episodes whose
    files no longer match their checksums (or are gone), for :meth:`restore`.
    """

    def __init__(self, config: CollectConfig):
        self.config = config
        self.root = config.out
        self.data = self.root / DATA_DIR
        self.state_path = self.root / STATE_FILE
        self.damaged: list[int] = []
        self.repaired = 0
        self.state = self._open()

    def _open(self) -> _State:
        cfg = self.config
        if self.state_path.exists():
            state = self._read_state()
            if state.settings != cfg.settings():
                diff = {k: (state.settings.get(k), v) for k, v in cfg.settings().items()
                        if state.settings.get(k) != v}
                raise ValueError(
                    f"{self.root} holds a dataset collected with other settings "
                    + ", ".join(f"{k}={old!r} (now {new!r})" for k, (old, new) in diff.items())
                    + ": rerun with the same settings to resume, or choose another --out")
            if state.episodes > cfg.num_episodes:
                raise ValueError(
                    f"{self.root} holds {state.episodes} episodes, more than the "
                    f"{cfg.num_episodes} asked for: a collection only grows (read fewer with "
                    f"open_demos(...).select(first={cfg.num_episodes}), or choose another --out)")
            self._drop_leftovers(state)
            self.damaged = self._check(state)
            return state
        if self.root.exists() and any(p.name != LOCK_FILE for p in self.root.iterdir()):
            raise ValueError(
                f"{self.root} exists and is not a collection of this tool (no {STATE_FILE}): "
                "choose an empty or new --out")
        return self._create()

    def _read_state(self) -> _State:
        try:
            state = _State(**json.loads(self.state_path.read_text()))
            if state.version > STATE_VERSION:
                raise ValueError(f"version {state.version} is newer than this push_env's")
            if state.version == 1:  # attempts and checksums unrecorded: see _check
                state.episode_attempts = _attempts_of(
                    state.settings["seed"], state.episode_seeds, state.next_attempt)
                state.episode_checksums = [None] * state.episodes
            lists = (state.episode_seeds, state.episode_success, state.episode_attempts,
                     state.episode_checksums)
            if any(len(values) != state.episodes for values in lists):
                raise ValueError(f"per-episode lists do not hold {state.episodes} entries")
        except (ValueError, TypeError, KeyError) as e:
            raise ValueError(f"{self.state_path} is corrupt ({e}): not resumable") from e
        return state

    def _create(self) -> _State:
        from minari import __version__ as minari_version
        from minari.dataset.minari_storage import MinariStorage

        import push_env

        cfg = self.config
        env = gym.make(cfg.env, **{**cfg.env_kwargs, "image_size": cfg.image_size})
        self.root.mkdir(parents=True, exist_ok=True)  # after the env: a bad setting leaves none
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
        write_json_atomic(self.state_path, asdict(state))
        return state

    def _drop_leftovers(self, state: _State) -> None:
        """Make the folder agree with the state file after an interruption."""
        shutil.rmtree(self.root / STAGING_DIR, ignore_errors=True)
        self.data.mkdir(exist_ok=True)
        for child in self.data.iterdir():
            if child.is_dir() and (not child.name.isdigit() or int(child.name) >= state.episodes):
                shutil.rmtree(child)
        self._write_minari_metadata(state, final=False)

    def _check(self, state: _State) -> list[int]:
        """The kept episodes whose files are damaged or missing.

        A state of version 1 recorded no checksums: there an episode counts as sound if it
        reads with the seed and number of steps recorded, and its checksum is recorded now.
        """
        if state.version == 1:
            for k in range(state.episodes):
                if self._reads_as_recorded(state, k):
                    state.episode_checksums[k] = _checksum(self.data / str(k))
            state.version = STATE_VERSION
            write_json_atomic(self.state_path, asdict(state))
        damaged = []
        for k, expected in enumerate(state.episode_checksums):
            found = _checksum(self.data / str(k))
            if found is None or found != expected:
                logger.warning("%s is damaged or missing: collecting episode %d again "
                               "(attempt %d)", self.data / str(k), k, state.episode_attempts[k])
                damaged.append(k)
        return damaged

    def _reads_as_recorded(self, state: _State, k: int) -> bool:
        pa = _import_pyarrow()
        folder = self.data / str(k)
        try:
            meta = json.loads((folder / "metadata.json").read_text())
            rows = _episode_table(folder).num_rows
        except (OSError, ValueError, pa.ArrowException):
            return False
        return (isinstance(meta, dict) and meta.get("seed") == state.episode_seeds[k]
                and rows == meta.get("total_steps", -2) + 1)  # T actions, T + 1 observations

    def _write_minari_metadata(self, state: _State, final: bool) -> None:
        metadata = dict(state.minari_metadata)
        metadata.update(total_episodes=state.episodes, total_steps=state.total_steps,
                        dataset_size=round(_folder_megabytes(self.data), 1))
        if final:
            block = dict(metadata[METADATA_KEY])
            block.update(episode_seeds=state.episode_seeds, episode_success=state.episode_success,
                         attempts=state.next_attempt, failures=state.failures)
            metadata[METADATA_KEY] = block
        write_json_atomic(self.data / "metadata.json", metadata)

    def _prepare(self, result: dict[str, Any], episode_id: int) -> tuple[Path, str | None]:
        """A finished attempt's episode folder, labelled as episode ``episode_id``, and its
        checksum."""
        source = Path(result["episode_dir"])
        meta_path = source / "metadata.json"
        meta = json.loads(meta_path.read_text())
        meta.update(id=episode_id, success=result["success"], attempt=result["attempt"])
        write_json_atomic(meta_path, meta)
        return source, _checksum(source)

    def _place(self, source: Path, episode_id: int) -> None:
        target = self.data / str(episode_id)
        shutil.rmtree(target, ignore_errors=True)
        os.rename(source, target)

    def take(self, result: dict[str, Any]) -> bool:
        """Record a finished attempt (in attempt order); True if it became an episode."""
        state = self.state
        if result["attempt"] != state.next_attempt:
            raise RuntimeError(f"attempt {result['attempt']} out of order ({state.next_attempt})")
        kept = "episode_dir" in result
        if kept:
            episode_id = state.episodes
            source, checksum = self._prepare(result, episode_id)
            self._place(source, episode_id)
            state.episodes += 1
            state.total_steps += result["steps"]
            state.episode_seeds.append(result["seed"])
            state.episode_success.append(result["success"])
            state.episode_attempts.append(result["attempt"])
            state.episode_checksums.append(checksum)
        if not result["success"]:
            state.failures += 1
        state.next_attempt += 1
        if kept and state.episodes % METADATA_EVERY == 0:
            self._write_minari_metadata(state, final=False)  # megabytes: not every episode
        write_json_atomic(self.state_path, asdict(state))
        return kept

    def restore(self, episode_id: int, result: dict[str, Any]) -> None:
        """Put a damaged episode's attempt, run again, in place of its files."""
        state = self.state
        expected = state.episode_checksums[episode_id]  # None: unknown (a version-1 state)
        same = "episode_dir" in result and result["success"] == state.episode_success[episode_id]
        if same:
            source, checksum = self._prepare(result, episode_id)
            same = expected is None or checksum == expected
        if not same:
            raise RuntimeError(
                f"episode {episode_id} of {self.root}, collected again from attempt "
                f"{result['attempt']}, differs from the original: this simulator or encoder is "
                "not the one that collected it, so it cannot be repaired here; collect into "
                "another --out")
        self._place(source, episode_id)
        state.episode_checksums[episode_id] = checksum
        write_json_atomic(self.state_path, asdict(state))
        self.repaired += 1

    def finish(self) -> None:
        self._write_minari_metadata(self.state, final=True)
        shutil.rmtree(self.root / STAGING_DIR, ignore_errors=True)


def _folder_megabytes(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20


# --------------------------------------------------------------------------------- driver
def collect(config: CollectConfig,
            progress: Callable[[CollectProgress], None] | None = None) -> CollectProgress:
    """Collect, resume collecting or repair ``config.num_episodes`` oracle episodes in
    ``config.out``.

    Raises:
        ValueError: a bad setting, or ``config.out`` holds a collection with other settings,
            more episodes than asked for, or something else; nothing is written then.
        RuntimeError: a worker failed (its traceback is in the message), or a damaged episode
            collected again came out different from the original.
    """
    config.validate()
    _import_minari()
    dataset = _Dataset(config)
    state = dataset.state

    def report() -> CollectProgress:
        status = CollectProgress(state.episodes, config.num_episodes, state.next_attempt,
                                 state.failures, dataset.repaired)
        if progress is not None:
            progress(status)
        return status

    report()
    damaged = deque(dataset.damaged)
    if damaged or state.episodes < config.num_episodes:
        # The damaged episodes' attempts again, then new attempts from where it stopped.
        attempts = itertools.chain([state.episode_attempts[k] for k in damaged],
                                   itertools.count(state.next_attempt))
        run = _run_here if config.workers == 1 else _run_in_workers
        with closing(run(config, attempts)) as results:
            for result in results:
                if damaged:
                    dataset.restore(damaged.popleft(), result)
                else:
                    dataset.take(result)
                report()
                if not damaged and state.episodes >= config.num_episodes:
                    break
    dataset.finish()
    return report()


def _run_here(config: CollectConfig, attempts: Iterable[int]) -> Iterator[dict[str, Any]]:
    """Run the attempts one by one in this process."""
    actor = _Actor(config, "main")
    try:
        for attempt in attempts:
            yield actor.run(attempt)
    finally:
        actor.close()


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


def _run_in_workers(config: CollectConfig,
                    attempts: Iterable[int]) -> Iterator[dict[str, Any]]:
    """Run the attempts in ``config.workers`` processes; results come in the order asked."""
    ctx = mp.get_context("spawn")  # no simulator state or threads inherited by workers
    tasks, results = ctx.Queue(), ctx.Queue()
    workers = [ctx.Process(target=_worker_main, daemon=True,
                           args=(config, f"worker-{k}", tasks, results, os.getpid()))
               for k in range(config.workers)]
    for w in workers:
        w.start()
    attempts = iter(attempts)
    asked: deque[int] = deque()  # dispatched and not yet yielded, in order
    finished: dict[int, dict[str, Any]] = {}

    def ask() -> None:
        if (attempt := next(attempts, None)) is not None:
            tasks.put(attempt)
            asked.append(attempt)

    try:
        for _ in range(2 * config.workers):
            ask()
        while asked:
            while asked[0] not in finished:
                result = _next_result(results, workers)
                if "error" in result:
                    raise RuntimeError(f"worker failed on attempt {result['attempt']}:\n"
                                       f"{result['error']}")
                finished[result["attempt"]] = result
                ask()  # one done, one more: every worker stays busy
            yield finished.pop(asked.popleft())
    finally:
        for w in workers:
            w.terminate()
        for w in workers:
            w.join()
