"""Training of a policy on :class:`~ibc_policy.data.PolicyData`, resumable exactly.

A run folder holds ``run.json`` (the settings), ``metrics.jsonl`` (one line per logged step or
evaluation), ``checkpoint/`` (the policy plus optimizer and generator state, replaced
atomically), ``best/`` (the policy with the best evaluation success so far) and, at the end,
``final/``. ``resume=True`` continues from ``checkpoint/`` and gives the same weights as an
uninterrupted run. Under ``torchrun`` each process trains on its own batches (DDP) and only
rank 0 writes.
"""

from __future__ import annotations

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

from ibc_policy.augment import random_shift
from ibc_policy.config import PolicyConfig, SamplerConfig, TrainConfig
from ibc_policy.data import PolicyData
from ibc_policy.inference import langevin, uniform
from ibc_policy.inputs import stack_inputs
from ibc_policy.losses import gradient_penalty, info_nce
from ibc_policy.policy import BasePolicy, load_policy, make_policy, pick_device, replace_folder

logger = logging.getLogger(__name__)

RUN_FILE = "run.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_DIR, BEST_DIR, FINAL_DIR = "checkpoint", "best", "final"
RUN_FILES = (RUN_FILE, METRICS_FILE, CHECKPOINT_DIR, BEST_DIR, FINAL_DIR)
"""What a training run writes into its folder (``overwrite`` removes only these)."""
STATS_ROWS = 4096
"""Rows of the data the normalisation statistics are computed from."""

Evaluate = Callable[[BasePolicy], dict[str, Any]]
"""Scores a policy by rollouts; must return at least ``success_rate``."""


class RunExistsError(ValueError):
    """The output folder already holds a run and neither resume nor overwrite was asked."""


def fit_statistics(policy: BasePolicy, data: PolicyData, margin: float,
                   generator: torch.Generator) -> None:
    """Normalisation statistics and counter-example bounds from (a sample of) the data."""
    n = min(len(data), STATS_ROWS)
    rows = torch.randperm(len(data), generator=generator)[:n].numpy()
    cfg = policy.config
    x = stack_inputs(data.histories(rows, cfg.keys, cfg.history), cfg)
    policy.normalizer.fit(x, torch.from_numpy(data.actions), margin)


