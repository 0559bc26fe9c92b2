"""Glue between push_env and ibc_policy: what each representation reads, from a dataset when
training and from an env when evaluating, built the same way on both sides.

| representation | the policy reads |
|---|---|
| ``state`` | the GT state vector (``push_env.observations.state_vector``) |
| ``rgb`` | the camera frame |
| ``rgb+gtseg`` | the frame and the GT instance ids, one-hot (the paper's upper bound) |
"""

from __future__ import annotations

import functools
from typing import Literal

import gymnasium as gym
import numpy as np

from ibc_policy import (
    ImageInput,
    ObservationActionPolicy,
    PolicyConfig,
    PolicyData,
    RandomPolicy,
    SamplerConfig,
    evaluate,
    load_run_policy,
    make_vector_env,
)
from push_env.data import DemoDataset
from push_env.observations import (
    SEGMENTATION_KEY,
    STATE_KEY,
    GroundTruthObservation,
    demo_observations,
    state_dim,
)

Representation = Literal["state", "rgb", "rgb+gtseg"]
REPRESENTATIONS: tuple[str, ...] = ("state", "rgb", "rgb+gtseg")


def policy_inputs(representation: Representation, ds: DemoDataset) -> dict[str, object]:
    """The PolicyConfig fields that say what a representation reads from ``ds``'s env."""
    n = len(ds.block_names)
    common = {"num_targets": n, "image_size": tuple(ds.image_size)}
    if representation == "state":
        return {**common, "images": (), "image_size": None, "state_key": STATE_KEY,
                "state_dim": state_dim(n)}
    images = [ImageInput("rgb", 3, "hwc")]
    if representation == "rgb+gtseg":
        if not ds.has_segmentation:
            raise ValueError(f"{ds.path} has no GT segmentation; rgb+gtseg needs a dataset "
                             f"collected with --segmentation")
        images.append(ImageInput(SEGMENTATION_KEY, len(ds.segmentation_ids), "ids"))
    elif representation != "rgb":
        raise ValueError(f"representation must be one of {list(REPRESENTATIONS)}, got "
                         f"{representation!r}")
    return {**common, "images": tuple(images)}


def policy_data(ds: DemoDataset, config: PolicyConfig) -> PolicyData:
    """The steps of ``ds`` as the policy reads them (the keys of ``config``)."""
    keys = [k for k in config.keys if k != "target"] + ["target"]
    arrays = demo_observations(ds, keys)
    return PolicyData({k: arrays[k] for k in keys}, arrays["action"], arrays["episode"])


def make_env(env_id: str, image_size: tuple[int, int] | None, keys: tuple[str, ...],
             oracle: bool = False) -> gym.Env:
    """The env a policy reading ``keys`` is evaluated in (the oracle's too)."""
    import push_env  # noqa: F401  (registers the envs in a worker process)

    segmentation = SEGMENTATION_KEY in keys
    kwargs = {"image_size": tuple(image_size)} if image_size else {}
    env = gym.make(env_id, segmentation=segmentation, **kwargs)
    if STATE_KEY in keys or segmentation or oracle:
        env = GroundTruthObservation(env, state=STATE_KEY in keys, segmentation=segmentation,
                                     oracle=oracle)
    return env


def env_factory(env_id: str, image_size: tuple[int, int] | None, keys: tuple[str, ...],
                oracle: bool = False):
    """A picklable ``make_env`` for worker processes."""
    return functools.partial(make_env, env_id, image_size, tuple(keys), oracle)


def check_disjoint(seeds: list[int], ds_seeds: np.ndarray | None) -> None:
    """Refuse evaluation seeds that are training episodes (the rule makes it impossible; the
    check catches a dataset collected some other way)."""
    if ds_seeds is None:
        return
    shared = sorted(set(int(s) for s in seeds) & set(int(s) for s in ds_seeds))
    if shared:
        raise ValueError(f"{len(shared)} evaluation seeds are training episodes, e.g. "
                         f"{shared[:3]}")


ORACLE, RANDOM = "oracle", "random"
STATE_ONLY_IMAGE_SIZE = (64, 128)
"""The camera size for policies that read no image (the frames go to videos only)."""


def load_predictor(spec: str, device: str = "cpu", sampler: SamplerConfig | None = None):
    """``oracle``, ``random`` or a policy (run folder or saved policy folder), and the
    observation keys and image size its env must give."""
    if spec == ORACLE:
        return ObservationActionPolicy(), (), STATE_ONLY_IMAGE_SIZE, True
    if spec == RANDOM:
        return RandomPolicy(gym.spaces.Box(-0.1, 0.1, (2,), np.float32)), (), \
            STATE_ONLY_IMAGE_SIZE, False
    policy = load_run_policy(spec, device=device, sampler=sampler)
    size = policy.config.image_size or STATE_ONLY_IMAGE_SIZE
    return policy, policy.config.keys, size, False


class Evaluator:
    """Rollouts of one env kind in worker processes, kept open across evaluations."""

    def __init__(self, env_id: str, image_size, keys: tuple[str, ...], oracle: bool,
                 workers: int):
        self.envs = make_vector_env([env_factory(env_id, image_size, keys, oracle)] * workers)

    def __call__(self, predictor, seeds: list[int], record: int = 0, on_episode=None):
        return evaluate(predictor, self.envs, seeds, record=record, on_episode=on_episode)

    def close(self) -> None:
        self.envs.close()
