"""Segmentation metrics, in float64 (ARI's sums of pair counts overflow float32 precision)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from slot_repr.modules import to_model_input


def adjusted_rand_index(true_ids: np.ndarray, pred_ids: np.ndarray) -> float:
    """ARI of two labelings of the same pixels (1-D integer arrays).

    1 for identical partitions (up to relabelling), about 0 for chance. When both are a single
    cluster the index is undefined; 1.0 is returned (they agree).
    """
    true_ids, pred_ids = np.asarray(true_ids).ravel(), np.asarray(pred_ids).ravel()
    if true_ids.shape != pred_ids.shape:
        raise ValueError(f"labelings differ in size: {true_ids.shape} vs {pred_ids.shape}")
    n = true_ids.size
    if n < 2:
        return 1.0
    _, t = np.unique(true_ids, return_inverse=True)
    _, p = np.unique(pred_ids, return_inverse=True)
    table = np.zeros((t.max() + 1, p.max() + 1), dtype=np.float64)
    np.add.at(table, (t, p), 1.0)

    def pairs(x: np.ndarray) -> float:
        return float((x * (x - 1) / 2).sum())

    index = pairs(table)
    a, b = pairs(table.sum(axis=1)), pairs(table.sum(axis=0))
    expected = a * b / (n * (n - 1) / 2)
    maximum = (a + b) / 2
    if maximum == expected:
        return 1.0
    return (index - expected) / (maximum - expected)


def _matching(true_segmentation, masks) -> tuple[np.ndarray, np.ndarray]:
    """The arrays, checked to be ``[B, H, W]`` ids and ``[B, K, H, W]`` masks of one size."""
    true_segmentation, masks = np.asarray(true_segmentation), np.asarray(masks)
    if masks.ndim != 4 or masks.shape[0] != true_segmentation.shape[0] \
            or masks.shape[2:] != true_segmentation.shape[1:]:
        raise ValueError(f"masks {masks.shape} do not match segmentation "
                         f"{true_segmentation.shape}: expected [B, K, H, W] and [B, H, W]")
    return true_segmentation, masks


def fg_ari(true_segmentation: np.ndarray, masks: np.ndarray, background: int = 0,
           min_objects: int = 2, object_ids: np.ndarray | None = None,
           scored_ids: np.ndarray | None = None) -> np.ndarray:
    """Foreground ARI per frame of predicted soft masks against GT instance ids.

    Args:
        true_segmentation: ``[B, H, W]`` integer ids; ``background`` pixels are left out.
        masks: ``[B, K, H, W]`` predicted masks (each pixel goes to its argmax slot).
        min_objects: frames with fewer distinct ``object_ids`` in view are skipped (on one
            object FG-ARI is trivially 0 or 1).
        object_ids: the ids that count as objects for ``min_objects`` (default: every
            non-background id).
        scored_ids: only these ids' pixels are scored (default: every non-background id),
            e.g. the blocks, rod and effector without the arm.

    Returns:
        ``[M]`` float64 FG-ARI of the M frames kept.
    """
    true_segmentation, masks = _matching(true_segmentation, masks)
    pred = masks.argmax(axis=1)
    scores = []
    for truth, guess in zip(true_segmentation, pred, strict=True):
        present = np.unique(truth)
        objects = present[present != background] if object_ids is None else \
            np.intersect1d(present, object_ids)
        if len(objects) < min_objects:
            continue
        fg = truth != background if scored_ids is None else np.isin(truth, scored_ids)
        scores.append(adjusted_rand_index(truth[fg], guess[fg]))
    return np.array(scores, dtype=np.float64)


def best_overlap(true_segmentation: np.ndarray, masks: np.ndarray, ids) -> np.ndarray:
    """Per frame and GT id, the IoU of the id's pixels with the slot that overlaps it best.

    Where FG-ARI can be high from splitting two large regions (arm and board), this says
    whether each object has a slot of its own. Masks go to their argmax slot.

    Returns:
        ``[B, len(ids)]`` float64, NaN where the id is not in view.
    """
    true_segmentation, masks = _matching(true_segmentation, masks)
    slots = masks.argmax(axis=1)[:, None] == np.arange(masks.shape[1])[None, :, None, None]
    out = np.full((len(masks), len(ids)), np.nan)
    for j, object_id in enumerate(ids):
        truth = (true_segmentation == object_id)[:, None]  # [B, 1, H, W]
        inter = (truth & slots).sum(axis=(2, 3))
        union = (truth | slots).sum(axis=(2, 3))
        present = truth.any(axis=(1, 2, 3))
        out[present, j] = (inter / np.maximum(union, 1)).max(axis=1)[present]
    return out


def region_masks(num_regions: int, height: int, width: int) -> np.ndarray:
    """The trivial partition to read a segmentation score beside: ``[K, H, W]`` one-hot
    masks of K fixed regions, a rows x columns grid as square as K allows (a prime K gives
    stripes along the longer side)."""
    if num_regions < 1:
        raise ValueError(f"num_regions must be >= 1, got {num_regions}")
    rows = max(d for d in range(1, int(num_regions ** 0.5) + 1) if num_regions % d == 0)
    cols = num_regions // rows
    if height > width:
        rows, cols = cols, rows
    row = np.minimum(np.arange(height) * rows // height, rows - 1)
    col = np.minimum(np.arange(width) * cols // width, cols - 1)
    region = row[:, None] * cols + col[None, :]
    return (region[None] == np.arange(num_regions)[:, None, None]).astype(np.float32)


@torch.no_grad()
def binding(model: nn.Module, frames: np.ndarray, segmentation: np.ndarray, ids,
            device: str | torch.device = "cpu", batch_size: int = 32,
            ari_ids=None) -> dict[str, np.ndarray]:
    """Which objects a Slot Attention model gives a slot of their own, over many frames.

    ``frames [N, H, W, 3]`` uint8 and ``segmentation [N, H, W]`` at the model's image size.
    Returns, per id ``[len(ids)]`` (NaN: never in view), the mean over the frames where the id
    is in view of :func:`best_overlap` of the model's masks (as its ``read`` gives them), of
    the last ``attention`` map (whole-frame inference only) and of ``fixed_regions``
    (:func:`region_masks`, as many as the frame has masks: K, or a tiled frame's segment
    count; the trivial partition to read the others beside), and ``recon_mse``, the
    reconstruction's squared error on the id's pixels (inputs in [-1, 1]; NaN where the
    reading draws none: inference fast). With ``ari_ids``
    also ``fg_ari`` and ``fixed_regions_fg_ari`` (0-d: means of :func:`fg_ari` over the
    frames with >= 2 of those ids in view, scoring only their pixels; NaN if none).
    """
    h, w = model.config.image_size
    scores: dict[str, list[np.ndarray]] = {"masks": [], "attention": [], "fixed_regions": []}
    aris: dict[str, list[np.ndarray]] = {"fg_ari": [], "fixed_regions_fg_ari": []}
    error_sum, pixels = np.zeros(len(ids)), np.zeros(len(ids))
    fixed: dict[tuple[int, int], np.ndarray] = {}  # (regions, masks) -> padded region masks
    for start in range(0, len(frames), batch_size):
        x = to_model_input(torch.from_numpy(frames[start:start + batch_size])).to(device)
        out = model.read(x)
        truth = segmentation[start:start + batch_size]
        masks = out["masks"].float().cpu().numpy()
        k = masks.shape[1]
        counts = out["count"].tolist() if "count" in out else [k] * len(x)
        for n in set(counts):
            if (n, k) not in fixed:
                fixed[n, k] = np.pad(region_masks(min(n, k), h, w),
                                     ((0, k - min(n, k)), (0, 0), (0, 0)))
        regions = np.stack([fixed[n, k] for n in counts])
        scores["masks"].append(best_overlap(truth, masks, ids))
        scores["fixed_regions"].append(best_overlap(truth, regions, ids))
        if "attn" in out:
            attention = out["attn"].reshape(len(x), -1, h, w)  # phi keeps the image size
            scores["attention"].append(best_overlap(truth, attention.float().cpu().numpy(),
                                                    ids))
        if ari_ids is not None:
            for key, guess in (("fg_ari", masks), ("fixed_regions_fg_ari", regions)):
                aris[key].append(fg_ari(truth, guess, object_ids=ari_ids, scored_ids=ari_ids))
        if "recon" not in out:  # a reading without the decoder draws nothing
            continue
        error = (out["recon"].float() - x).pow(2).mean(dim=1).cpu().numpy()  # [B, H, W]
        for j, object_id in enumerate(ids):
            error_sum[j] += error[truth == object_id].sum()
            pixels[j] += (truth == object_id).sum()
    result = {}
    for source, parts in scores.items():
        if not parts:
            continue
        iou = np.concatenate(parts)
        seen = (~np.isnan(iou)).sum(axis=0)
        result[source] = np.where(seen > 0, np.nansum(iou, axis=0) / np.maximum(seen, 1), np.nan)
    result["recon_mse"] = np.where(pixels > 0, error_sum / np.maximum(pixels, 1), np.nan)
    if ari_ids is not None:
        for key, parts in aris.items():
            ari = np.concatenate(parts)
            result[key] = np.array(ari.mean() if len(ari) else np.nan)
    return result
