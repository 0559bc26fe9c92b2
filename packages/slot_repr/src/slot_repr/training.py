"""Self-supervised training of the representations, resumable, on one device or under DDP.

Reads frames as uint8 arrays (the tools load them from a demonstration dataset), so this
module knows nothing of the simulator or of dataset files.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from PIL import Image  # the mask pictures; imported here so a missing Pillow fails at once
from torch import nn

from slot_repr.checkpoint import (
    CheckpointError,
    load_model,
    load_optimizer_state,
    plan_run,
    save_checkpoint,
)
from slot_repr.device import pick_device
from slot_repr.interface import ObjectCentricEncoder
from slot_repr.metrics import best_overlap, fg_ari
from slot_repr.modules import EncoderSettings, to_model_input
from slot_repr.registry import build, config_name, config_to_dict

logger = logging.getLogger(__name__)

METRICS_FILE = "metrics.jsonl"
RUN_FILES = (METRICS_FILE, "masks_*.png", "tensorboard")
"""What a training run writes besides its checkpoints (globs; see checkpoint.plan_run)."""


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping (the model's sizes live in its own config)."""

    steps: int = 2000
    """Optimiser steps in all (a resumed run continues up to this)."""
    batch_size: int = 32
    """Frames per step (per process under DDP)."""
    lr: float = 4e-4
    """Adam's peak learning rate."""
    warmup_steps: int = 500
    """Linear warm-up of the learning rate from 0."""
    decay_rate: float = 0.5
    """Factor of the exponential decay, applied per decay_steps."""
    decay_steps: int = 100_000
    """The rate is multiplied by decay_rate every decay_steps (official: 0.5 per 100k)."""
    grad_clip: float | None = None
    """Clip the gradient norm to this (None: no clipping, as the official code)."""
    seed: int = 0
    """Seed of the initialisation, the batches and the augmentations."""
    checkpoint_every: int = 200
    """Save a checkpoint every this many steps (and at the end); the two newest intact stay."""
    eval_every: int = 200
    """Score the held-out frames every this many steps."""
    image_every: int = 500
    """Write a PNG of inputs, reconstructions and masks every this many steps (0: never)."""
    eval_frames: int = 256
    """Held-out frames scored at each evaluation."""
    device: str = "auto"
    """Where to train: auto (CUDA when present), cpu, cuda, cuda:1, ..."""
    amp: bool | None = None
    """bfloat16 autocast; None: on CUDA only."""
    init_from: str | None = None
    """Start from the weights of this checkpoint (or run folder) of a model of the same sizes,
    with a fresh optimiser and schedule: a fine-tune, e.g. with another training option
    such as crop_context. None: a new initialisation."""
    distill_from: str | None = None
    """A Slot Attention checkpoint (or run folder) whose masks, as its posterior_sigma reads
    them on each training crop, the model's last attention map learns to give as well
    (cross-entropy over the slots, added to the reconstruction loss): a fast reader that
    keeps a decoder-read teacher's binding. Slots correspond by index, so start from the
    teacher's weights (init_from). None: no teacher."""
    distill_weight: float = 1.0
    """Weight of that cross-entropy."""

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "checkpoint_every", "eval_every", "eval_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.warmup_steps < 0 or not 0 < self.decay_rate <= 1:
            raise ValueError(f"bad schedule: lr={self.lr}, warmup_steps={self.warmup_steps}, "
                             f"decay_rate={self.decay_rate}")


class SettingsChangedError(ValueError):
    """A resume asked with settings or data other than the run's: its checkpoints and its
    recorded held-out split would describe another run."""


# Train settings a resumed run may change: they do not alter the weights (steps may grow).
# The evaluations draw from the augmentation generator (MoCo's views), so eval_* are not free.
_RESUME_FREE = {"steps", "device", "checkpoint_every", "image_every"}
# What a data record may differ in: where the dataset lies, not which frames it holds.
_DATA_FREE = {"path"}


def _changed_settings(saved: dict[str, Any], config: TrainConfig,
                      data: dict[str, Any] | None) -> list[str]:
    """The settings and data facts of this run that differ from those of checkpoint
    ``saved``. Fields added since it was written read as their defaults; data facts it does
    not record are not compared, so older runs stay resumable."""
    defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
    old = {**_jsonable(defaults), **saved.get("train", {})}
    changed = [f"train.{k}" for k, v in _jsonable(asdict(config)).items()
               if k not in _RESUME_FREE and old.get(k) != v]
    old_data, new_data = saved.get("data") or {}, _jsonable(data or {})
    return changed + [f"data.{k}" for k in sorted(old_data.keys() & new_data.keys())
                      if k not in _DATA_FREE and old_data[k] != new_data[k]]


