"""The GT segmentation id layout, without the simulator: which id is which object.

Id 0 is the background (board, floor), ids 1..n the blocks in the env's block order, then the
rod, the effector and the arm. The env builds its id maps from :func:`segmentation_names`, the
collector stores those names in a dataset's metadata, and
:attr:`push_env.data.DemoDataset.segmentation_ids` reads them back (or, for a dataset
collected before they were stored, derives them from its block names through this function).
"""

from __future__ import annotations

from collections.abc import Sequence

BACKGROUND = "background"
NON_BLOCKS = ("rod", "effector", "arm")
"""The objects after the blocks, in id order."""


def segmentation_names(block_names: Sequence[str]) -> tuple[str, ...]:
    """Object names indexed by segmentation id."""
    return (BACKGROUND, *block_names, *NON_BLOCKS)


def segmentation_ids(names: Sequence[str]) -> dict[str, int]:
    """``{name: id}`` of a names-by-id tuple (as :func:`segmentation_names` gives)."""
    if len(set(names)) != len(names):
        raise ValueError(f"segmentation names must be unique, got {list(names)}")
    return {name: i for i, name in enumerate(names)}
