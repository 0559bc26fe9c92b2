"""The paper's numbers for the tables that no package holds (Heravi et al., ICRA 2023, as
gathered in ANCHORS.md). Tables I-III are slot_repr.localization_results.PAPER."""

from __future__ import annotations

# Table IV: IBC success % (mean, std over 4 training seeds, 200 configurations), 8 blocks.
POLICY: dict[str, dict[int, tuple[float, float]]] = {
    "rgb": {1000: (36.9, 5.8), 2000: (78.9, 8.4), 3000: (88.8, 3.2), 10000: (95.1, 2.8)},
    "rgb+gtseg": {1000: (78.5, 5.0), 2000: (93.5, 1.3), 3000: (94.8, 1.3), 10000: (95.4, 0.8)},
    "ae": {1000: (46.0, 3.2), 2000: (61.3, 9.8), 3000: (83.5, 3.8), 10000: (85.8, 6.1)},
    "rgb+ae": {1000: (49.0, 13.1), 2000: (76.9, 5.3), 3000: (66.5, 32.3), 10000: (92.6, 1.9)},
    "slot": {1000: (57.1, 1.5), 2000: (86.0, 1.2), 3000: (92.4, 1.9), 10000: (95.0, 1.7)},
    "rgb+slot": {1000: (53.3, 9.9), 2000: (87.8, 4.6), 3000: (92.6, 2.6), 10000: (95.0, 1.3)},
}
POLICY_NOTES = "MoCo features as IBC input did not converge (paper)."

# Table V: action-prediction MSE by fraction of the training set (real robot, 880/200 split;
# the paper gives no unit).
ACTION: dict[str, dict[float, float]] = {
    "rgb": {0.0625: 2.35, 0.125: 2.01, 0.25: 1.78, 0.5: 1.57, 1.0: 1.41},
    "slot": {0.0625: 2.07, 0.125: 1.93, 0.25: 1.67, 0.5: 1.55, 1.0: 1.46},
    "rgb+slot": {0.0625: 2.03, 0.125: 1.87, 0.25: 1.64, 0.5: 1.54, 1.0: 1.41},
}
ABLATION = ("The paper's ablation (1000 episodes) gives no numbers: its success rises up to "
            "K=16 and drops sharply at K=20.")

NAMES = {"rgb": "RGB", "rgb+gtseg": "RGB + GT segmentation (oracle)", "ae": "Autoencoder",
         "rgb+ae": "RGB + Autoencoder", "slot": "Slot Attention",
         "rgb+slot": "RGB + Slot Attention", "moco": "MoCo", "slot-matched": "slot-matched",
         "pixels": "raw pixels (CNN)", "gt-seg": "GT-segmentation centres",
         "gt-matched": "slot-matched on shuffled GT masks",
         "state": "GT state + the goal block's entries"}
