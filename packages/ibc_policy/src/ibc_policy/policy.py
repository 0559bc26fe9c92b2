"""Policies with the stable-baselines3 interface: ``predict``, ``save``, ``load``.

:class:`IBCPolicy` (implicit: an energy model and a sampler), :class:`MSEPolicy` (explicit
regression on the same encoder, the IBC paper's baseline) and :class:`MDNPolicy` (explicit, a
mixture of Gaussians acting with its most probable component) share everything but the head
and how an action is read from it.

A saved policy is a folder: ``policy.safetensors`` (weights and normalisation statistics)
and ``policy.json`` (format version, kind, configs, the counter-example bounds). Loading
rebuilds the networks from the JSON and loads the weights strictly; nothing is unpickled.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from ibc_policy.config import (
    CONFIG_FILE,
    FORMAT_VERSION,
    WEIGHTS_FILE,
    PolicyConfig,
    SamplerConfig,
)
from ibc_policy.files import replace_folder, saved_folder, write_json
from ibc_policy.inference import Generators, sample
from ibc_policy.inputs import Inputs, Normalizer, action_offset, as_tensors, stack_inputs
from ibc_policy.networks import PolicyNetwork, check_network_size
from ibc_policy.tokens import attended_places, token_places, track_prior

History = dict[str, np.ndarray]
"""What a policy keeps between calls: the frames ``{key: [B, T, ...]}``, its last actions
``{PREVIOUS_ACTION: [B, A]}`` (env units) and, for a chunk policy, the planned steps
(:data:`CHUNK_SUM`, :data:`CHUNK_WEIGHT`, :data:`CHUNK_AGE`) and, with a goal track, where
its goal heads attended (:data:`GOAL_WHERE`)."""

PREVIOUS_ACTION = "previous_action"
GOAL_WHERE = "goal_where"
"""``[B, heads, 2]`` each goal head's attended token position at the last call
(SamplerConfig.goal_track; NaN where an episode starts)."""
CHUNK_SUM, CHUNK_WEIGHT, CHUNK_AGE = "chunk_sum", "chunk_weight", "chunk_age"
"""``[B, H, A]`` the weighted sum of the chunks' actions for the next H steps (slot 0: the
last call's step), ``[B, H]`` their weights, ``[B]`` calls since each env last planned."""


class PolicyFileError(ValueError):
    """A saved policy that is missing, truncated, foreign or of another format version."""