def _load_weights(model: nn.Module, path: str) -> None:
    """Copy the weights (and buffers: the median frame, the slot noise's step count) of the
    checkpoint at ``path`` into ``model``; ValueError naming it when the two differ."""
    source, saved = load_model(path)
    if saved["model"] != config_name(model.config) or source.state_dict().keys() != \
            model.state_dict().keys() or any(
            v.shape != model.state_dict()[k].shape for k, v in source.state_dict().items()):
        raise ValueError(f"--train.init-from {path} holds a {saved['model']} model of other "
                         f"sizes than the one to train: give a checkpoint of the same model")
    model.load_state_dict(source.state_dict())


def _teacher(config: TrainConfig, model: nn.Module, device: torch.device) -> nn.Module | None:
    """The frozen model of ``config.distill_from`` (None: none); ValueError when it cannot
    teach ``model``."""
    if config.distill_from is None:
        return None
    teacher, saved = load_model(config.distill_from)
    if not isinstance(teacher, ObjectCentricEncoder) or not isinstance(
            model, ObjectCentricEncoder) or teacher.config.num_slots != model.config.num_slots:
        raise ValueError(f"--train.distill-from {config.distill_from} holds a {saved['model']} "
                         f"model: the teacher and the model must both be Slot Attention "
                         f"models with the same number of slots")
    return teacher.to(device).eval().requires_grad_(False)


def learning_rate_factor(step: int, config: TrainConfig) -> float:
    """Linear warm-up, then exponential decay from step 0 (the official schedule)."""
    warm = min(1.0, (step + 1) / config.warmup_steps) if config.warmup_steps else 1.0
    return warm * config.decay_rate ** (step / config.decay_steps)


class _Objective(nn.Module):
    """forward() = the model's loss, so DistributedDataParallel sees a forward call; with a
    ``teacher`` plus ``weight`` x the cross-entropy of the model's attention to its masks."""

    def __init__(self, model: nn.Module, teacher: nn.Module | None = None, weight: float = 1.0):
        super().__init__()
        self.model, self.weight = model, weight
        self.teacher = [teacher]  # a list: not a submodule, so never trained nor saved

    def forward(self, batch: torch.Tensor, generator: torch.Generator):
        loss, out = self.model.loss(batch, generator)
        teacher = self.teacher[0]
        if teacher is None:
            return loss, out
        with torch.no_grad():
            masks = teacher.posterior(teacher(out["input"], out["offset"]), out["input"])
        attention = out["attn"].float().clamp_min(1e-8).log()
        distill = -(masks.flatten(2).float() * attention).sum(dim=1).mean()
        return loss + self.weight * distill, {**out, "distill": distill}


@dataclass
class _Distributed:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device: torch.device) -> _Distributed:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Distributed()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return _Distributed(dist.get_rank(), dist.get_world_size())


