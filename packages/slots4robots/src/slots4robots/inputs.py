"""Glue between push_env and ibc_policy: what each representation reads, from a dataset when
training and from an env when evaluating, built the same way on both sides.

| representation | the policy reads |
|---|---|
| ``state`` | the GT state vector (``push_env.observations.state_vector``) |
| ``rgb`` | the camera frame |
| ``rgb+gtseg`` | the frame and the GT instance ids, one-hot (the paper's upper bound) |
| ``slot`` / ``ae`` / ``moco`` | phi(I) of a frozen Slot Attention / autoencoder / MoCo encoder |
| ``rgb+slot`` / ``rgb+ae`` | ``[rgb / 255, phi(I)]`` (one key, the frame area-resized) |
| ``slot-tokens`` | a Slot Attention model's segments, one token each (``READINGS``) |

Frozen features are ``slot_repr.wrappers.FrozenFeatures`` in float16 at ``feature_size``
(default 24x48): a dataset's are encoded once into a ``slot_repr.feature_cache`` entry, an
env's by the same FrozenFeatures around the vector env, so a frame gives the same values in
both. The ``encoding`` record (encoder path and sha256, settings) is saved with the policy.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from ibc_policy import (
    ImageInput,
    ObservationActionPolicy,
    PolicyConfig,
    PolicyData,
    RandomPolicy,
    SamplerConfig,
    TokenInput,
    evaluate,
    load_run_policy,
    make_vector_env,
)
from ibc_policy.ensemble import PolicyEnsemble
from ibc_policy.files import read_json_object
from push_env.data import DemoDataset, open_demos
from push_env.observations import (
    BLOCK_WIDTH,
    BLOCKS_OFFSET,
    SEGMENTATION_KEY,
    STATE_KEY,
    demo_observations,
    state_dim,
)
from push_env.scene import Camera
from push_env.shapes import BLOCK_HEIGHT
from slot_repr import load_encoder, with_reading
from slot_repr.feature_cache import CachedFeatures, cached_features, encoder_digest
from slot_repr.wrappers import OUTPUTS, FeatureSize, FrozenFeatures
from slot_repr.wrappers.vector import FeatureWrapper
from slots4robots.envs import ENV_FILE, STATE_ONLY_IMAGE_SIZE, beside_policy, env_factory
from slots4robots.frames import dataset_frames

Representation = Literal["state", "rgb", "rgb+gtseg", "slot", "rgb+slot", "ae", "rgb+ae",
                         "moco", "slot-tokens"]
ENCODED: dict[str, tuple[str, bool]] = {
    "slot": ("slot_features", False), "rgb+slot": ("slot_features", True),
    "ae": ("ae_features", False), "rgb+ae": ("ae_features", True),
    "moco": ("moco_features", False), "slot-tokens": ("slot_tokens", False)}
"""Frozen-encoder representations: the encoder output they read and ``concat_rgb``."""
READINGS: dict[str, dict[str, Any]] = {
    "slot-tokens": {"inference": "fast", "posterior_sigma": 0.4, "read_bf16": True,
                    "tile_segments": 32}}
"""How a representation's Slot Attention model reads whole frames, in place of the reading
its checkpoint was saved with: slot-tokens reads every tile's attention maps in one bfloat16
pass (no decoder: 4x faster than tiled at the same binding on BlockPush8, results/slot-cpu)
and keeps the 32 largest segments (a frame of 8 blocks has about 15 that are not tiny)."""
REPRESENTATIONS: tuple[str, ...] = ("state", "rgb", "rgb+gtseg", *ENCODED)
TokenFrame = Literal["image", "board", "effector"]
TOKEN_FRAMES: dict[str, str] = {
    "image": "the segment's centroid (y, x) in [0, 1] of the frame",
    "board": "the board point (x, y) in metres the camera sees there, at a block's mid-height "
             "(the fixed camera's calibration; the effector's frame)",
    "effector": "that board point less the effector's (x, y): where the segment is from the "
                "effector"}
"""Where a token's position is read (``TokenInput.board_from_image``, ``egocentric``)."""
ENCODING_FILE = "encoding.json"


