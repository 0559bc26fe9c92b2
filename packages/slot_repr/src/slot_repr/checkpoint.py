"""Checkpoints: safetensors weights + JSON config, written atomically; nothing is unpickled.

A run folder holds ``step_<N>/`` checkpoints and ``latest.json`` naming the newest. A
checkpoint folder holds ``config.json`` (format version, model name and config, training
state), ``model.safetensors`` and, for resuming, ``optimizer.safetensors``. A checkpoint
made from another by adding weights (``weights_from``: tools/train_mask_head.py's) holds only
what it adds and names the other, by its path from this folder: its weights are the other's
and its own, with no second copy.

:func:`plan_run` holds the rules for training into a folder that already holds something
(refuse, resume from the newest intact checkpoint, or start over), for every trainer.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from slot_repr.interface import Encoder
from slot_repr.registry import build, config_from_dict, config_to_dict, model_name

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"
LATEST_FILE = "latest.json"
CHECKPOINT_FILES = ("step_*", ".step_*.tmp", LATEST_FILE)
"""What save_checkpoint writes into a run folder (glob patterns)."""
_STEP_DIR = re.compile(r"step_(\d+)")

logger = logging.getLogger(__name__)


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, foreign or of another format version."""


class RunExistsError(ValueError):
    """A folder that already holds a run, where neither resuming nor starting over was asked."""


@contextlib.contextmanager
def replacing(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """A file that replaces ``path`` whole when the block ends, and leaves nothing when it
    raises (a kill included: only a temporary, ``.NAME.<pid>.<thread>.tmp``, is ever
    partial): written to a temporary private to this process and thread, fsynced, renamed
    over ``path``, the folder fsynced so the rename survives a power cut."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if hasattr(os, "O_DIRECTORY"):  # POSIX
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_json(path: str | Path, data: Any) -> None:
    """slot_repr's one JSON writer, for every file a run or a tool writes: a reader (or a
    crash, or a second writer) sees the old file or the new one, never a part
    (:func:`replacing`). The text is made first, so a value that is not JSON fails before any
    file is touched. (push_env has the same contract in ``push_env.io.write_json_atomic``:
    each package installs without the other.)
    """
    text = json.dumps(data, indent=1)
    with replacing(path) as f:
        f.write(text)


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
                    keep: int = 2, weights_from: Path | None = None) -> Path:
    """Write ``run_dir/step_<step>/`` completely, then point ``latest.json`` at it.

    A crash while writing leaves the previous checkpoint as the latest one. ``weights_from``:
    a checkpoint whose weights the model's are but for some it adds; only those are written.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    final = run_dir / f"step_{step:08d}"
    tmp = run_dir / f".step_{step:08d}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    config: dict[str, Any] = {
        "format_version": FORMAT_VERSION, "model": model_name(model),
        "model_config": config_to_dict(model.config), "step": step, **(extra or {}),
    }
    if weights_from is not None:
        base = model_state(weights_from)
        if any(not torch.equal(base[k], state[k]) for k in base.keys() & state.keys()):
            raise ValueError(f"the model's weights are not {weights_from}'s")
        state = {k: v for k, v in state.items() if k not in base}
        config["weights_from"] = os.path.relpath(Path(weights_from).resolve(), final.resolve())
    save_file(state, str(tmp / MODEL_FILE))
    if optimizer is not None:
        tensors, groups = _optimizer_tensors(optimizer)
        tensors.update({f"extra.{k}": v for k, v in (extra_tensors or {}).items()})
        save_file(tensors, str(tmp / OPTIMIZER_FILE))
        config["optimizer"] = groups
    write_json(tmp / CONFIG_FILE, config)
    shutil.rmtree(final, ignore_errors=True)
    os.rename(tmp, final)
    write_json(run_dir / LATEST_FILE, {"checkpoint": final.name, "step": step})
    _prune(run_dir, step, keep)
    return final


def _step_dirs(run_dir: Path) -> list[Path]:
    """The checkpoint folders of a run, highest step first."""
    dirs = [p for p in run_dir.glob("step_*") if p.is_dir() and _STEP_DIR.fullmatch(p.name)]
    return sorted(dirs, key=_step, reverse=True)


def _step(checkpoint: Path) -> int:
    return int(checkpoint.name.removeprefix("step_"))