def loss_fn(policy: BasePolicy, network: torch.nn.Module, data: PolicyData, rows: np.ndarray,
            config: TrainConfig, sampler: SamplerConfig, generator: torch.Generator,
            device: torch.device) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one batch: InfoNCE over counter-examples (ibc) or action MSE (mse).

    ``network`` is the policy's network or its DDP wrapper (whose forward is the encoder).
    """
    cfg = policy.config
    x = policy.normalizer.inputs(
        stack_inputs(data.histories(rows, cfg.keys, cfg.history), cfg).to(device))
    if x.images is not None and config.augment_shift:
        x = replace(x, images=random_shift(x.images, config.augment_shift, generator))
    target = policy.normalizer.normalise_action(data.action_tensor(rows).to(device))
    amp = device.type == "cuda" and config.bf16
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        emb = network(x.images, x.state, x.effector, x.target)
        head = policy.network.head
        if cfg.kind == "mse":
            loss = F.mse_loss(head(emb).float(), target)
            return loss, {"train/mse": loss.item()}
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
        if config.langevin_negatives:
            penalty = gradient_penalty(score, negatives)
            loss = loss + config.gradient_penalty * penalty
            metrics["train/gradient_penalty"] = penalty.item()
    return loss, metrics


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
            policy with the best ``success_rate`` (the later one on a tie) is kept in ``out/best``.
        resume: continue ``out/checkpoint`` exactly (a new run when there is none).
        overwrite: remove this run's files from ``out`` first.
        extra: JSON-able facts saved in ``run.json`` (the data, the representation...).
        on_metrics: called with each metrics line (a progress bar, TensorBoard).
    """
    out = Path(out)
    sampler = sampler or SamplerConfig()
    rank, world = _distributed()
    device = pick_device(config.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    main = rank == 0
    settings = {"policy": policy_config.to_dict(), "train": asdict(config),
                "sampler": asdict(sampler), "data": {"steps": len(data),
                                                     "episodes": data.num_episodes},
                **(extra or {})}
    if main:
        start_step, best = _prepare_folder(out, settings, resume, overwrite)
    if world > 1:  # the other ranks follow what rank 0 found in the folder
        dist.barrier()
        trainer = out / CHECKPOINT_DIR / "trainer.json"
        if not main:
            start_step = json.loads(trainer.read_text())["step"] if resume and \
                trainer.is_file() else 0
            best = None

    torch.manual_seed(config.seed)  # weight init: the only use of the global generator
    policy = make_policy(policy_config, sampler)
    generator = torch.Generator().manual_seed(config.seed * 1000 + rank)
    if start_step == 0:
        fit_statistics(policy, data, config.margin, torch.Generator().manual_seed(config.seed))
    policy.to(device)
    optimizer = torch.optim.Adam(policy.network.parameters(), lr=config.lr)
    if start_step:
        _load_checkpoint(out / CHECKPOINT_DIR, policy, optimizer, generator, device)
    logger.info("counter-example bounds %s", policy.normalizer.bounds())
    network: torch.nn.Module = _Encoder(policy)
    if world > 1:
        network = torch.nn.parallel.DistributedDataParallel(
            network, device_ids=[device.index] if device.type == "cuda" else None)

    step, timer = start_step, time.perf_counter()
    while step < config.steps:
        for group in optimizer.param_groups:
            group["lr"] = config.lr * config.lr_decay ** (step // config.lr_decay_every)
        rows = torch.randint(len(data), (config.batch_size,), generator=generator).numpy()
        policy.train()
        loss, metrics = loss_fn(policy, network, data, rows, config, sampler, generator, device)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(policy.network.parameters(), config.grad_clip)
        optimizer.step()
        step += 1
        if main and (step % config.log_every == 0 or step == config.steps):
            now = time.perf_counter()
            line = {"step": step, "train/loss": loss.item(), **metrics,
                    "train/lr": optimizer.param_groups[0]["lr"],
                    "perf/steps_per_s": config.log_every / max(now - timer, 1e-9)}
            timer = now
            _log(out, line, on_metrics)
        evaluating = evaluate is not None and config.eval_every and (
            step % config.eval_every == 0 or step == config.steps)
        if main and evaluating:
            result = evaluate(policy)
            _log(out, {"step": step, **{f"eval/{k}": v for k, v in result.items()
                                        if isinstance(v, int | float)}}, on_metrics)
            # a tie goes to the later, longer-trained policy (all at 0% early on: the last)
            if best is None or result["success_rate"] >= best:
                best = result["success_rate"]
                policy.save(out / BEST_DIR)
        if main and (step % config.checkpoint_every == 0 or step == config.steps):
            _save_checkpoint(out / CHECKPOINT_DIR, policy, optimizer, generator, step, best)
    if main:
        policy.save(out / FINAL_DIR)
        if not (out / BEST_DIR).exists():
            policy.save(out / BEST_DIR)
    return policy


def load_run_policy(path: str | Path, device: str = "cpu",
                    sampler: SamplerConfig | None = None) -> BasePolicy:
    """A policy from a run folder (its ``best/``, else ``final/``, else ``checkpoint/``) or
    from a saved policy folder."""
    path = Path(path)
    for sub in (BEST_DIR, FINAL_DIR, CHECKPOINT_DIR):
        if (path / sub).is_dir():
            return load_policy(path / sub, device, sampler)
    return load_policy(path, device, sampler)


# ----------------------------------------------------------------------------- run folder
def _prepare_folder(out: Path, settings: dict[str, Any], resume: bool, overwrite: bool
                    ) -> tuple[int, float | None]:
    """The step to start from and the best success so far, after the folder rules."""
    if resume and overwrite:
        raise ValueError("choose resume or overwrite, not both")
    has_run = out.is_dir() and any((out / f).exists() for f in RUN_FILES)
    if has_run and not (resume or overwrite):
        raise RunExistsError(f"{out} already holds a training run; pass resume (continue it) "
                             f"or overwrite (start over)")
    if overwrite:
        for name in RUN_FILES:
            target = out / name
            shutil.rmtree(target, ignore_errors=True) if target.is_dir() else \
                target.unlink(missing_ok=True)
    start, best = 0, None
    if resume and (out / CHECKPOINT_DIR / "trainer.json").is_file():
        saved = json.loads((out / RUN_FILE).read_text())
        changed = _changed_settings(saved, _jsonable(settings))
        if changed:
            raise ValueError(f"{out} was trained with other settings ({', '.join(changed)}); "
                             f"use another folder or overwrite")
        trainer = json.loads((out / CHECKPOINT_DIR / "trainer.json").read_text())
        start, best = trainer["step"], trainer["best_success"]
        _truncate_metrics(out / METRICS_FILE, start)
    elif resume:
        logger.info("%s holds no checkpoint to resume: starting a new run", out)
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / RUN_FILE, settings)
    return start, best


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


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _log(out: Path, line: dict[str, Any], on_metrics) -> None:
    with open(out / METRICS_FILE, "a") as f:
        f.write(json.dumps(line) + "\n")
    if on_metrics is not None:
        on_metrics(line)


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop the lines logged after the checkpoint a resumed run restarts from."""
    if not path.is_file():
        return
    lines = [s for s in path.read_text().splitlines() if s.strip()]
    kept = []
    for s in lines:
        try:
            if json.loads(s)["step"] <= step:
                kept.append(s)
        except (json.JSONDecodeError, KeyError):
            continue  # a line cut by a kill
    path.write_text("".join(f"{s}\n" for s in kept))


def _save_checkpoint(folder: Path, policy: BasePolicy, optimizer: torch.optim.Optimizer,
                     generator: torch.Generator, step: int, best: float | None) -> None:
    """The policy folder plus optimizer and generator state; replaced as a whole."""
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    policy.save(tmp)
    state = optimizer.state_dict()
    tensors = {f"{pid}.{k}": torch.as_tensor(v).contiguous()
               for pid, entries in state["state"].items() for k, v in entries.items()}
    tensors["generator"] = generator.get_state()
    save_file(tensors, str(tmp / "optimizer.safetensors"))
    _write_json(tmp / "trainer.json", {"step": step, "best_success": best,
                                       "param_groups": state["param_groups"]})
    replace_folder(tmp, folder)


def _load_checkpoint(folder: Path, policy: BasePolicy, optimizer: torch.optim.Optimizer,
                     generator: torch.Generator, device: torch.device) -> None:
    saved = load_policy(folder, device=str(device))
    policy.load_state_dict(saved.state_dict(), strict=True)
    tensors = load_file(str(folder / "optimizer.safetensors"))
    generator.set_state(tensors.pop("generator"))
    trainer = json.loads((folder / "trainer.json").read_text())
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
