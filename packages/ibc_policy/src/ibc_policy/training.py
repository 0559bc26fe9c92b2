"""Training of a policy on :class:`~ibc_policy.data.PolicyData`, resumable exactly.

A run folder holds ``run.json`` (the settings), ``metrics.jsonl`` (one line per logged step or
evaluation), ``checkpoint/`` (the policy plus optimizer and generator state, replaced
crash-safely), ``best/`` (only when the run evaluates: the policy with the best evaluation
success so far) and, at the end, ``final/``. ``resume=True`` continues from ``checkpoint/``
(or the copy a crash while replacing it left) and gives the same weights as an uninterrupted
run. Under ``torchrun`` each process trains on its own batches (DDP) and only rank 0 writes.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import MISSING, asdict, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from ibc_policy.augment import mirror_board, random_shift
from ibc_policy.config import PolicyConfig, SamplerConfig, TrainConfig
from ibc_policy.data import PolicyData
from ibc_policy.files import (
    read_json_object,
    recover_folder,
    replace_folder,
    saved_folder,
    write_json,
)
from ibc_policy.inference import langevin, uniform
from ibc_policy.inputs import action_offset, stack_inputs
from ibc_policy.losses import gradient_penalty, info_nce
from ibc_policy.policy import BasePolicy, load_policy, make_policy, pick_device

logger = logging.getLogger(__name__)

RUN_FILE = "run.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_DIR, BEST_DIR, FINAL_DIR = "checkpoint", "best", "final"
RUN_FILES = (RUN_FILE, METRICS_FILE, CHECKPOINT_DIR, BEST_DIR, FINAL_DIR)
"""What a training run writes into its folder (``overwrite`` removes only these)."""
EMA_PREFIX = "ema."
"""Checkpoint tensors of the weights' moving average (the optimizer's are '<param id>.')."""
STATS_ROWS = 4096
"""Rows of the data the normalisation statistics are computed from."""
EMBED_ROWS = 256
"""Rows encoded at once by :func:`frozen_embeddings`."""

Evaluate = Callable[[BasePolicy], dict[str, Any]]
"""Scores a policy by rollouts; must return at least ``success_rate``."""


class RunExistsError(ValueError):
    """The output folder already holds a run and neither resume nor overwrite was asked."""

    def __init__(self, out: Path):
        super().__init__(f"{out} already holds a training run; pass resume (continue it) or "
                         f"overwrite (start over)")
        self.out = out


class SettingsChangedError(ValueError):
    """A resumed run was asked to continue with other settings than it was trained with."""

    def __init__(self, out: Path, changed: list[str]):
        super().__init__(f"{out} was trained with other settings ({', '.join(changed)}); "
                         f"use another folder or overwrite")
        self.out, self.changed = out, changed


def fit_statistics(policy: BasePolicy, data: PolicyData, margin: float,
                   generator: torch.Generator) -> None:
    """Normalisation statistics and counter-example bounds from (a sample of) the data."""
    n = min(len(data), STATS_ROWS)
    rows = torch.randperm(len(data), generator=generator)[:n].numpy()
    cfg = policy.config
    x = stack_inputs(data.histories(rows, cfg.keys, cfg.history), cfg)
    policy.normalizer.fit(x, torch.from_numpy(head_actions(data, cfg)), margin)


def init_encoder(policy: BasePolicy, path: str | Path) -> None:
    """Start ``policy``'s observation encoder and input statistics from the saved policy at
    ``path`` (a run folder: the policy it is scored with; the action statistics and
    counter-example bounds stay this policy's)."""
    source = load_run_policy(path)
    try:
        policy.network.encoder.load_state_dict(source.network.encoder.state_dict())
    except RuntimeError as err:
        first = str(err).strip().splitlines()[-1].strip()
        raise ValueError(f"init_encoder {path}: its encoder is not of this policy's shape "
                         f"({first})") from None
    inputs = {k: v for k, v in source.normalizer.state_dict().items()
              if not k.startswith(("action_", "sample_"))}
    policy.normalizer.load_state_dict({**policy.normalizer.state_dict(), **inputs})


def head_actions(data: PolicyData, config: PolicyConfig, rows: Any = slice(None)
                 ) -> np.ndarray:
    """``[len(rows), A]`` float32: the demonstrated actions of ``rows`` in the frame the head
    predicts (``PolicyConfig.action_frame``; :func:`ibc_policy.inputs.action_offset` of each
    step's own observation)."""
    if config.action_frame == "setpoint":
        return data.actions[rows]
    obs = data.observations
    lag = obs["effector_translation"][rows] - obs["effector_target_translation"][rows]
    return (data.actions[rows] - lag).astype(np.float32)


def shrinkage_gain(policy: BasePolicy, data: PolicyData, rows: int = 3000, seed: int = 0
                   ) -> float:
    """The demonstrated actions' mean length over the policy's on ``rows`` sampled steps of
    ``data`` (as it acts, with its saved gain undone): the ``SamplerConfig.action_gain`` that
    gives its steps the demonstrator's length."""
    picked = np.random.default_rng(seed).choice(len(data), min(rows, len(data)), replace=False)
    cfg = policy.config
    predicted = []
    policy.eval()
    for chunk in np.array_split(picked, max(1, len(picked) // 256)):
        x = stack_inputs(data.histories(chunk, cfg.keys, cfg.history), cfg)
        with torch.no_grad():
            action, offset = policy.act(x).float(), action_offset(x, cfg)
        predicted.append((action if offset is None else action - offset).cpu().numpy())
    length = np.linalg.norm(np.concatenate(predicted), axis=1).mean() / \
        policy.sampler.action_gain
    demonstrated = head_actions(data, cfg, picked)
    return float(np.linalg.norm(demonstrated, axis=1).mean() / max(length, 1e-12))


def loss_fn(policy: BasePolicy, network: torch.nn.Module, data: PolicyData, rows: np.ndarray,
            config: TrainConfig, sampler: SamplerConfig, generator: torch.Generator,
            device: torch.device, embeddings: torch.Tensor | None = None
            ) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one batch: InfoNCE over counter-examples (ibc), action MSE (mse) or the
    mixture's negative log-likelihood (mdn), plus ``goal_pick_weight`` times
    :func:`goal_pick_loss`.

    ``network`` is the policy's network or its DDP wrapper (whose forward is the encoder);
    ``embeddings``: every row's embedding (:func:`frozen_embeddings`), read instead.
    """
    loss, metrics = _action_loss(policy, network, data, rows, config, sampler, generator,
                                 device, embeddings)
    if config.goal_pick_weight > 0:
        pick = goal_pick_loss(policy, data.goal_tokens[rows], device)
        loss = loss + config.goal_pick_weight * pick
        metrics["train/goal_pick"] = pick.item()
    return loss, metrics


def goal_pick_loss(policy: BasePolicy, goal_tokens: np.ndarray, device: torch.device
                   ) -> torch.Tensor:
    """Each goal head's -log(attention mass on the labelled tokens ``goal_tokens [B, S]``) in
    the last forward of the policy's token encoder, averaged over the heads and the rows with
    a label (0 when none has one)."""
    weights = policy.network.encoder.tokens.goal_weights.float()  # [B, heads, S]
    label = torch.from_numpy(goal_tokens).to(device)
    mass = (weights * label[:, None, :]).sum(-1).clamp_min(1e-6)
    scored = label.any(-1)
    if not scored.any():
        return weights.sum() * 0.0  # keeps the graph: DDP expects every step's gradients
    return -mass.log()[scored].mean()


def _action_loss(policy: BasePolicy, network: torch.nn.Module, data: PolicyData,
                 rows: np.ndarray, config: TrainConfig, sampler: SamplerConfig,
                 generator: torch.Generator, device: torch.device,
                 embeddings: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, dict[str, float]]:
    cfg = policy.config
    x = None if embeddings is not None else stack_inputs(
        data.histories(rows, cfg.keys, cfg.history), cfg)
    valid = None  # a chunk's steps still in the episode
    if cfg.action_horizon > 1:  # the set-point frame: the env's actions as they are
        index, in_episode = data.future_index(rows, cfg.action_horizon)
        action, valid = torch.from_numpy(data.actions[index]), torch.from_numpy(in_episode)
    else:
        action = torch.from_numpy(head_actions(data, cfg, rows))
    if x is not None:
        if config.augment_mirror:
            flip = torch.rand(len(rows), generator=generator) < 0.5
            x, action = mirror_board(x, action, flip)
        x = policy.normalizer.inputs(x.to(device))
        if x.images is not None and config.augment_shift:
            x = replace(x, images=random_shift(x.images, config.augment_shift, generator))
    target = policy.normalizer.normalise_action(action.to(device))
    amp = device.type == "cuda" and config.bf16
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        emb = (embeddings[torch.from_numpy(rows).to(embeddings.device)] if x is None
               else network(x.images, x.state, x.effector, x.target, x.tokens))
        head = policy.network.head
        if cfg.kind == "mse":
            if valid is None:
                loss = F.mse_loss(head(emb).float(), target)
                return loss, {"train/mse": loss.item()}
            error = (head(emb).float().view(target.shape) - target).square().mean(-1)
            valid = valid.to(error)
            loss = (error * valid).sum() / valid.sum()
            return loss, {"train/mse": loss.item(),
                          "train/mse_first": error[:, 0].mean().item()}
        if cfg.kind == "mdn":
            loss = head.nll(emb, target)
            metrics = {"train/nll": loss.item()}
            return _with_aux(policy, emb, target, loss, metrics)
        low, high = policy.normalizer.sample_low, policy.normalizer.sample_high
        negatives = uniform(len(rows), config.counter_examples, low, high, generator)

        def score(a: torch.Tensor) -> torch.Tensor:
            return head(emb, a).float()

        if config.langevin_negatives:
            negatives = langevin(lambda a: head(emb.detach(), a).float(), negatives, low, high,
                                 sampler, generator)
        logits = score(torch.cat([target[:, None], negatives], dim=1))
        loss = info_nce(logits[:, 0], logits[:, 1:])
        metrics = {"train/info_nce": loss.item(),
                   "train/positive_rank_1": float((logits.argmax(1) == 0).float().mean())}
        loss, metrics = _with_aux(policy, emb, target, loss, metrics)
        if config.langevin_negatives:
            penalty = gradient_penalty(score, negatives)
            loss = loss + config.gradient_penalty * penalty
            metrics["train/gradient_penalty"] = penalty.item()
    return loss, metrics


def _with_aux(policy: BasePolicy, emb: torch.Tensor, target: torch.Tensor, loss: torch.Tensor,
              metrics: dict[str, float]) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss plus the explicit head's MSE (``aux_mse_weight``), when the policy has one."""
    if policy.network.aux_head is None:
        return loss, metrics
    aux = F.mse_loss(policy.network.aux_head(emb).float(), target)
    return loss + policy.config.aux_mse_weight * aux, {**metrics, "train/aux_mse": aux.item()}


@torch.no_grad()
def frozen_embeddings(policy: BasePolicy, data: PolicyData, device: torch.device
                      ) -> torch.Tensor:
    """``[len(data), E]`` every row's embedding by the policy's (frozen) encoder. With the
    encoder frozen and no augmentation a row's embedding never changes, so a head trained on
    it reads these instead of running the encoder on every batch (an energy head on a frozen
    pixel encoder: about 10x faster on 2 CPU cores, results/policies-cpu)."""
    cfg = policy.config
    parts = []
    for start in range(0, len(data), EMBED_ROWS):
        rows = np.arange(start, min(start + EMBED_ROWS, len(data)))
        x = policy.normalizer.inputs(
            stack_inputs(data.histories(rows, cfg.keys, cfg.history), cfg).to(device))
        parts.append(policy.network.encoder(x.images, x.state, x.effector, x.target,
                                            x.tokens).float())
    return torch.cat(parts)


def _embeddings_once(config: TrainConfig) -> bool:
    """Whether a run's embeddings can be computed once (:func:`frozen_embeddings`): a frozen
    encoder that sees each row the same way every time (no augmentation, no goal-pick loss
    reading its attention)."""
    return (config.freeze_encoder and not config.augment_shift and not config.augment_mirror
            and not config.goal_pick_weight)


class _Encoder(torch.nn.Module):
    """The network's encoder as the module DDP wraps (its forward is the embedding)."""

    def __init__(self, policy: BasePolicy):
        super().__init__()
        self.policy_network = policy.network

    def forward(self, *args):
        return self.policy_network.encoder(*args)


def train(policy_config: PolicyConfig, config: TrainConfig, data: PolicyData, out: str | Path,
          sampler: SamplerConfig | None = None, evaluate: Evaluate | None = None,
          resume: bool = False, overwrite: bool = False, extra: dict[str, Any] | None = None,
          on_metrics: Callable[[dict[str, Any]], None] | None = None) -> BasePolicy:
    """Train a policy into the run folder ``out`` and return it (the final weights).

    Args:
        evaluate: rollout scoring run every ``config.eval_every`` steps and at the end; the
            policy with the best ``success_rate`` (the later one on a tie) is kept in ``out/best``
            (without it there is no best: one left by earlier, evaluated steps is removed).
        resume: continue ``out/checkpoint`` exactly (a new run when there is none: its
            metrics and best/ start over).
        overwrite: remove this run's files from ``out`` first.
        extra: JSON-able facts saved in ``run.json`` (the data, the representation...).
        on_metrics: called with each metrics line (a progress bar, TensorBoard).
    """
    out = Path(out)
    sampler = sampler or SamplerConfig()
    if config.augment_mirror and (policy_config.images or policy_config.state_key or
                                  policy_config.tokens is None or
                                  policy_config.tokens.board_from_image is None or
                                  policy_config.glimpse):
        raise ValueError("augment_mirror mirrors token positions on the board: it needs "
                         "tokens with board_from_image and no images, glimpses or state "
                         "vector")
    if config.goal_pick_weight > 0:
        _check_goal_labels(policy_config, data)
    rank, world = _distributed()
    device = pick_device(config.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    main = rank == 0
    settings = {"policy": policy_config.to_dict(), "train": asdict(config),
                "sampler": asdict(sampler), "data": {"steps": len(data),
                                                     "episodes": data.num_episodes},
                **(extra or {})}
    evaluating = evaluate is not None and config.eval_every > 0
    if main:
        start_step, best = _prepare_folder(out, settings, resume, overwrite)
        if not evaluating and start_step < config.steps:
            # the steps to come are not evaluated: a best/ of earlier ones is no best of this run
            _remove(out, (BEST_DIR,))
            best = None
    if world > 1:  # the other ranks follow what rank 0 found in the folder
        dist.barrier()
        trainer = out / CHECKPOINT_DIR / "trainer.json"
        if not main:
            start_step = read_json_object(trainer)["step"] if resume and \
                trainer.is_file() else 0
            best = None

    torch.manual_seed(config.seed)  # weight init: the only use of the global generator
    policy = make_policy(policy_config, sampler)
    generator = torch.Generator().manual_seed(config.seed * 1000 + rank)
    if start_step == 0:
        fit_statistics(policy, data, config.margin, torch.Generator().manual_seed(config.seed))
        if config.init_encoder is not None:
            init_encoder(policy, config.init_encoder)
    if config.freeze_encoder:
        policy.network.encoder.requires_grad_(False)
    policy.to(device)
    optimizer = torch.optim.Adam([p for p in policy.network.parameters() if p.requires_grad],
                                 lr=config.lr)
    # what is evaluated and saved: the trained weights, or their moving average
    average = copy.deepcopy(policy).eval() if config.ema else None
    if start_step:
        _load_checkpoint(out / CHECKPOINT_DIR, policy, optimizer, generator, device, average)
    scored = average if average is not None else policy
    logger.info("counter-example bounds %s", policy.normalizer.bounds())
    network: torch.nn.Module = _Encoder(policy)
    if world > 1:
        network = torch.nn.parallel.DistributedDataParallel(
            network, device_ids=[device.index] if device.type == "cuda" else None)

    embeddings = None
    if _embeddings_once(config) and start_step < config.steps:
        embeddings = frozen_embeddings(policy, data, device)
        logger.info("the frozen encoder's embeddings of %d rows computed once", len(data))

    step, timer = start_step, time.perf_counter()
    while step < config.steps:
        for group in optimizer.param_groups:
            group["lr"] = config.lr * config.lr_decay ** (step // config.lr_decay_every)
        rows = torch.randint(len(data), (config.batch_size,), generator=generator).numpy()
        policy.train()
        loss, metrics = loss_fn(policy, network, data, rows, config, sampler, generator, device,
                                embeddings)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(policy.network.parameters(), config.grad_clip)
        optimizer.step()
        if average is not None:
            _update_average(average, policy, min(config.ema, (1 + step) / (10 + step)))
        step += 1
        if main and (step % config.log_every == 0 or step == config.steps):
            now = time.perf_counter()
            line = {"step": step, "train/loss": loss.item(), **metrics,
                    "train/lr": optimizer.param_groups[0]["lr"],
                    "perf/steps_per_s": config.log_every / max(now - timer, 1e-9)}
            timer = now
            _log(out, line, on_metrics)
        if main and evaluating and (step % config.eval_every == 0 or step == config.steps):
            result = evaluate(scored)
            _log(out, {"step": step, **{f"eval/{k}": v for k, v in result.items()
                                        if isinstance(v, int | float)}}, on_metrics)
            # a tie goes to the later, longer-trained policy (all at 0% early on: the last)
            if best is None or result["success_rate"] >= best:
                best = result["success_rate"]
                scored.save(out / BEST_DIR)
        if main and (step % config.checkpoint_every == 0 or step == config.steps):
            _save_checkpoint(out / CHECKPOINT_DIR, policy, optimizer, generator, step, best,
                             average)
    if main:
        scored.save(out / FINAL_DIR)
    return scored


@torch.no_grad()
def _check_goal_labels(policy_config: PolicyConfig, data: PolicyData) -> None:
    """goal_pick_weight needs the goal heads of a token input and a label per token of every
    row."""
    tokens = policy_config.tokens
    if tokens is None:
        raise ValueError("goal_pick_weight supervises the goal heads of a token input: the "
                         "policy has none")
    if data.goal_tokens is None:
        raise ValueError("goal_pick_weight needs the data's goal_tokens labels (PolicyData)")
    if data.goal_tokens.shape[1] != tokens.count:
        raise ValueError(f"goal_tokens label {data.goal_tokens.shape[1]} tokens a step, the "
                         f"policy reads {tokens.count}")


@torch.no_grad()  # in-place on leaves that require grad: autograd may refuse it outside
def _update_average(average: BasePolicy, policy: BasePolicy, decay: float) -> None:
    """average <- decay * average + (1 - decay) * policy; buffers (statistics) copied."""
    torch._foreach_lerp_(list(average.parameters()), list(policy.parameters()), 1 - decay)
    for mine, theirs in zip(average.buffers(), policy.buffers(), strict=True):
        mine.copy_(theirs)


def run_weights(path: str | Path) -> Path:
    """The saved policy a run folder is scored with: ``best/`` when the run evaluated (the
    best by success), else ``final/``, else ``checkpoint/`` (an unfinished run), else a
    ``best/`` alone (a copied row without its metrics); ``path`` itself when it is a saved
    policy folder."""
    path = Path(path)
    evaluated = any("eval/success_rate" in m for m in _metric_lines(path / METRICS_FILE)
                    if m is not None)
    for sub in ((BEST_DIR,) if evaluated else ()) + (FINAL_DIR, CHECKPOINT_DIR, BEST_DIR):
        if saved_folder(path / sub) is not None:
            return path / sub
    return path


def load_run_policy(path: str | Path, device: str = "cpu",
                    sampler: SamplerConfig | None = None) -> BasePolicy:
    """The policy of a run folder (:func:`run_weights`) or of a saved policy folder."""
    return load_policy(run_weights(path), device, sampler)


# ----------------------------------------------------------------------------- run folder
def check_run_folder(out: str | Path, resume: bool, overwrite: bool) -> None:
    """The folder rules that need no settings: refuse resume with overwrite, and a folder
    holding a run when neither is asked (:class:`RunExistsError`)."""
    out = Path(out)
    if resume and overwrite:
        raise ValueError("choose resume or overwrite, not both")
    has_run = out.is_dir() and any(saved_folder(out / f) is not None or (out / f).exists()
                                   for f in RUN_FILES)
    if has_run and not (resume or overwrite):
        raise RunExistsError(out)


def _prepare_folder(out: Path, settings: dict[str, Any], resume: bool, overwrite: bool
                    ) -> tuple[int, float | None]:
    """The step to start from and the best success so far, after the folder rules."""
    check_run_folder(out, resume, overwrite)
    if overwrite:
        _remove(out, RUN_FILES)
    start, best = 0, None
    trainer_path = out / CHECKPOINT_DIR / "trainer.json"
    if resume:
        recover_folder(out / CHECKPOINT_DIR)
    if resume and trainer_path.is_file():
        changed = _changed_settings(read_json_object(out / RUN_FILE), _jsonable(settings))
        if changed:
            raise SettingsChangedError(out, changed)
        trainer = read_json_object(trainer_path)
        start, best = trainer["step"], trainer["best_success"]
        _truncate_metrics(out / METRICS_FILE, start)
    elif resume:
        # a run killed before its first checkpoint starts over: its lines and best go too
        logger.info("%s holds no checkpoint to resume: starting a new run", out)
        _remove(out, (METRICS_FILE, BEST_DIR, FINAL_DIR))
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / RUN_FILE, settings)
    return start, best


def _remove(out: Path, names: tuple[str, ...]) -> None:
    """Remove these run files (files or folders) from ``out``."""
    for name in names:
        target = out / name
        shutil.rmtree(target, ignore_errors=True) if target.is_dir() else \
            target.unlink(missing_ok=True)


# Train settings a resumed run may change: they do not alter the result (steps may grow).
_RESUME_FREE = {"train": {"steps", "device", "log_every", "checkpoint_every", "eval_every"}}
# Settings sections written from dataclasses: a field added after a run was saved reads as
# its default there, so older runs stay resumable.
_SECTIONS = {"policy": PolicyConfig, "train": TrainConfig, "sampler": SamplerConfig}


def _changed_settings(saved: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The settings of ``new`` that differ from those a run was saved with."""
    changed = []
    for section in sorted(new):
        if section not in _SECTIONS:
            changed += [section] if saved.get(section) != new[section] else []
            continue
        old = {**_field_defaults(_SECTIONS[section]), **saved.get(section, {})}
        free = _RESUME_FREE.get(section, set())
        changed += [f"{section}.{k}" for k in new[section]
                    if k not in free and (k not in old or old[k] != new[section][k])]
    return changed


def _field_defaults(cls: type) -> dict[str, Any]:
    return _jsonable({f.name: _plain(f.default) for f in fields(cls) if f.default is not MISSING})


def _plain(value: Any) -> Any:
    """A default as asdict writes it (tuples of dataclasses become lists of dicts)."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return asdict(value) if is_dataclass(value) else value


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value))


def _log(out: Path, line: dict[str, Any], on_metrics) -> None:
    with open(out / METRICS_FILE, "a") as f:
        f.write(json.dumps(line) + "\n")
    if on_metrics is not None:
        on_metrics(line)


def _metric_lines(path: Path) -> list[dict[str, Any] | None]:
    """The lines of a metrics file, None for one a kill cut short (none for no file)."""
    if not path.is_file():
        return []
    lines: list[dict[str, Any] | None] = []
    for s in path.read_text().splitlines():
        try:
            line = json.loads(s)
        except json.JSONDecodeError:
            line = None
        lines.append(line if isinstance(line, dict) and "step" in line else None)
    return lines


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop the lines logged after the checkpoint a resumed run restarts from."""
    if path.is_file():
        kept = [m for m in _metric_lines(path) if m is not None and m["step"] <= step]
        path.write_text("".join(f"{json.dumps(m)}\n" for m in kept))


def _save_checkpoint(folder: Path, policy: BasePolicy, optimizer: torch.optim.Optimizer,
                     generator: torch.Generator, step: int, best: float | None,
                     average: BasePolicy | None = None) -> None:
    """The policy folder (the trained weights) plus optimizer, generator and moving-average
    state; replaced as a whole."""
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    policy.save(tmp)
    state = optimizer.state_dict()
    tensors = {f"{pid}.{k}": torch.as_tensor(v).contiguous()
               for pid, entries in state["state"].items() for k, v in entries.items()}
    tensors["generator"] = generator.get_state()
    if average is not None:
        tensors.update({f"{EMA_PREFIX}{k}": v.detach().contiguous()
                        for k, v in average.state_dict().items()})
    save_file(tensors, str(tmp / "optimizer.safetensors"))
    write_json(tmp / "trainer.json", {"step": step, "best_success": best,
                                       "param_groups": state["param_groups"]})
    replace_folder(tmp, folder)


def _load_checkpoint(folder: Path, policy: BasePolicy, optimizer: torch.optim.Optimizer,
                     generator: torch.Generator, device: torch.device,
                     average: BasePolicy | None = None) -> None:
    saved = load_policy(folder, device=str(device))
    policy.load_state_dict(saved.state_dict(), strict=True)
    tensors = load_file(str(folder / "optimizer.safetensors"))
    generator.set_state(tensors.pop("generator"))
    averaged = {k[len(EMA_PREFIX):]: tensors.pop(k) for k in list(tensors)
                if k.startswith(EMA_PREFIX)}
    if average is not None:
        if not averaged:
            raise ValueError(f"{folder} holds no moving average of the weights (the run was "
                             f"trained with ema=0); resume it with the same ema")
        average.load_state_dict(averaged, strict=True)
    trainer = read_json_object(folder / "trainer.json")
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        pid, key = name.split(".", 1)
        state.setdefault(int(pid), {})[key] = value.to(device) if value.ndim else value
    optimizer.load_state_dict({"state": state, "param_groups": trainer["param_groups"]})


def _distributed() -> tuple[int, int]:
    """(rank, world size); joins the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)
