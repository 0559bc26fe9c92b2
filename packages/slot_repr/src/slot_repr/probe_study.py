"""The localization study on one dataset: its probe frames, each representation's inputs, and
one probe fitted and scored.

Representations (see :data:`REPRESENTATIONS`): ``moco`` / ``ae`` / ``slot``, the paper's MLP
probe on the MoCo embedding, the autoencoder's pooled features and the slot masks' centres of
mass; ``slot-matched``, the slot-order-invariant reader over per-slot mask moments, colour and
vector; ``pixels``, a small CNN trained end to end on the frames; ``gt-seg``, the MLP probe on
GT-segmentation centres of mass (the upper bound); ``gt-matched``, the slot-matched reader on
the GT masks of every foreground object in a random order per frame (moments and colour only).

The dataset is read through the interface of ``push_env.data`` (a ``DatasetSplit`` of
``DemoDataset`` views), without importing push_env.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from slot_repr.checkpoint import load_encoder
from slot_repr.encoding import resize_frames
from slot_repr.localization import (
    ProbeConfig,
    ProbeKind,
    centres_of_mass,
    fit_probe,
    id_masks,
    mask_features,
    pck,
)
from slot_repr.probe_inputs import probe_inputs

REPRESENTATIONS = ("moco", "ae", "slot", "slot-matched", "pixels", "gt-seg", "gt-matched")
ENCODER_OF = {"moco": "moco", "ae": "ae", "slot": "slot", "slot-matched": "slot"}
"""The encoder each learned representation reads; the others need only the dataset."""
INPUT_KEY = {"moco": "embedding", "ae": "pooled", "slot": "centres", "slot-matched": "slot_set"}
"""Which of the encoder's probe inputs (:mod:`slot_repr.probe_inputs`) each one reads."""
NEEDS_SEGMENTATION = ("gt-seg", "gt-matched")


@dataclass
class ProbeData:
    """The frames of one dataset the probes read, their targets and their split."""

    names: tuple[str, ...]
    """The objects located: the effector, then every block."""
    frames: np.ndarray
    targets: np.ndarray
    """``[N, J, 2]``: robot-frame xy of :attr:`names`, in metres."""
    segmentation: np.ndarray | None
    segmentation_ids: dict[str, int]
    """``{object name: id}`` of the segmentation maps (the dataset's layout)."""
    parts: dict[str, np.ndarray]
    """train / val / test: frame indices into the arrays above."""
    split: dict[str, Any]
    """The dataset split's own record (which episodes each part holds)."""


def probe_data(split, frame_stride: int, background: str = "background") -> ProbeData:
    """Every ``frame_stride``-th frame of each episode of a ``push_env`` ``DatasetSplit``
    (neighbouring frames are near copies), its parts in train, val, test order."""
    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    frames, targets, segmentation, parts, start = [], [], [], {}, 0
    for name, part in split.parts().items():
        gt = part.ground_truth()
        keep = np.flatnonzero(gt["step"] % frame_stride == 0)
        frames.append(part.frames()[keep])
        targets.append(np.concatenate([gt["effector_translation"][:, None],
                                       gt["block_translations"]], axis=1)[keep])
        if part.has_segmentation:
            segmentation.append(part.segmentations()[keep])
        parts[name] = np.arange(start, start + len(keep))
        start += len(keep)
    ds = split.train
    ids = ds.segmentation_ids
    if background not in ids:
        raise ValueError(f"the segmentation layout {ids} has no {background!r}")
    return ProbeData(("effector", *ds.block_names), np.concatenate(frames),
                     np.concatenate(targets),
                     np.concatenate(segmentation) if ds.has_segmentation else None,
                     {"background": ids[background],
                      **{k: v for k, v in ids.items() if k != background}},
                     parts, split.record())


def representation_inputs(name: str, data: ProbeData, encoder_path: str | None,
                          encoded: dict[str, dict[str, np.ndarray]],
                          pixel_size: tuple[int, int] = (48, 96), device: str = "auto"
                          ) -> tuple[ProbeKind, np.ndarray]:
    """(probe kind, inputs) of one representation for every frame of ``data``.

    ``encoded`` keeps each encoder's outputs by checkpoint (slot and slot-matched read the
    same pass).
    """
    if name == "pixels":
        return "pixels", resize_frames(data.frames, pixel_size)
    if name in NEEDS_SEGMENTATION and data.segmentation is None:
        raise ValueError(f"{name} needs GT segmentation: collect with --segmentation")
    if name == "gt-seg":
        ids = [data.segmentation_ids[n] for n in data.names]
        return "mlp", centres_of_mass(torch.from_numpy(id_masks(data.segmentation, ids))).numpy()
    if name == "gt-matched":
        return "slots", shuffled_gt_slots(data)
    if name not in INPUT_KEY:
        raise ValueError(f"unknown representation {name!r}; choose from {list(REPRESENTATIONS)}")
    if encoder_path is None:
        raise ValueError(f"{name} needs an encoder checkpoint")
    if encoder_path not in encoded:
        encoded[encoder_path] = probe_inputs(load_encoder(encoder_path), data.frames,
                                             device=device)
    return ("slots" if name == "slot-matched" else "mlp"), encoded[encoder_path][INPUT_KEY[name]]


def shuffled_gt_slots(data: ProbeData, seed: int = 0, chunk: int = 512) -> np.ndarray:
    """``[N, S, 9]`` mask features of every foreground GT object (all but the background),
    in a random order per frame."""
    ids = list(data.segmentation_ids.values())[1:]  # the background comes first
    rng = np.random.default_rng(seed)
    order = np.argsort(rng.random((len(data.frames), len(ids))), axis=1)
    parts = []
    for i in range(0, len(data.frames), chunk):
        masks = torch.from_numpy(id_masks(data.segmentation[i:i + chunk], ids))
        image = torch.from_numpy(data.frames[i:i + chunk]).permute(0, 3, 1, 2) / 127.5 - 1
        parts.append(mask_features(masks, image).numpy())
    return np.take_along_axis(np.concatenate(parts), order[..., None], axis=1)


def probe_one(kind: ProbeKind, inputs: np.ndarray, data: ProbeData, config: ProbeConfig,
              threshold: float) -> dict[str, Any]:
    """Fit a probe on the train part (best val weights kept), score it on the test part:
    PCK within ``threshold`` metres (mean and per object), mean error in cm per object."""
    tr, va, te = (data.parts[k] for k in ("train", "val", "test"))
    t0 = time.perf_counter()
    probe, history = fit_probe(kind, inputs[tr], data.targets[tr], inputs[va],
                               data.targets[va], config)
    pred = probe.predict(inputs[te])
    scores = pck(pred, data.targets[te], threshold)
    error_cm = 100 * np.linalg.norm(pred - data.targets[te], axis=-1).mean(axis=0)
    return {"pck": {"mean": float(scores.mean()),
                    **{n: float(s) for n, s in zip(data.names, scores, strict=True)}},
            "error_cm": {n: float(e) for n, e in zip(data.names, error_cm, strict=True)},
            "best_val_loss": min(h["val_loss"] for h in history),
            "frames": {k: int(len(v)) for k, v in data.parts.items()},
            "seconds": round(time.perf_counter() - t0, 1)}