def encoding_record(representation: str, encoder: Path | None, ds: DemoDataset,
                    feature_size: FeatureSize, reading: dict[str, Any] | None = None
                    ) -> dict[str, Any] | None:
    """What rebuilds a representation's frozen encoding (None for the others); ``reading``
    overrides settings of the representation's whole-frame reading (``READINGS``)."""
    if representation not in ENCODED:
        if encoder is not None:
            raise ValueError(f"--representation {representation} reads no encoder; drop "
                             f"--encoder {encoder}")
        return None
    if encoder is None:
        raise ValueError(f"--representation {representation} reads a frozen encoder's "
                         f"features: pass --encoder PATH (a slot_repr run or checkpoint)")
    output, concat = ENCODED[representation]
    size = list(feature_size) if isinstance(feature_size, tuple | list) else feature_size
    if OUTPUTS[output].tokens:
        size = None  # tokens are rows, never resized
    record = {"representation": representation, "encoder": str(encoder),
              "encoder_sha256": encoder_digest(encoder), "output": output,
              "concat_rgb": concat, "frame_size": list(ds.image_size), "feature_size": size}
    if reading and representation not in READINGS:
        raise ValueError(f"--representation {representation} reads no segments; drop the "
                         f"reading settings {sorted(reading)}")
    if representation in READINGS:
        record["reading"] = {**READINGS[representation], **(reading or {})}
    return record


def frozen_features(encoding: dict[str, Any], device: str = "auto") -> FrozenFeatures:
    """The float16 FrozenFeatures an ``encoding`` record names, its encoder unchanged."""
    path = Path(encoding["encoder"])
    if not path.exists():
        raise FileNotFoundError(f"the policy's encoder {path} does not exist (the policy "
                                f"reads {encoding['output']}); put it back at that path")
    if encoder_digest(path) != encoding["encoder_sha256"]:
        raise ValueError(f"the encoder {path} changed since the policy was trained (sha256 "
                         f"differs): its features would not be the ones it learned from")
    size = encoding["feature_size"]
    try:
        encoder = load_encoder(path)
        if encoding.get("reading"):
            encoder = with_reading(encoder, encoding["reading"])
        return FrozenFeatures(encoding["output"], encoder, encoding["frame_size"],
                              tuple(size) if isinstance(size, list) else size,
                              encoding["concat_rgb"], device, dtype=np.float16)
    except (TypeError, ValueError) as e:
        raise ValueError(f"--representation {encoding['representation']} cannot read the "
                         f"encoder {path}: {e}") from e


def token_input(features: FrozenFeatures, image_size: tuple[int, int],
                frame: TokenFrame = "image") -> TokenInput:
    """The token input of ``features`` read in ``frame`` (``TOKEN_FRAMES``) of an env whose
    frames are ``image_size``."""
    count, width = features.space.shape
    if frame not in TOKEN_FRAMES:
        raise ValueError(f"token frame must be one of {list(TOKEN_FRAMES)}, got {frame!r}")
    if frame == "image":
        return TokenInput(features.key, count, width)
    homography = Camera.for_size(tuple(image_size)).board_from_image(BLOCK_HEIGHT / 2)
    return TokenInput(features.key, count, width, tuple(homography.ravel()),
                      egocentric=frame == "effector")


def policy_inputs(representation: Representation, ds: DemoDataset,
                  features: FrozenFeatures | None = None,
                  token_frame: TokenFrame = "image") -> dict[str, object]:
    """The PolicyConfig fields that say what a representation reads from ``ds``'s env
    (``token_frame``: where a token representation's positions are, ``TOKEN_FRAMES``)."""
    n = len(ds.block_names)
    common = {"num_targets": n, "image_size": tuple(ds.image_size)}
    if representation == "state":
        return {**common, "images": (), "image_size": None, "state_key": STATE_KEY,
                "state_dim": state_dim(n), "goal_slice": (BLOCKS_OFFSET, BLOCK_WIDTH)}
    if representation in ENCODED and features.output.tokens:
        return {**common, "images": (), "image_size": None,
                "tokens": token_input(features, ds.image_size, token_frame)}
    if representation in ENCODED:
        c, h, w = features.space.shape
        return {**common, "images": (ImageInput(features.key, c, "chw"),), "image_size": (h, w)}
    images = [ImageInput("rgb", 3, "hwc")]
    if representation == "rgb+gtseg":
        if not ds.has_segmentation:
            raise ValueError(f"{ds.path} has no GT segmentation; rgb+gtseg needs a dataset "
                             f"collected with --segmentation")
        ids = ds.segmentation_ids
        blocks = [ids[name] for name in ds.block_names]
        if blocks != list(range(blocks[0], blocks[0] + n)):
            raise ValueError(f"{ds.path}: the blocks' segmentation ids {blocks} are not "
                             f"consecutive in block order")
        # the target-th block's mask: after the frame's channels, at its id's one-hot channel
        common["goal_channel"] = sum(i.channels for i in images) + blocks[0]
        images.append(ImageInput(SEGMENTATION_KEY, len(ids), "ids"))
    elif representation != "rgb":
        raise ValueError(f"representation must be one of {list(REPRESENTATIONS)}, got "
                         f"{representation!r}")
    return {**common, "images": tuple(images)}


