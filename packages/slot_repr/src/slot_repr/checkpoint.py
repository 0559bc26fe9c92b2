"""Checkpoints: safetensors weights + JSON config, written atomically; nothing is unpickled.

A run folder holds ``step_<N>/`` checkpoints and ``latest.json`` naming the newest. A
checkpoint folder holds ``config.json`` (format version, model name and config, training
state), ``model.safetensors`` and, for resuming, ``optimizer.safetensors``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from slot_repr.registry import build, config_from_dict, config_to_dict, model_name

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"
LATEST_FILE = "latest.json"


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, foreign or of another format version."""


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically: a crash (or a second process) never leaves a half file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Adam-like state as flat tensors plus the JSON-able rest (param groups)."""
    state = optimizer.state_dict()
    tensors = {}
    for pid, entries in state["state"].items():
        for key, value in entries.items():
            tensors[f"{pid}.{key}"] = torch.as_tensor(value).contiguous()
    return tensors, {"param_groups": state["param_groups"]}


def _optimizer_state(tensors: dict[str, torch.Tensor], groups: dict) -> dict:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        pid, key = name.split(".", 1)
        state.setdefault(int(pid), {})[key] = value
    return {"state": state, "param_groups": groups["param_groups"]}


def save_checkpoint(run_dir: str | Path, model: nn.Module, step: int,
                    optimizer: torch.optim.Optimizer | None = None,
                    extra: dict[str, Any] | None = None,
                    extra_tensors: dict[str, torch.Tensor] | None = None,
                    keep: int = 2) -> Path:
    """Write ``run_dir/step_<step>/`` completely, then point ``latest.json`` at it.

    A crash while writing leaves the previous checkpoint as the latest one.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    final = run_dir / f"step_{step:08d}"
    tmp = run_dir / f".step_{step:08d}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(tmp / MODEL_FILE))
    config: dict[str, Any] = {
        "format_version": FORMAT_VERSION, "model": model_name(model),
        "model_config": config_to_dict(model.config), "step": step, **(extra or {}),
    }
    if optimizer is not None:
        tensors, groups = _optimizer_tensors(optimizer)
        tensors.update({f"extra.{k}": v for k, v in (extra_tensors or {}).items()})
        save_file(tensors, str(tmp / OPTIMIZER_FILE))
        config["optimizer"] = groups
    write_json(tmp / CONFIG_FILE, config)
    shutil.rmtree(final, ignore_errors=True)
    os.rename(tmp, final)
    write_json(run_dir / LATEST_FILE, {"checkpoint": final.name, "step": step})
    old = sorted(p for p in run_dir.glob("step_*") if p.is_dir() and p != final)
    for p in old[:max(0, len(old) - (keep - 1))]:
        shutil.rmtree(p, ignore_errors=True)
    return final


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder, or a run folder (its latest checkpoint)."""
    path = Path(path)
    if (path / LATEST_FILE).exists():
        try:
            name = json.loads((path / LATEST_FILE).read_text())["checkpoint"]
        except (ValueError, KeyError) as e:
            raise CheckpointError(f"{path / LATEST_FILE} is corrupt: {e}") from e
        path = path / name
    if not (path / CONFIG_FILE).exists():
        raise CheckpointError(f"{path} is not a slot_repr checkpoint: no {CONFIG_FILE}")
    return path


def read_config(path: str | Path) -> dict[str, Any]:
    path = resolve_checkpoint(path)
    try:
        config = json.loads((path / CONFIG_FILE).read_text())
    except ValueError as e:
        raise CheckpointError(f"{path / CONFIG_FILE} is corrupt or truncated: {e}") from e
    if config.get("format_version") != FORMAT_VERSION or "model" not in config:
        raise CheckpointError(
            f"{path / CONFIG_FILE} is not a slot_repr checkpoint of format {FORMAT_VERSION} "
            f"(format_version={config.get('format_version')!r})")
    return config


def _load_tensors(file: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(file))
    except (SafetensorError, OSError, FileNotFoundError) as e:
        raise CheckpointError(f"{file} is missing, truncated or not safetensors: {e}") from e


def load_model(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild a model from its config and load its weights strictly."""
    path = resolve_checkpoint(path)
    config = read_config(path)
    model = build(config["model"], config_from_dict(config["model"], config["model_config"]))
    state = _load_tensors(path / MODEL_FILE)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path / MODEL_FILE} does not fit its config: {e}") from e
    return model, config


def load_optimizer_state(path: str | Path, optimizer: torch.optim.Optimizer
                         ) -> dict[str, torch.Tensor]:
    """Restore an optimizer; returns the extra tensors saved beside it (e.g. RNG states)."""
    path = resolve_checkpoint(path)
    config = read_config(path)
    tensors = _load_tensors(path / OPTIMIZER_FILE)
    extra = {k.removeprefix("extra."): v for k, v in tensors.items() if k.startswith("extra.")}
    own = {k: v for k, v in tensors.items() if not k.startswith("extra.")}
    optimizer.load_state_dict(_optimizer_state(own, config["optimizer"]))
    return extra


def load_encoder(path: str | Path, device: str | torch.device = "cpu") -> nn.Module:
    """A frozen model (eval mode, no gradients) with its ``config``; see :func:`load_model`."""
    model, _ = load_model(path)
    model.eval().requires_grad_(False)
    return model.to(device)