def _prune(run_dir: Path, step: int, keep: int) -> None:
    """Remove the checkpoints older than the newest ``keep`` intact ones up to ``step``.

    A broken checkpoint is not counted, so it never costs an intact one. Those after ``step``
    (left by a run resumed from an earlier checkpoint because they are broken) stay until the
    run overwrites them.
    """
    kept = 0
    for path in _step_dirs(run_dir):
        if _step(path) > step:
            continue
        if kept >= keep:
            shutil.rmtree(path, ignore_errors=True)
        elif _problem(path) is None:
            kept += 1


def verify_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint folder completely (config, weights, optimizer state): its config, or
    CheckpointError saying what is broken."""
    path = Path(path)
    config = read_config(path)
    _load_tensors(path / MODEL_FILE)
    if "optimizer" in config:
        _load_tensors(path / OPTIMIZER_FILE)
    return config


def _problem(checkpoint: Path) -> str | None:
    try:
        verify_checkpoint(checkpoint)
    except CheckpointError as e:
        return str(e)
    return None


def scan_checkpoints(run_dir: str | Path) -> tuple[list[Path], dict[Path, str]]:
    """The intact checkpoints of a run, highest step first, and what is wrong with each other
    one. Each is verified by reading all its files."""
    intact, broken = [], {}
    for path in _step_dirs(Path(run_dir)):
        problem = _problem(path)
        if problem is None:
            intact.append(path)
        else:
            broken[path] = problem
    return intact, broken


def _latest_name(run_dir: Path) -> str | None:
    """The checkpoint latest.json names; None when it is missing or of another shape."""
    try:
        name = json.loads((run_dir / LATEST_FILE).read_text())["checkpoint"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return name if isinstance(name, str) else None


@dataclass
class RunPlan:
    """What training into a folder does (see :func:`plan_run`); :meth:`apply` does it."""

    run_dir: Path
    resume_from: Path | None = None
    """The checkpoint to continue; None: a new run."""
    remove: list[Path] = field(default_factory=list)
    """The previous run's files, removed to start over."""
    note: str | None = None
    """What the user is told (a fallback, a fresh start asked to resume, a removal)."""

    def apply(self) -> Path | None:
        """Remove what is to be removed, log the note; returns ``resume_from``."""
        if self.note:
            logger.warning(self.note)
        for path in self.remove:
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
        return self.resume_from