def policy_data(ds: DemoDataset, config: PolicyConfig, features: FrozenFeatures | None = None,
                encoding: dict | None = None, cache: Path | None = None, progress=None,
                workers: int = 1) -> tuple[PolicyData, str | None]:
    """The steps of ``ds`` as the policy reads them (the keys of ``config``), and the feature
    cache key. Frames and GT ids stay on disk (``slots4robots.frames``), read a batch at a
    time. Features are cached for the whole dataset (in ``cache``, default
    ``<dataset>/feature_cache``) when ``ds`` is a prefix of it, so every prefix shares them."""
    own = features.key if features is not None else None
    keys = [k for k in config.keys if k not in ("target", own)] + ["target"]
    frames = [k for k in keys if k in ("rgb", SEGMENTATION_KEY)]  # read a batch at a time
    arrays = demo_observations(ds, [k for k in keys if k not in frames])
    observations, key = {k: arrays[k] for k in keys if k not in frames}, None
    for k in frames:
        observations[k] = dataset_frames(ds, ids=k == SEGMENTATION_KEY, steps=True)
    if features is not None:
        entry = dataset_features(ds, features, encoding, cache, progress, workers)
        observations[own], key = entry.features[:len(arrays["action"])], entry.key
    return PolicyData(observations, arrays["action"], arrays["episode"]), key


def dataset_features(ds: DemoDataset, features: FrozenFeatures, encoding: dict,
                     cache: Path | None = None, progress=None, workers: int = 1
                     ) -> CachedFeatures:
    """The feature cache entry of ``ds``'s whole dataset when ``ds`` is a prefix of it (every
    prefix shares it), else of ``ds``; encoded on a miss (by ``workers`` processes), but for
    the episodes that an entry in the same folder of a dataset of this one's first episodes
    holds (the 1000 of a 2000-episode collection of the same seeds: pass ``cache``)."""
    full = open_demos(ds.path)
    if not np.array_equal(ds.episode_indices, np.arange(ds.num_episodes)):
        full = ds
    source = {"env_id": full.env_id, "image_size": list(full.image_size),
              "episodes": full.num_episodes, "steps": full.num_steps,
              "seeds": full.episode_seeds.tolist()}

    def begins_with(other: dict | None) -> bool:  # the first episodes of this dataset
        seeds = (other or {}).get("seeds")
        return (isinstance(seeds, list) and 0 < len(seeds) < len(source["seeds"])
                and {k: other.get(k) for k in ("env_id", "image_size")}
                == {k: source[k] for k in ("env_id", "image_size")}
                and seeds == source["seeds"][:len(seeds)])

    return cached_features(features, lambda: (e.rgb[:e.num_steps] for e in full.episodes()),
                           full.num_steps, cache or ds.path / "feature_cache",
                           encoding["encoder"], source, progress, workers, begins_with)


def describe_policy(out: Path, env: dict[str, Any], encoding: dict[str, Any] | None) -> None:
    """What a saved policy needs beside its weights, in each saved policy folder of a run:
    ``env.json`` (:func:`slots4robots.envs.env_record`) and, for a frozen encoder's
    representation, ``encoding.json`` with the encoder's path also relative to that folder,
    so the policy loads from any working directory."""
    from slot_repr.checkpoint import write_json

    for folder in (out / "best", out / "final"):
        if not folder.is_dir():
            continue
        write_json(folder / ENV_FILE, env)
        if encoding is not None:
            relative = os.path.relpath(Path(encoding["encoder"]).resolve(), folder.resolve())
            write_json(folder / ENCODING_FILE, {**encoding, "encoder_from_policy": relative})


def find_encoding(spec: str) -> dict[str, Any] | None:
    """The encoding record beside a policy (its ``encoding.json``, or its run's ``run.json``),
    with ``encoder`` a path that exists from here when one does: the record's own, else the
    one relative to the policy folder, else the record's path read from a folder above the
    policy (the repository it was trained in)."""
    folder, path = Path(spec), beside_policy(spec, ENCODING_FILE)
    if path is not None:
        return _locate_encoder(read_json_object(path), path.parent)
    for run in (folder / "run.json", folder.parent / "run.json"):
        if run.is_file():
            record = read_json_object(run).get("encoding")
            return record and _locate_encoder(record, run.parent)
    return None