def train(model_config: EncoderSettings, config: TrainConfig, out: str | Path,
          train_frames: np.ndarray, eval_frames: np.ndarray,
          eval_segmentation: np.ndarray | None = None, object_ids: np.ndarray | None = None,
          resume: bool = False, overwrite: bool = False,
          progress: Callable[[int, dict[str, float]], None] | None = None,
          data: dict[str, Any] | None = None) -> nn.Module:
    """Train the model ``model_config`` builds on ``train_frames`` ``[N, H, W, 3]`` uint8.

    Checkpoints go to ``out`` every ``checkpoint_every`` steps and at the end; with
    ``resume`` the newest intact one is continued exactly (weights, optimiser, schedule, RNG),
    so an interruption loses at most ``checkpoint_every`` steps. An ``out`` that holds a run
    already is refused unless ``resume`` or ``overwrite`` (start over) is given; see
    :func:`slot_repr.checkpoint.plan_run` for the rules. Metrics go to ``out/metrics.jsonl``
    (and TensorBoard when installed). Under ``torchrun`` each process trains on its own
    batches and gradients are averaged; only rank 0 writes. ``data`` (JSON-able: where the
    frames came from, e.g. the dataset and its split) goes into every checkpoint's config.

    Returns:
        The trained model (unwrapped), in eval mode.
    """
    out = Path(out)
    device = pick_device(config.device)
    world = _init_distributed(device)
    if world.world > 1 and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    amp = device.type == "cuda" if config.amp is None else config.amp
    _check_frames(train_frames, eval_frames, model_config.image_size)
    plan = plan_run(out, resume, overwrite, RUN_FILES)  # the same answer on every rank
    if world.world > 1:
        dist.barrier()  # every rank has looked at out before rank 0 changes it

    torch.manual_seed(config.seed)  # parameter initialisation, the same on every rank
    start_step = 0
    if plan.resume_from is not None:
        model, saved = load_model(plan.resume_from)
        # model.config fills options added since the checkpoint with their defaults (off)
        if (saved["model"] != config_name(model_config)
                or config_to_dict(model.config) != config_to_dict(model_config)):
            raise CheckpointError(f"{out} holds a {saved['model']} model with another config: "
                                  "resume with the same model settings or choose another out")
        changed = _changed_settings(saved, config, data)
        if changed:
            raise SettingsChangedError(
                f"{out} was trained with other settings or data ({', '.join(changed)}): "
                "resume with the same ones, pass --overwrite to start over, or choose another "
                "out")
        start_step = int(saved["step"])
    else:
        model = build(model_config)
        if hasattr(model, "fit_background"):  # data statistics the loss needs, saved with it
            model.fit_background(train_frames)
        if config.init_from is not None:
            _load_weights(model, config.init_from)
    if world.main:
        plan.apply()  # after every check above, so a refused run removes nothing
    model.to(device)
    objective: nn.Module = _Objective(model, _teacher(config, model, device),
                                      config.distill_weight)
    if world.world > 1:
        objective = nn.parallel.DistributedDataParallel(
            objective, device_ids=[device.index] if device.type == "cuda" else None)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.lr)
    sampler = torch.Generator().manual_seed(config.seed * 1000 + world.rank)
    augment = torch.Generator(device=device).manual_seed(config.seed * 1000 + 500 + world.rank)
    if start_step:
        extra = load_optimizer_state(plan.resume_from, optimizer)
        sampler.set_state(extra[f"sampler.{world.rank}"])
        augment.set_state(extra[f"augment.{world.rank}"].to(torch.uint8))
        _truncate_metrics(out / METRICS_FILE, start_step)
    for group in optimizer.param_groups:
        group["lr"] = config.lr * learning_rate_factor(start_step, config)

    writer = _open_tensorboard(out) if world.main else None
    eval_idx = np.linspace(0, len(eval_frames) - 1, min(config.eval_frames, len(eval_frames)))
    eval_idx = eval_idx.astype(int)
    model.train()
    clock, clock_step = time.perf_counter(), start_step  # training speed between evaluations
    for step in range(start_step, config.steps):
        idx = torch.randint(len(train_frames), (config.batch_size,), generator=sampler)
        batch = to_model_input(torch.from_numpy(train_frames[idx.numpy()])).to(device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
            loss, parts = objective(batch, augment)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        done = step + 1
        for group in optimizer.param_groups:
            group["lr"] = config.lr * learning_rate_factor(done, config)
        record: dict[str, float] = {}
        if world.main and (done % config.eval_every == 0 or done == config.steps):
            speed = (done - clock_step) / (time.perf_counter() - clock)
            record = {"train/loss": float(loss.detach()),
                      **({"train/distill": float(parts["distill"])} if "distill" in parts else {}),
                      "train/lr": optimizer.param_groups[0]["lr"], "perf/steps_per_s": speed,
                      **evaluate(model, eval_frames[eval_idx],
                                 None if eval_segmentation is None else eval_segmentation[eval_idx],
                                 object_ids, device, augment)}
            _log(out, writer, done, record)
            model.train()
            clock, clock_step = time.perf_counter(), done
        if world.main and config.image_every and done % config.image_every == 0 \
                and isinstance(model, ObjectCentricEncoder):
            write_mask_grid(model, eval_frames[eval_idx[:4]], out / f"masks_{done:08d}.png",
                            device)
            model.train()
        if done % config.checkpoint_every == 0 or done == config.steps:
            _checkpoint(out, model, done, optimizer, sampler, augment, config, world, data)
        if progress is not None and world.main:
            progress(done, record or {"train/loss": float(loss.detach())})
    if writer is not None:
        writer.close()
    return model.eval()


def _checkpoint(out: Path, model: nn.Module, step: int, optimizer, sampler, augment,
                config: TrainConfig, world: _Distributed,
                data: dict[str, Any] | None = None) -> None:
    states = {f"sampler.{world.rank}": sampler.get_state(),
              f"augment.{world.rank}": augment.get_state().cpu()}
    if world.world > 1:  # every rank's generators go into rank 0's checkpoint
        gathered: list[Any] = [None] * world.world
        dist.all_gather_object(gathered, states)
        states = {k: v for part in gathered for k, v in part.items()}
    if world.main:
        extra = {"train": _jsonable(asdict(config)), **({"data": _jsonable(data)} if data else {})}
        save_checkpoint(out, model, step, optimizer, extra=extra, extra_tensors=states)
    if world.world > 1:
        dist.barrier()


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d, default=str))


