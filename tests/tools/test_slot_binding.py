"""tools/slot_binding.py: best-slot IoU per object, on hand-made masks and end to end."""

import json

import numpy as np
import pytest
import torch
from torch import nn

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from slot_repr import SlotAttentionConfig, save_checkpoint
from slot_repr.autoencoder import AutoencoderConfig, ConvAutoencoder
from slot_repr.metrics import best_overlap, binding, fg_ari, region_masks


class _OracleSlots(nn.Module):
    """Masks = the GT ids one-hot (perfect binding); attention = everything in slot 0."""

    def __init__(self, segmentation: np.ndarray, num_ids: int):
        super().__init__()
        self.config = SlotAttentionConfig(image_size=segmentation.shape[1:])
        self.one_hot = torch.from_numpy(segmentation).long()
        self.num_ids = num_ids
        self.calls = 0

    def forward(self, x):
        ids = self.one_hot[self.calls:self.calls + len(x)]
        self.calls += len(x)
        masks = nn.functional.one_hot(ids, self.num_ids).permute(0, 3, 1, 2).float()
        attn = torch.zeros_like(masks)
        attn[:, 0] = 1.0
        recon = x.clone()
        recon[:, :, 0, 0] += 1.0  # off by 1 on the first pixel (id 1) only
        return {"masks": masks, "attn": attn.flatten(2), "recon": recon}

    def read(self, x):
        return self(x)


class _OneSlot(nn.Module):
    """A Slot Attention stand-in whose first slot holds every pixel; it redraws its input."""

    def __init__(self, image_size):
        super().__init__()
        self.config = SlotAttentionConfig(image_size=image_size, num_slots=3)

    def forward(self, x):
        masks = torch.zeros(len(x), 3, *x.shape[2:])
        masks[:, 0] = 1.0
        return {"masks": masks, "attn": masks.flatten(2), "recon": x.clone()}

    def read(self, x):
        return self(x)

    def masks(self, x):
        return self(x)["masks"]

    def loss(self, x, generator=None):
        raise NotImplementedError

    features = probe_inputs = loss


def test_perfect_masks_score_one_and_a_single_slot_scores_the_area():
    seg = np.zeros((3, 4, 4), dtype=np.int64)
    seg[:, :2, :2] = 1  # object 1: a quarter of every frame
    seg[0, 3, 3] = 2  # object 2: one pixel, frame 0 only
    frames = np.zeros((3, 4, 4, 3), np.uint8)
    scores = binding(_OracleSlots(seg, 3), frames, seg, [0, 1, 2], batch_size=2)
    np.testing.assert_allclose(scores["masks"], [1.0, 1.0, 1.0])
    # One slot holds every pixel: IoU = the object's share of the frame.
    np.testing.assert_allclose(scores["attention"], [(11 + 12 + 12) / 48, 0.25, 1 / 16])
    np.testing.assert_allclose(scores["recon_mse"], [0.0, 3 / 12, 0.0])  # 1 of 4 id-1 pixels
    assert np.isnan(binding(_OracleSlots(seg, 4), frames, seg, [3])["masks"][0])
    # 3 fixed regions of a 4x4 frame are column stripes of widths 2, 1, 1 (region_masks):
    # object 1 (rows 0-1, columns 0-1) is half of the first stripe.
    np.testing.assert_allclose(scores["fixed_regions"][1], 0.5)
    assert "fg_ari" not in scores