def _locate_encoder(record: dict[str, Any], folder: Path) -> dict[str, Any]:
    named = Path(record["encoder"])
    candidates = [named]
    if record.get("encoder_from_policy"):
        candidates.append(folder / record["encoder_from_policy"])
    if not named.is_absolute():
        candidates += [parent / named for parent in folder.resolve().parents]
    for path in candidates:
        if path.exists():
            return {**record, "encoder": str(path)}
    return record  # frozen_features says it is missing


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


def load_predictor(spec: str, device: str = "cpu", sampler: SamplerConfig | None = None):
    """``oracle``, ``random`` or a policy (run folder or saved policy folder), the
    observation keys and image size its env must give, whether it is the oracle, and the
    FrozenFeatures that add its encoder's features (None for the others)."""
    if spec == ORACLE:
        return ObservationActionPolicy(), (), STATE_ONLY_IMAGE_SIZE, True, None
    if spec == RANDOM:
        return RandomPolicy(gym.spaces.Box(-0.1, 0.1, (2,), np.float32)), (), \
            STATE_ONLY_IMAGE_SIZE, False, None
    policy = load_run_policy(spec, device=device, sampler=sampler)
    size = policy.config.image_size or STATE_ONLY_IMAGE_SIZE
    outputs = {output for output, _ in ENCODED.values()}
    reads = [i.key for i in policy.config.images if i.key in outputs]
    if policy.config.tokens is not None:
        reads.append(policy.config.tokens.key)
    if not reads:
        return policy, policy.config.keys, size, False, None
    encoding = find_encoding(spec)
    if encoding is None:
        raise ValueError(f"{spec} reads {reads[0]} but has no {ENCODING_FILE} (nor a run.json "
                         f"with its encoding) naming its encoder")
    features = frozen_features(encoding, device)
    return policy, policy.config.keys, tuple(encoding["frame_size"]), False, features


ENCODING_IDENTITY = ("encoder_sha256", "output", "concat_rgb", "frame_size", "feature_size",
                     "reading")
"""What makes two policies' encodings give the same observation (not where the encoder is)."""


def load_ensemble(specs: list[str], device: str = "cpu", sampler: SamplerConfig | None = None):
    """:func:`load_predictor` of several learned policies as one ``PolicyEnsemble`` (the
    mean of their actions), refused unless they read the same observation: the same keys,
    frame size and encoding."""
    named = [spec for spec in specs if spec in (ORACLE, RANDOM)]
    if named:
        raise ValueError(f"an ensemble averages learned policies, not {named[0]}")
    loaded = [load_predictor(spec, device, sampler) for spec in specs]
    first = _observation_identity(specs[0], loaded[0])
    for spec, member in zip(specs[1:], loaded[1:], strict=True):
        if _observation_identity(spec, member) != first:
            raise ValueError(f"{spec} reads other observations than {specs[0]} (keys, frame "
                             f"size or encoder differ): an ensemble's members share one env")
    _, keys, size, _, features = loaded[0]
    return PolicyEnsemble([m[0] for m in loaded]), keys, size, False, features


def _observation_identity(spec: str, loaded) -> tuple:
    _, keys, size, _, features = loaded
    encoding = find_encoding(spec) if features is not None else None
    identity = None if encoding is None else [encoding.get(k) for k in ENCODING_IDENTITY]
    return sorted(keys), tuple(size), identity


class Evaluator:
    """Rollouts of one env kind in worker processes, kept open across evaluations."""

    def __init__(self, env_id: str, image_size, keys: tuple[str, ...], oracle: bool,
                 workers: int, features: FrozenFeatures | None = None):
        own = features.key if features is not None else None
        self.envs = make_vector_env([env_factory(env_id, image_size, tuple(
            k for k in keys if k != own), oracle)] * workers, import_main=False)
        if features is not None:  # one batched encoding of all the envs' frames, here
            self.envs = FeatureWrapper(self.envs, features)

    def __call__(self, predictor, seeds: list[int], record: int = 0, on_episode=None):
        return evaluate(predictor, self.envs, seeds, record=record, on_episode=on_episode)

    def close(self, terminate: bool = False) -> None:
        """Stop the workers; ``terminate`` does not wait for a call in flight, whose reply an
        interrupt may have cut halfway (waiting for it then never ends)."""
        self.envs.close(terminate=terminate)

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, error_type, *_) -> None:
        self.close(terminate=error_type is not None)