def _check_frames(train_frames: np.ndarray, eval_frames: np.ndarray, size: tuple[int, int]
                  ) -> None:
    for name, frames in (("train_frames", train_frames), ("eval_frames", eval_frames)):
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != (*size, 3):
            raise ValueError(f"{name} must be uint8 [N, {size[0]}, {size[1]}, 3] to match the "
                             f"model's image_size, got {frames.dtype} {frames.shape}")
        if len(frames) == 0:
            raise ValueError(f"{name} is empty")


@torch.no_grad()
def evaluate(model: nn.Module, frames: np.ndarray, segmentation: np.ndarray | None,
             object_ids: np.ndarray | None, device: torch.device,
             generator: torch.Generator | None = None, batch_size: int = 32) -> dict[str, float]:
    """Held-out loss (in eval mode, so the loss changes no state); for a model with masks and
    GT segmentation also FG-ARI and the objects' best overlap (mean over the ``object_ids`` in
    view of the best slot's IoU). FG-ARI is left out when no frame shows two objects (one
    block: it is undefined there)."""
    model.eval()
    losses, scores, overlaps = [], [], []
    for start in range(0, len(frames), batch_size):
        batch = to_model_input(torch.from_numpy(frames[start:start + batch_size])).to(device)
        loss, out = model.loss(batch, generator)
        losses.append(float(loss) * len(batch))
        if "masks" in out and segmentation is not None:
            masks = out["masks"].float().cpu().numpy()
            truth = segmentation[start:start + batch_size]
            scores.append(fg_ari(truth, masks, object_ids=object_ids))
            if object_ids is not None:
                overlaps.append(best_overlap(truth, masks, object_ids))
    record = {"eval/loss": float(np.sum(losses) / len(frames))}
    ari = np.concatenate(scores) if scores else np.empty(0)
    if len(ari):
        record["eval/fg_ari"] = float(ari.mean())
    if overlaps:
        overlap = np.concatenate(overlaps)
        seen = ~np.isnan(overlap)
        record["eval/object_iou"] = float(overlap[seen].mean()) if seen.any() else math.nan
    return record


def write_mask_grid(model: nn.Module, frames: np.ndarray, path: Path,
                    device: torch.device) -> None:
    """PNG: per row, the input, its reconstruction and each slot's mask (as grey)."""
    model.eval()
    with torch.no_grad():
        out = model(to_model_input(torch.from_numpy(frames)).to(device))
    recon = ((out["recon"].float().clamp(-1, 1) + 1) * 127.5).byte().permute(0, 2, 3, 1).cpu()
    masks = (out["masks"].float() * 255).byte().cpu()
    rows = []
    for i in range(len(frames)):
        tiles = [frames[i], recon[i].numpy()]
        tiles += [np.repeat(m.numpy()[..., None], 3, axis=2) for m in masks[i]]
        rows.append(np.concatenate(tiles, axis=1))
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def _open_tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # optional: metrics.jsonl is always written
        return None
    return SummaryWriter(str(out / "tensorboard"))


def _log(out: Path, writer, step: int, record: dict[str, float]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / METRICS_FILE, "a") as f:
        f.write(json.dumps({"step": step, **record}) + "\n")
    if writer is not None:
        for key, value in record.items():
            writer.add_scalar(key, value, step)
    logger.info("step %d %s", step, record)


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop metrics logged after the checkpoint being resumed (they will be redone), and a
    line a kill cut short."""
    if not path.exists():
        return
    lines = [line for line in path.read_text().splitlines()
             if (logged := _line_step(line)) is not None and logged <= step]
    path.write_text("".join(line + "\n" for line in lines))


def _line_step(line: str) -> int | None:
    """The step of a metrics line; None for a line that is not a whole record."""
    try:
        record = json.loads(line)
    except json.JSONDecodeError:
        return None
    return record.get("step") if isinstance(record, dict) else None