def plan_run(run_dir: str | Path, resume: bool = False, overwrite: bool = False,
             run_files: tuple[str, ...] = ()) -> RunPlan:
    """Decide, changing nothing, what training into ``run_dir`` does, or refuse.

    The run's own files are its checkpoints, ``latest.json`` and the ``run_files`` globs (for
    the representations: metrics.jsonl, mask pictures, TensorBoard). Other files in the folder
    are never touched.

    - No run files there (a missing or empty folder, or other files only): a new run; with
      ``resume`` the note says that there was nothing to resume.
    - A run there, and neither flag: :class:`RunExistsError`, saying how to resume or start
      over.
    - ``resume``: continue latest.json's checkpoint when it is intact, else the highest-step
      intact one, and the note names what was skipped and why. No intact checkpoint:
      :class:`CheckpointError` (a run is never restarted from step 0 by ``resume``).
    - ``overwrite``: a new run; :meth:`RunPlan.apply` first removes all the previous run's
      files, so none of its checkpoints, metrics or pictures mix with the new run's (also
      those of steps the new run does not reach).

    Deciding apart from acting lets a tool refuse before it loads its data. The messages name
    the command-line flags, ``--resume`` and ``--overwrite``, that every training tool has.
    """
    if resume and overwrite:
        raise ValueError("pass either --resume (continue the run) or --overwrite (start over)")
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"{run_dir} is not a folder")
    patterns = (*CHECKPOINT_FILES, *run_files)
    found = sorted({p for pattern in patterns for p in run_dir.glob(pattern)})
    if not found:
        note = f"nothing to resume in {run_dir}: starting a new run" if resume else None
        return RunPlan(run_dir, note=note)
    if overwrite:
        return RunPlan(run_dir, remove=found, note=f"--overwrite: removing the previous run in "
                       f"{run_dir} ({len(found)} of its files and folders)")
    intact, broken = scan_checkpoints(run_dir)
    if not resume:
        state = f"at step {_step(intact[0])}" if intact else "with no intact checkpoint"
        how = "pass --resume to continue it, or --overwrite" if intact else "pass --overwrite"
        raise RunExistsError(f"{run_dir} already holds a run ({state}): {how} to start over "
                             "(removes its checkpoints, latest.json and logs; other files stay)")
    if not intact:
        why = "; ".join(f"{p.name}: {v}" for p, v in broken.items()) or "no step_* folder"
        raise CheckpointError(f"{run_dir} holds a run but no intact checkpoint to resume "
                              f"({why}); pass --overwrite to start over")
    latest = _latest_name(run_dir)
    chosen = next((p for p in intact if p.name == latest), intact[0])
    skipped = [f"{p.name} ({why})" for p, why in broken.items() if _step(p) > _step(chosen)]
    if latest is None:
        skipped.insert(0, f"{LATEST_FILE} (missing or unreadable)")
    elif not (run_dir / latest).is_dir():
        skipped.insert(0, f"{LATEST_FILE} (names {latest}, which does not exist)")
    note = None
    if skipped:
        note = (f"resuming {run_dir} from {chosen.name}, the newest intact checkpoint; "
                f"skipped {'; '.join(skipped)}")
    return RunPlan(run_dir, resume_from=chosen, note=note)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder, or a run folder (its latest checkpoint)."""
    path = Path(path)
    if (path / LATEST_FILE).exists():
        name = _latest_name(path)
        if name is None or not _STEP_DIR.fullmatch(name):
            raise CheckpointError(f"{path / LATEST_FILE} is corrupt: it must hold "
                                  '{"checkpoint": "step_<N>", ...}')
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
    version = config.get("format_version") if isinstance(config, dict) else None
    if version != FORMAT_VERSION or "model" not in config:
        raise CheckpointError(
            f"{path / CONFIG_FILE} is not a slot_repr checkpoint of format {FORMAT_VERSION} "
            f"(format_version={version!r})")
    return config


def _load_tensors(file: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(file))
    except (SafetensorError, OSError, FileNotFoundError) as e:
        raise CheckpointError(f"{file} is missing, truncated or not safetensors: {e}") from e


def check_derived_out(out: Path, source: Path) -> None:
    """Refuse ``out`` as the folder of a checkpoint made from ``source`` (by
    tools/set_inference.py or tools/train_mask_head.py, recorded as ``inference_from``) when
    it is the source's run or holds checkpoints made from anything else."""
    def made_from(checkpoint: Path) -> str | None:
        try:
            return read_config(checkpoint).get("inference_from")
        except CheckpointError:
            return None

    others = [p.name for p in Path(out).glob("step_*")
              if p.is_dir() and made_from(p) != str(source)]
    if Path(out).resolve() == source.parent.resolve() or others:
        raise ValueError(f"{out} is the source run or holds checkpoints not made from "
                         f"{source} ({others}): give a new folder")


def weight_files(checkpoint: str | Path) -> list[Path]:
    """The weights files a checkpoint's weights are read from: those it was made from
    (``weights_from``), first, and its own."""
    checkpoint = Path(checkpoint)
    base = read_config(checkpoint).get("weights_from")
    if base is None:
        return [checkpoint / MODEL_FILE]
    source = (checkpoint / base).resolve()
    if not (source / CONFIG_FILE).is_file():
        raise CheckpointError(f"{checkpoint} holds the weights it adds to {base} (from its "
                              f"folder: {source}), which is missing")
    return [*weight_files(source), checkpoint / MODEL_FILE]


def model_state(checkpoint: str | Path) -> dict[str, torch.Tensor]:
    """A checkpoint's weights, those it was made from included."""
    state: dict[str, torch.Tensor] = {}
    for file in weight_files(checkpoint):
        state.update(_load_tensors(file))
    return state


def load_model(path: str | Path) -> tuple[Encoder, dict[str, Any]]:
    """Rebuild a model from its config and load its weights strictly."""
    path = resolve_checkpoint(path)
    config = read_config(path)
    model = build(config_from_dict(config["model"], config["model_config"]))
    state = model_state(path)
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


def load_encoder(path: str | Path, device: str | torch.device = "cpu") -> Encoder:
    """A frozen model (eval mode, no gradients) with its ``config``; see :func:`load_model`."""
    model, _ = load_model(path)
    model.eval().requires_grad_(False)
    return model.to(device)
