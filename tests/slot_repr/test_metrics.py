import numpy as np
import pytest

from slot_repr.metrics import adjusted_rand_index, best_overlap, fg_ari, region_masks


def test_ari_hand_cases():
    a = np.array([0, 0, 1, 1, 2, 2])
    assert adjusted_rand_index(a, a) == 1.0
    assert adjusted_rand_index(a, np.array([5, 5, 3, 3, 9, 9])) == 1.0  # relabelled
    # Worked by hand: table [[1,1],[1,1]] -> index 0, a = b = 2, n = 4: expected 2*2/6,
    # max 2, so ARI = (0 - 2/3) / (2 - 2/3) = -0.5.
    assert adjusted_rand_index([0, 0, 1, 1], [0, 1, 0, 1]) == pytest.approx(-0.5)
    assert adjusted_rand_index([0, 0, 0], [1, 1, 1]) == 1.0


def test_ari_is_float64_exact_on_large_inputs():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 5, size=200_000)
    assert adjusted_rand_index(labels, labels) == 1.0
    assert abs(adjusted_rand_index(labels, rng.integers(0, 5, size=200_000))) < 0.01


def test_fg_ari_ignores_background_and_skips_single_object_frames():
    seg = np.zeros((2, 4, 4), dtype=int)
    seg[0, :2, :2], seg[0, 2:, 2:] = 1, 2  # two objects
    seg[1, :2, :2] = 1  # one object
    masks = np.zeros((2, 3, 4, 4))
    masks[:, 0] = 1.0  # everything to slot 0 ...
    masks[0, 1, :2, :2] = 2.0  # ... except object 1 -> slot 1
    masks[0, 2, 2:, 2:] = 2.0  # and object 2 -> slot 2
    scores = fg_ari(seg, masks)
    assert scores.shape == (1,) and scores.dtype == np.float64 and scores[0] == 1.0
    merged = masks.copy()
    merged[0, 2] = 0.0  # object 2 now falls into slot 0, object 1 in slot 1: still separated
    assert fg_ari(seg, merged)[0] == 1.0
    merged[0, 1] = 0.0  # both objects in slot 0: one cluster for two objects
    assert fg_ari(seg, merged)[0] == 0.0


def test_fg_ari_checks_shapes():
    with pytest.raises(ValueError, match="do not match"):
        fg_ari(np.zeros((2, 4, 4)), np.zeros((2, 3, 4, 5)))
    with pytest.raises(ValueError, match="do not match"):
        best_overlap(np.zeros((2, 4, 4)), np.zeros((2, 3, 4, 5)), [1])


def test_best_overlap_hand_cases():
    seg = np.zeros((2, 4, 4), dtype=int)
    seg[:, :2, :2] = 1  # object 1: 4 pixels, in both frames
    seg[0, 2:, :] = 2  # object 2: 8 pixels, frame 0 only
    masks = np.zeros((2, 2, 4, 4))
    masks[:, 0] = 1.0  # slot 0 everywhere ...
    masks[0, 1, :2, :] = 2.0  # ... frame 0: slot 1 on the top half (object 1 + 4 board)
    overlap = best_overlap(seg, masks, [1, 2])
    assert overlap.shape == (2, 2)
    # Frame 0: object 1 in slot 1 (4 of 8 pixels) -> 0.5; object 2 in slot 0 (8 of 8) -> 1.
    assert overlap[0].tolist() == [0.5, 1.0]
    # Frame 1: one slot holds all 16 pixels -> 4 / 16; object 2 is not in view.
    assert overlap[1, 0] == 0.25 and np.isnan(overlap[1, 1])


def test_region_masks_are_a_near_square_partition_of_the_frame():
    masks = region_masks(6, 4, 6)
    assert masks.shape == (6, 4, 6) and np.all(masks.sum(axis=0) == 1)
    assert masks.sum(axis=(1, 2)).tolist() == [4.0] * 6  # 2 rows x 3 columns of 2x2
    assert region_masks(6, 6, 4).argmax(axis=0)[:, 0].tolist() == [0, 0, 2, 2, 4, 4]
    assert region_masks(3, 4, 9).argmax(axis=0)[0].tolist() == [0] * 3 + [1] * 3 + [2] * 3
    with pytest.raises(ValueError, match="num_regions"):
        region_masks(0, 4, 4)