def test_fg_ari_is_scored_on_the_chosen_ids_beside_fixed_regions():
    seg = np.zeros((2, 4, 4), dtype=np.int64)
    seg[:, :, :2] = 1  # two objects side by side: the left half and one pixel on the right
    seg[:, 0, 3] = 2
    seg[:, 3, 3] = 3  # a third id left out of the score (the arm, say)
    frames = np.zeros((2, 4, 4, 3), np.uint8)
    scores = binding(_OracleSlots(seg, 4), frames, seg, [1, 2, 3], ari_ids=[1, 2])
    assert float(scores["fg_ari"]) == 1.0  # perfect masks
    # 4 fixed regions = 2x2 quadrants: object 1 (left half) is split in two; the pixel of id
    # 2 shares the top-right quadrant with nothing else that is scored.
    regions = np.broadcast_to(region_masks(4, 4, 4), (2, 4, 4, 4))
    expected = fg_ari(seg, regions, object_ids=[1, 2], scored_ids=[1, 2]).mean()
    assert float(scores["fixed_regions_fg_ari"]) == pytest.approx(expected)
    assert expected < 0.5
    # Scoring only ids 1 and 2 ignores id 3, which the perfect masks also get right, but a
    # partition that merges 3 into 2's slot scores 1.0 only when 3 is left out.
    merged = seg.copy()
    merged[merged == 3] = 2
    masks = np.eye(4)[merged].transpose(0, 3, 1, 2)
    assert fg_ari(seg, masks, scored_ids=[1, 2]).mean() == 1.0
    assert fg_ari(seg, masks).mean() < 1.0


def test_reports_every_object_of_the_datasets_layout_on_its_held_out_split(load_tool,
                                                                          tmp_path,
                                                                          monkeypatch):
    tool = load_tool("slot_binding")
    data = tmp_path / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=3, image_size=(32, 48), out=data,
                          segmentation=True))
    monkeypatch.setattr(tool, "load_encoder", lambda run, device: _OneSlot((32, 48)))
    out = tmp_path / "binding.json"
    report = tool.main(tool.Args(data=data, run=(tmp_path / "slot",), heldout=0.34, out=out))
    ds = open_demos(data)
    assert report["objects"] == ["background", "blue_cube", "rod", "effector", "arm"]
    assert report["split"] == ds.split(test_fraction=0.34).record()
    # One slot holds every pixel, so each object's best-slot IoU is its share of the frame,
    # averaged over the held-out frames (the last episode) where it is in view.
    seg = ds.subset([2]).segmentations()
    assert report["frames"] == len(seg)
    scores = report["runs"][str(tmp_path / "slot")]
    for object_id, name in enumerate(report["objects"]):
        share = (seg == object_id).mean(axis=(1, 2))
        seen = share > 0
        if not seen.any():
            assert scores["masks"][name] is None and scores["recon_mse"][name] is None
            continue
        assert scores["masks"][name] == pytest.approx(share[seen].mean())
        assert scores["attention"][name] == pytest.approx(share[seen].mean())
        assert scores["recon_mse"][name] == 0.0  # the input redrawn exactly
    assert scores["masks"]["background"] > 0.5 and scores["masks"]["effector"] > 0
    regions = np.broadcast_to(region_masks(3, 32, 48), (len(seg), 3, 32, 48))
    fixed = best_overlap(seg, regions, range(len(report["objects"])))
    for object_id, name in enumerate(report["objects"]):
        seen = ~np.isnan(fixed[:, object_id])
        if seen.any():
            assert scores["fixed_regions"][name] == pytest.approx(fixed[seen, object_id].mean())
    assert report["fg_ari_over"] == ["blue_cube", "rod", "effector"]
    assert scores["fg_ari"]["masks"] == pytest.approx(0.0)  # one slot: no grouping at all
    assert scores["fg_ari"]["fixed_regions"] is not None
    assert "FG-ARI over blue_cube, rod, effector" in tool.format_table(report)
    assert json.loads(out.read_text()) == report
    monkeypatch.undo()
    tiny = {"image_size": (16, 32), "channels": 8}
    save_checkpoint(tmp_path / "ae", ConvAutoencoder(AutoencoderConfig(
        **tiny, decoder_channels=8, decoder_grid=(4, 8))), step=0)
    with pytest.raises(ValueError, match="has no slot masks"):
        tool.main(tool.Args(data=data, run=(tmp_path / "ae",), heldout=0.34))
    with pytest.raises(ValueError, match="at least one Slot Attention run"):
        tool.main(tool.Args(data=data, run=()))