def pick_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class BasePolicy(nn.Module):
    """Networks + statistics of a policy, and everything but how the head gives an action."""

    kind = ""

    def __init__(self, config: PolicyConfig, sampler: SamplerConfig | None = None):
        super().__init__()
        if config.kind != self.kind:
            raise ValueError(f"{type(self).__name__} needs kind={self.kind!r}, got "
                             f"{config.kind!r}")
        self.config = config
        self.sampler = sampler or SamplerConfig()
        self.network = PolicyNetwork(config)
        self.normalizer = Normalizer(config)
        self.generator = torch.Generator()
        self.generator.manual_seed(0)
        self.env_generators: list[torch.Generator] | None = None

    @property
    def device(self) -> torch.device:
        return self.normalizer.sample_low.device

    def seed(self, seed: int) -> None:
        """Reseed the sampler's generator (predict is then reproducible); drops the
        generators of :meth:`seed_envs`."""
        self.generator.manual_seed(seed)
        self.env_generators = None

    def seed_envs(self, seeds: Sequence[int | None] | None) -> None:
        """Give each env of a batch a sampler generator of its own, env ``i``'s reseeded by
        ``seeds[i]`` (None keeps it): an env's actions then depend on its own seed alone,
        not on how many envs share the batch or what ran before (an evaluation episode
        seeded by its reset seed). Batches must then hold ``len(seeds)`` observations;
        ``seeds=None`` goes back to the one generator of :meth:`seed`."""
        if seeds is None:
            self.env_generators = None
            return
        if self.env_generators is None or len(self.env_generators) != len(seeds):
            self.env_generators = [torch.Generator() for _ in seeds]
        for generator, seed in zip(self.env_generators, seeds, strict=True):
            if seed is not None:
                generator.manual_seed(int(seed))

    def generators(self, batch: int) -> Generators:
        """The sampler's generator(s) for a batch of ``batch`` observations."""
        if self.env_generators is None:
            return self.generator
        if len(self.env_generators) != batch:
            raise ValueError(f"seed_envs seeded {len(self.env_generators)} envs, the batch "
                             f"holds {batch} observations")
        return self.env_generators

    def embed(self, x: Inputs) -> torch.Tensor:
        """Observation embeddings ``[B, E]`` of unnormalised inputs."""
        x = self.normalizer.inputs(x.to(self.device))
        return self.network.encoder(x.images, x.state, x.effector, x.target, x.tokens)

    def env_action(self, normalised: torch.Tensor, x: Inputs) -> torch.Tensor:
        """The head's (normalised) actions ``[B, A]`` or ``[B, M, A]`` for inputs ``x``, in
        env units: times the gain, in the env's frame (``PolicyConfig.action_frame``),
        clipped to the action box."""
        offset = action_offset(x, self.config)
        if offset is not None and normalised.dim() == 3:
            offset = offset[:, None]
        return self.normalizer.action(normalised.float(), self.sampler.action_gain, offset)

    def act(self, x: Inputs, previous: torch.Tensor | None = None) -> torch.Tensor:
        """Actions ``[B, A]`` in env units for a batch of stacked inputs; ``previous``
        ``[B, A]`` holds each env's action of the step before (NaN at an episode's start),
        read only by a sticky mixture."""
        raise NotImplementedError

    def act_chunk(self, x: Inputs, previous: torch.Tensor | None = None) -> torch.Tensor:
        """Actions ``[B, H, A]`` for this step and the ``H - 1`` after it
        (``PolicyConfig.action_horizon``; one step for all kinds but a chunk policy's)."""
        return self.act(x, previous)[:, None]

    # --------------------------------------------------------------------- the SB3 interface
    def predict(self, observation: dict[str, Any], state: History | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True
                ) -> tuple[np.ndarray, History]:
        """The action for one observation or a batch (e.g. a VectorEnv's), one forward pass.

        Args:
            observation: ``{key: value}`` with the env's shapes, or batched ``[B, ...]``
                (a batch when ``target`` has a leading dimension).
            state: the history returned by the previous call (None at the start).
            episode_start: ``[B]`` bools; True restarts that env's history with this frame.
            deterministic: accepted for SB3 compatibility; the sampler is always seeded by
                :meth:`seed`, so the same calls give the same actions.

        Returns:
            ``(action, state)``: ``[A]`` float32 (or ``[B, A]`` for a batch), and the history.
        """
        single = np.ndim(observation["target"]) == 0
        obs = {k: np.asarray(observation[k])[None] if single else np.asarray(observation[k])
               for k in self.config.keys if k in observation}
        history = _update_history(obs, state, episode_start, self.config.history)
        previous = _previous_action(state, episode_start)
        self.eval()
        x = stack_inputs(as_tensors(history), self.config)
        with torch.no_grad(), _goal_track(self, x, history, state, episode_start):
            chunk = self.act_chunk(x, None if previous is None else torch.from_numpy(previous))
        chunk = chunk.float().cpu().numpy()
        action = chunk[:, 0] if chunk.shape[1] == 1 else _ensemble(
            history, state, chunk, episode_start, self.sampler)
        history[PREVIOUS_ACTION] = action
        return (action[0] if single else action), history

    # --------------------------------------------------------------------- files
    def save(self, path: str | Path) -> Path:
        """Write the policy folder ``path`` atomically (a crash keeps the previous one)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        weights = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(weights, str(tmp / WEIGHTS_FILE))
        meta = {"format_version": FORMAT_VERSION, "kind": self.kind,
                "config": self.config.to_dict(), "sampler": asdict(self.sampler),
                "counter_example_bounds": self.normalizer.bounds()}
        write_json(tmp / CONFIG_FILE, meta)
        replace_folder(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu",
             sampler: SamplerConfig | None = None) -> BasePolicy:
        """Rebuild a saved policy (of this class, or of any when called on BasePolicy)."""
        policy = load_policy(path, device, sampler)
        if cls is not BasePolicy and not isinstance(policy, cls):
            raise PolicyFileError(f"{path} holds a {type(policy).__name__}, not a {cls.__name__}")
        return policy


class IBCPolicy(BasePolicy):
    """Implicit BC: the head scores candidate actions; the sampler picks the best."""

    kind = "ibc"

    def score(self, embedding: torch.Tensor) -> Any:
        """``score(actions [B, N, A]) -> logits [B, N]`` for fixed embeddings ``[B, E]``."""
        return lambda actions: self.network.head(embedding, actions)

    def act(self, x: Inputs, previous: torch.Tensor | None = None) -> torch.Tensor:
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.sampler.bf16):
            emb = self.embed(x)
            n = self.normalizer
            best = sample(self.score(emb), len(emb), n.sample_low, n.sample_high, self.sampler,
                          self.generators(len(emb)))
        return self.env_action(best, x)


class MSEPolicy(BasePolicy):
    """Explicit BC: the head regresses the (normalised) action."""

    kind = "mse"

    def act(self, x: Inputs, previous: torch.Tensor | None = None) -> torch.Tensor:
        return self.act_chunk(x)[:, 0]

    def act_chunk(self, x: Inputs, previous: torch.Tensor | None = None) -> torch.Tensor:
        chunk = self.network.head(self.embed(x))
        return self.env_action(chunk.view(len(chunk), self.config.action_horizon, -1), x)


class MDNPolicy(BasePolicy):
    """Explicit BC with a mixture head: acts with a component's mean, the most probable one
    (``SamplerConfig.mixture_choice="mode"``) or the one nearest the previous action among
    the probable ones (``"sticky"``)."""

    kind = "mdn"

    def act(self, x: Inputs, previous: torch.Tensor | None = None) -> torch.Tensor:
        logits, means, _ = (t.float() for t in self.network.head(self.embed(x)))
        actions = self.env_action(means, x)  # [B, M, A]
        pick = logits.argmax(-1)
        if self.sampler.mixture_choice == "sticky" and previous is not None:
            previous = previous.to(actions)
            started = torch.isnan(previous).any(-1)
            distance = (actions - previous.nan_to_num()[:, None]).norm(dim=-1)
            probs = logits.softmax(-1)
            unlikely = probs < self.sampler.sticky_ratio * probs.amax(-1, keepdim=True)
            near = distance.masked_fill(unlikely, torch.inf).argmin(-1)
            pick = torch.where(started, pick, near)
        return actions[torch.arange(len(actions)), pick]


POLICIES: dict[str, type[BasePolicy]] = {"ibc": IBCPolicy, "mse": MSEPolicy,
                                         "mdn": MDNPolicy}


def make_policy(config: PolicyConfig, sampler: SamplerConfig | None = None) -> BasePolicy:
    """A new (untrained) policy of ``config.kind`` (refused past the size limit)."""
    check_network_size(config)
    return POLICIES[config.kind](config, sampler)


def load_policy(path: str | Path, device: str = "cpu",
                sampler: SamplerConfig | None = None) -> BasePolicy:
    """Load a policy folder written by :meth:`BasePolicy.save`; ``sampler`` overrides the
    saved sampler settings (e.g. Langevin instead of DFO)."""
    path = saved_folder(path) or Path(path)
    config_path, weights_path = path / CONFIG_FILE, path / WEIGHTS_FILE
    if not config_path.is_file() or not weights_path.is_file():
        raise PolicyFileError(f"{path} is not a saved policy: it needs {CONFIG_FILE} and "
                              f"{WEIGHTS_FILE}")
    try:
        meta = json.loads(config_path.read_text())
        if not isinstance(meta, dict):
            raise PolicyFileError(f"{config_path} holds a JSON {type(meta).__name__}, not a "
                                  f"policy config")
        meta = _upgrade(meta)
        if meta.get("format_version") != FORMAT_VERSION:
            raise PolicyFileError(f"{config_path} has format version "
                                  f"{meta.get('format_version')!r}; this code reads "
                                  f"{FORMAT_VERSION}")
        config = PolicyConfig.from_dict(meta["config"])
        policy = make_policy(config, sampler or SamplerConfig(**meta["sampler"]))
    except PolicyFileError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise PolicyFileError(f"{config_path} is not a policy config: {err}") from err
    try:
        weights = load_file(str(weights_path))
    except (SafetensorError, OSError) as err:
        raise PolicyFileError(f"{weights_path} is damaged or not safetensors: {err}") from err
    mismatch = _mismatch(policy.state_dict(), weights)
    if mismatch:
        raise PolicyFileError(f"{weights_path} does not match the networks {config_path} "
                              f"describes: {mismatch}")
    policy.load_state_dict(weights, strict=True)
    return policy.to(pick_device(device))


def _mismatch(expected: dict[str, torch.Tensor], weights: dict[str, torch.Tensor],
              shown: int = 3) -> str:
    """The first keys that are missing, unexpected or of another shape, in one line ('' when
    the weights fit)."""
    def names(keys: list[str]) -> str:
        more = f" and {len(keys) - shown} more" if len(keys) > shown else ""
        return ", ".join(keys[:shown]) + more

    missing = [k for k in expected if k not in weights]
    unexpected = [k for k in weights if k not in expected]
    shapes = [f"{k} {list(weights[k].shape)} (needs {list(expected[k].shape)})"
              for k in expected if k in weights and weights[k].shape != expected[k].shape]
    parts = [f"{what} {names(keys)}" for what, keys in
             (("missing", missing), ("unexpected", unexpected), ("shape of", shapes)) if keys]
    return "; ".join(parts)

def policy_digest(path: str | Path) -> str:
    """sha256 of a saved policy's config and weights: what decides its actions, wherever the
    folder lies."""
    folder = saved_folder(path) or Path(path)
    digest = hashlib.sha256()
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        with open(folder / name, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
    return digest.hexdigest()


def _upgrade(meta: dict) -> dict:
    """A version-1 policy.json read as version 2 (the same sampler, counted the new way)."""
    if meta.get("format_version") == 1 and isinstance(meta.get("sampler"), dict):
        sampler = dict(meta["sampler"])
        if sampler.get("method", "dfo") == "dfo":
            sampler["iterations"] = sampler.get("iterations", 3) + 1
        meta = {**meta, "format_version": 2, "sampler": sampler}
    return meta


def _previous_action(state: History | None, episode_start: np.ndarray | None
                     ) -> np.ndarray | None:
    """Each env's action of the previous call, NaN where an episode starts (None at the
    first call)."""
    if state is None or PREVIOUS_ACTION not in state:
        return None
    previous = np.array(state[PREVIOUS_ACTION], np.float32)
    if episode_start is not None:
        previous[np.asarray(episode_start, bool).reshape(len(previous))] = np.nan
    return previous


def _ensemble(history: History, state: History | None, chunk: np.ndarray,
              episode_start: np.ndarray | None, sampler: SamplerConfig) -> np.ndarray:
    """This step's action ``[B, A]`` from the chunks planned so far and ``chunk``
    ``[B, H, A]`` (used by the envs due to plan: ``sampler.replan_every``); the plans go
    into ``history``."""
    b, h, a = chunk.shape
    if sampler.replan_every > h:
        raise ValueError(f"replan_every={sampler.replan_every} is longer than the policy's "
                         f"chunk of {h} actions")
    if state is None or CHUNK_SUM not in state:
        total, weight = np.zeros((b, h, a), np.float32), np.zeros((b, h), np.float32)
        age, restart = np.zeros(b, int), np.ones(b, bool)
    else:  # one step on: the last call's slot 0 has been executed
        total = np.concatenate([state[CHUNK_SUM][:, 1:], np.zeros((b, 1, a), np.float32)], 1)
        weight = np.concatenate([state[CHUNK_WEIGHT][:, 1:], np.zeros((b, 1), np.float32)], 1)
        age, restart = state[CHUNK_AGE] + 1, np.zeros(b, bool)
    if episode_start is not None:
        restart |= np.asarray(episode_start, bool).reshape(b)
    total[restart], weight[restart] = 0.0, 0.0
    plan = restart | (age >= sampler.replan_every)
    w = np.exp(sampler.ensemble_decay * np.arange(h)).astype(np.float32)
    total[plan] += w[:, None] * chunk[plan]
    weight[plan] += w
    age[plan] = 0
    history[CHUNK_SUM], history[CHUNK_WEIGHT], history[CHUNK_AGE] = total, weight, age
    return total[:, 0] / weight[:, :1]


@contextlib.contextmanager
def _goal_track(policy: BasePolicy, x: Inputs, history: History, state: History | None,
                episode_start: np.ndarray | None):
    """Around one forward of a token policy with ``sampler.goal_track``: its goal heads'
    logits less the squared distance of each token to where the head attended at the last
    call; after it, where they attend now (``history[GOAL_WHERE]``)."""
    sigma, spec = policy.sampler.goal_track, policy.config.tokens
    if sigma is None or spec is None:
        yield
        return
    encoder = policy.network.encoder.tokens
    effector = torch.from_numpy(np.asarray(history["effector_translation"][:, -1])) \
        if spec.egocentric else None
    places = token_places(x.tokens.cpu(), effector)  # [B, S, 2] on the board
    b = len(places)
    last = np.full((b, encoder.goal_heads, 2), np.nan)
    if state is not None and GOAL_WHERE in state:
        last = np.array(state[GOAL_WHERE], np.float64)
    if episode_start is not None:
        last[np.asarray(episode_start, bool).reshape(b)] = np.nan
    encoder.goal_prior = track_prior(places, torch.from_numpy(last), sigma)
    try:
        yield
    finally:
        encoder.goal_prior = None
    history[GOAL_WHERE] = attended_places(encoder.goal_weights.cpu(), places).numpy()


def _update_history(obs: dict[str, np.ndarray], state: History | None,
                    episode_start: np.ndarray | None, length: int) -> History:
    """Append ``obs`` (``[B, ...]``) to each env's history; restart where an episode starts."""
    b = len(obs["target"])
    if state is not None and len(state["target"]) != b:
        raise ValueError(f"state holds {len(state['target'])} envs, the observation {b}")
    restart = np.ones(b, bool) if state is None else np.zeros(b, bool)
    if episode_start is not None:
        restart |= np.asarray(episode_start, bool).reshape(b)
    history: History = {}
    for key, value in obs.items():
        repeated = np.repeat(value[:, None], length, axis=1)
        if state is None:
            history[key] = repeated
            continue
        rolled = np.concatenate([state[key][:, 1:], value[:, None]], axis=1)
        rolled[restart] = repeated[restart]
        history[key] = rolled
    return history

