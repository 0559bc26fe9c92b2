"""Configs of a policy (what it reads and its networks), its sampler and its training.

A config decides a model completely: PolicyConfig.to_dict is what save writes
beside the weights and PolicyConfig.from_dict what load rebuilds from.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import numpy as np

ImageLayout = Literal["hwc", "chw", "ids"]
"""How an image key arrives: hwc [H, W, C] (the env's rgb), chw [C, H, W]
(maps added by wrappers), ids an [H, W] integer map the policy one-hot encodes."""
PolicyKind = Literal["ibc", "mse", "mdn"]
ImageEncoderKind = Literal["convmaxpool", "spatial"]
MAX_IMAGE_SIDE = 2048
"""The largest image (or feature map) side a policy reads: beyond it a batch of histories
would not fit in memory; a larger value is a typo or a crafted file."""
MAX_DEPTH = 64
"""The most history frames, head blocks or state layers (the network's size is checked too,
by ``ibc_policy.networks.check_network_size``)."""
MAX_HORIZON = 64
"""Most actions a chunk policy predicts at once."""
MAX_GLIMPSE = 31
"""Largest side of a token's frame patch (NetworkConfig.glimpse)."""
GLIMPSE_KEY = "rgb"
"""The observation key (``[H, W, 3]`` uint8 frames) token glimpses are cut from."""


def _check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def _check_positive(owner: object, *names: str) -> None:
    for name in names:
        value = getattr(owner, name)
        if value <= 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class ImageInput:
    """One observation key that the image encoder reads; keys are stacked along channels."""

    key: str
    """Observation key, e.g. rgb, segmentation, slot_features."""
    channels: int
    """Channels the encoder sees from this key (for ids: the number of ids)."""
    layout: ImageLayout = "hwc"
    """hwc, chw or ids (see ImageLayout)."""

    def __post_init__(self) -> None:
        _check_choice("layout", self.layout, ("hwc", "chw", "ids"))
        _check_positive(self, "channels")


@dataclass(frozen=True)
class TokenInput:
    """An observation key holding a set of ``count`` tokens of ``width`` values each
    (``[count, width]`` per frame), e.g. a Slot Attention model's segments. Each row ends in
    its position (y, x) in [0, 1], its area and a valid flag (1 for a token, 0 for padding):
    ``[..., features, y, x, area, valid]``."""

    key: str
    count: int
    width: int
    board_from_image: tuple[float, ...] | None = None
    """The camera's homography (3 x 3, row-major) from a frame position (y, x, 1) to the
    board's (x, y, 1): the policy reads each token's position on the board, in metres like the
    effector's, instead of its place in the frame (None: the frame's (y, x))."""
    egocentric: bool = False
    """Board positions relative to the effector's, frame by frame (needs board_from_image and
    the policy's use_effector)."""

    def __post_init__(self) -> None:
        _check_positive(self, "count")
        if self.width < 5:
            raise ValueError(f"width must be >= 5 (features, y, x, area, valid), got "
                             f"{self.width}")
        if self.board_from_image is not None:
            h = np.asarray(self.board_from_image, dtype=np.float64)
            if h.shape != (9,) or not np.isfinite(h).all() or abs(np.linalg.det(
                    h.reshape(3, 3))) < 1e-12:
                raise ValueError(f"board_from_image must be 9 finite numbers of an invertible "
                                 f"3 x 3 homography, got {self.board_from_image}")
            object.__setattr__(self, "board_from_image", tuple(float(v) for v in h))
        if self.egocentric and self.board_from_image is None:
            raise ValueError("egocentric token positions need board_from_image (positions "
                             "on the board, where the effector is)")


@dataclass(frozen=True)
class NetworkConfig:
    """How big a policy's networks are and what it chooses to read beyond its inputs: the
    settings a user picks (a training tool's ``--network.*``), where :class:`PolicyConfig`
    adds what the data decides (keys, sizes, the action box).

    The energy model fuses late: the image encoder (IBC's ConvMaxpool) runs once per
    observation on the stacked history [B, T * C, H, W]; its embedding, the target's
    one-hot, the optional effector xy and state vector are concatenated; a dense ResNet head
    scores each candidate action against that embedding (higher is better).
    """

    kind: PolicyKind = "ibc"
    """ibc (implicit: energy + sampler), mse (explicit regression, the baseline) or mdn
    (explicit, a mixture of Gaussians: acts with the mean of its most probable component,
    so where demonstrations disagree it picks one of them instead of their average)."""
    mixture_components: int = 5
    """mdn: Gaussian components of the action distribution."""
    token_width: int = 128
    """tokens: width of each token's embedding (a 2-layer MLP of its values)."""
    use_effector: bool = False
    """Also read effector_translation (xy)."""
    use_setpoint: bool = False
    """Also read effector_target_translation (xy), the set-point the actions move, beside the
    effector (needs use_effector). The oracle's action is the step from the set-point to the
    effector's next waypoint, so without it the policy must infer the controller's lag from
    the effector's history (the GT state vector holds it)."""
    history: int = 2
    """Observations stacked per decision (the first is repeated at an episode start)."""
    image_encoder: ImageEncoderKind = "convmaxpool"
    """convmaxpool (IBC's and the paper's: conv + maxpool stages, a global average pool) or
    spatial (CoordConv stages, keypoints and a goal query: where things are, see
    ibc_policy.spatial)."""
    encoder_channels: tuple[int, ...] = (32, 64, 128, 256)
    """ConvMaxpool: one [conv 3x3, ReLU, maxpool 2] per entry, then a global average pool."""
    spatial_channels: tuple[int, ...] = (32, 64, 64)
    """spatial: one [conv 3x3, ReLU] per entry (coordinate channels on its input)."""
    spatial_strides: tuple[int, ...] = (2, 2, 1)
    """spatial: the stride of each of those convs (1 keeps a frozen feature map's size)."""
    spatial_keypoints: int = 32
    """spatial: goal-free keypoints (a spatial soft-argmax each; 0: none)."""
    goal_heads: int = 4
    """spatial: heads of the goal query's attention over positions (0: none); tokens: heads of
    the goal query's attention over the tokens."""
    free_heads: int = 0
    """tokens: more heads whose query is learnt once for every target (what each episode
    needs whatever the goal, such as the rod), beside the goal_heads."""
    glimpse: int = 0
    """tokens: the side (odd, pixels) of the frame's patch at each token's centroid that a
    small CNN embeds beside the token's values (0: none; the policy then reads the rgb
    frames too). A slot vector tells one block of eight from another on 89% of segments, a
    9 x 9 patch of the frame on 94% (results/policies-cpu); the goal query needs the
    identity."""
    readout_scale: float | None = None
    """spatial: a learnable scale on every keypoint's and goal head's softmax logits, starting
    here (None: none). Unscaled logits of a fresh 1x1 conv spread a softmax over the whole
    map (each position's gradient 1/(H*W) of the total), and frame-only policies stayed
    there (see results/policies-cpu)."""
    readout_norm: bool = False
    """spatial: standardise each feature channel over the map's positions before the
    keypoints' and goal keys' 1x1 convs, so a channel that fires weakly on a small object
    still stands out of its map (as a GT mask channel does)."""
    state_width: int = 256
    """Width of the MLP that embeds the state vector (a state-only policy's encoder)."""
    goal_film: bool = False
    """Condition every image-encoder stage (ConvMaxpool's or the spatial encoder's convs) on
    the target (FiLM: a per-channel scale and shift looked up by the goal block's index,
    starting at identity), so the encoder can look for the goal block rather than encode
    every block for the head to choose from."""
    keypoints: bool = False
    """Also read each image-encoder channel's expected position (a spatial softmax over its
    last map) beside its global average: where things are, which the average pool keeps
    only through padding effects."""
    state_layers: int = 1
    """Hidden layers of that MLP (it runs once per observation, not per candidate action, so
    depth here is cheap where depth in the head is not)."""
    trunk_layers: int = 0
    """Hidden layers of an MLP on the whole observation embedding (every input, the target's
    one-hot and the effector concatenated) before the head; 0: the head reads the
    concatenation. Inputs that meet only there (a token policy's goal position and the
    effector's) otherwise get one linear layer of the head to relate them, where the state
    policy's 3-layer state MLP relates the GT positions before its head."""
    trunk_width: int = 512
    """Width of those layers."""
    head_width: int = 1024
    """Dense ResNet head width (IBC's best: 1024)."""
    head_blocks: int = 1
    """Residual blocks in the head (IBC's best: 1)."""
    aux_mse_weight: float = 0.0
    """ibc and mdn: also regress the demonstrated action from the same embedding with an
    explicit head (the mse kind's), its loss added with this weight (0: none). Acting reads
    the energy (or mixture) head only; the explicit head's gradient teaches the encoder
    where to look, which InfoNCE's alone did slowly (a token policy's goal heads,
    results/policies-cpu)."""
    action_norm: Literal["zscore", "minmax"] = "zscore"
    """How actions are normalised from dataset statistics."""
    action_frame: Literal["setpoint", "effector"] = "setpoint"
    """What the head predicts: the env's action, a move of the set-point (setpoint), or the
    effector's next step (effector: the action plus the set-point less the effector, of the
    observation's last frame; acting adds the lag back, after the gain). The oracle's action
    is its step toward a waypoint plus a correction of the controller's lag; an action
    gain that lengthens the whole action also amplifies that correction, and the set-point
    overshoots and swings back (needs use_setpoint)."""
    action_horizon: int = 1
    """mse kind: the head predicts this many consecutive actions of the demonstration (an
    action chunk, as ACT and Diffusion Policy do; steps past the episode's end are left out
    of the loss), and acting averages the chunks that cover a step
    (SamplerConfig.replan_every, ensemble_decay). One action a step regresses to the mean
    where demonstrations disagree, and the effector reverses its own previous step (30% of
    a token policy's failed steps, results/policies-cpu); a chunk commits to one way for
    several steps. Set-point frame only: a later step's lag is not observed."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Refuse settings no network can have (a ValueError naming the value)."""
        _check_choice("kind", self.kind, ("ibc", "mse", "mdn"))
        _check_choice("action_norm", self.action_norm, ("zscore", "minmax"))
        _check_choice("image_encoder", self.image_encoder, ("convmaxpool", "spatial"))
        _check_positive(self, "history", "head_width", "state_width", "state_layers",
                        "trunk_width", "mixture_components")
        if self.trunk_layers < 0:
            raise ValueError(f"trunk_layers must be >= 0, got {self.trunk_layers}")
        if not self.aux_mse_weight >= 0 or (self.aux_mse_weight and self.kind == "mse"):
            raise ValueError(f"aux_mse_weight must be >= 0, and only for kinds ibc and mdn, "
                             f"got {self.aux_mse_weight} with kind {self.kind!r}")
        if self.head_blocks < 0:
            raise ValueError(f"head_blocks must be >= 0, got {self.head_blocks}")
        for name in ("history", "head_blocks", "state_layers", "trunk_layers"):
            if getattr(self, name) > MAX_DEPTH:
                raise ValueError(f"{name} must be at most {MAX_DEPTH}, got "
                                 f"{getattr(self, name)}")
        if self.use_setpoint and not self.use_effector:
            raise ValueError("use_setpoint reads the set-point beside the effector: set "
                             "use_effector too")
        _check_choice("action_frame", self.action_frame, ("setpoint", "effector"))
        if self.action_frame == "effector" and not self.use_setpoint:
            raise ValueError("action_frame='effector' needs the set-point and the effector "
                             "(use_setpoint and use_effector)")
        if self.free_heads < 0:
            raise ValueError(f"free_heads must be >= 0, got {self.free_heads}")
        if self.glimpse and not (self.glimpse % 2 == 1 and 1 <= self.glimpse <= MAX_GLIMPSE):
            raise ValueError(f"glimpse must be 0 or odd in 1..{MAX_GLIMPSE} (a patch centred "
                             f"on a pixel), got {self.glimpse}")
        if not 1 <= self.action_horizon <= MAX_HORIZON:
            raise ValueError(f"action_horizon must be in 1..{MAX_HORIZON}, got "
                             f"{self.action_horizon}")
        if self.action_horizon > 1 and (self.kind != "mse" or self.action_frame != "setpoint"):
            raise ValueError(f"action_horizon > 1 needs kind='mse' and action_frame="
                             f"'setpoint', got {self.kind!r} / {self.action_frame!r}")
        if len(self.spatial_channels) != len(self.spatial_strides) or not self.spatial_channels \
                or min(self.spatial_channels + self.spatial_strides) < 1:
            raise ValueError(f"spatial_channels and spatial_strides need one positive entry "
                             f"per conv each, got {self.spatial_channels} / "
                             f"{self.spatial_strides}")
        if self.spatial_keypoints < 0 or self.goal_heads < 0 or (
                self.image_encoder == "spatial" and not self.spatial_keypoints + self.goal_heads):
            raise ValueError(f"spatial_keypoints and goal_heads must be >= 0 and not both 0, "
                             f"got {self.spatial_keypoints} / {self.goal_heads}")
        if self.readout_scale is not None and not self.readout_scale > 0:
            raise ValueError(f"readout_scale must be > 0 (or None: off), got "
                             f"{self.readout_scale}")
        if self.image_encoder == "spatial" and self.keypoints:
            raise ValueError("keypoints acts on ConvMaxpool; the spatial encoder has its own "
                             "(spatial_keypoints, goal_heads)")

    @property
    def image_reduction(self) -> int:
        """How many times smaller the image encoder's last map is than its input."""
        if self.image_encoder == "spatial":
            return math.prod(self.spatial_strides)
        return 2 ** len(self.encoder_channels)


@dataclass(frozen=True)
class PolicyConfig(NetworkConfig):
    """What a policy reads and how big its networks are: its :class:`NetworkConfig` and the
    inputs the data decides (:meth:`build` joins the two)."""

    images: tuple[ImageInput, ...] = (ImageInput("rgb", 3, "hwc"),)
    """Image keys, stacked along channels in this order; empty for a state-only policy."""
    tokens: TokenInput | None = None
    """A set of object tokens read by the token encoder (ibc_policy.tokens): the target's
    embedding queries them (goal_heads heads), beside a goal-free pooling of all of them."""
    image_size: tuple[int, int] | None = (64, 128)
    """(H, W) every image key must have (None without images)."""
    state_key: str | None = None
    """A flat float observation key (state: the GT state vector) or None."""
    state_dim: int = 0
    """Length of the state_key vector."""
    num_targets: int = 1
    """Values of target (the goal block's index), one-hot encoded."""
    action_dim: int = 2
    action_low: tuple[float, ...] = (-0.1, -0.1)
    """The env's action box; samples and predictions stay inside it."""
    action_high: tuple[float, ...] = (0.1, 0.1)
    goal_slice: tuple[int, int] | None = None
    """(offset, width): the state holds num_targets objects of width entries each from
    offset on; the goal object's entries (selected by target) are fed again beside the
    state, so the network need not learn to gate 8 objects by a one-hot. None: off."""
    goal_channel: int | None = None
    """The image stack (one frame's keys, in order) holds one channel per target from this
    channel on (rgb+gtseg: the blocks' GT masks); the goal block's channel is stacked again
    as a last channel of each frame, gathered by target, so the encoder need not learn to
    pick one of 8 masks by a one-hot. None: off."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_positive(self, "num_targets", "action_dim")
        if self.image_size is not None and max(self.image_size, default=0) > MAX_IMAGE_SIDE:
            raise ValueError(f"image_size sides must be at most {MAX_IMAGE_SIDE} pixels, got "
                             f"{self.image_size}")
        if not self.images and self.state_key is None and self.tokens is None:
            raise ValueError("a policy needs images, tokens or a state_key to read")
        if self.glimpse and self.tokens is None:
            raise ValueError(f"glimpse must be 0 without tokens to cut patches at, got "
                             f"{self.glimpse}")
        if self.free_heads and self.tokens is None:
            raise ValueError(f"free_heads must be 0 without tokens to attend over, got "
                             f"{self.free_heads}")
        if self.tokens is not None and not (self.goal_heads > 0 and self.token_width > 0):
            raise ValueError(f"tokens need goal_heads > 0 and token_width > 0, got "
                             f"{self.goal_heads} / {self.token_width}")
        if self.tokens is not None and self.tokens.egocentric and not self.use_effector:
            raise ValueError("egocentric tokens need use_effector (their positions are "
                             "relative to the effector's)")
        if self.images and (self.image_size is None or len(self.image_size) != 2
                            or min(self.image_size) < self.image_reduction):
            raise ValueError(f"image_size must be (H, W) of at least "
                             f"{self.image_reduction} pixels each (the encoder's strides), "
                             f"got {self.image_size}")
        if self.state_key is not None and self.state_dim <= 0:
            raise ValueError(f"state_dim must be > 0 with state_key={self.state_key!r}")
        if (self.goal_film or self.keypoints) and not self.images:
            raise ValueError("goal_film and keypoints act on the image encoder: the policy "
                             "has no images")
        if self.goal_channel is not None and not (
                self.goal_channel >= 0
                and self.goal_channel + self.num_targets <= self.input_channels):
            raise ValueError(f"goal_channel {self.goal_channel} does not fit "
                             f"{self.num_targets} object channels into the "
                             f"{self.input_channels} image channels")
        if self.goal_slice is not None:
            offset, width = self.goal_slice
            if (self.state_key is None or offset < 0 or width < 1
                    or offset + width * self.num_targets > self.state_dim):
                raise ValueError(f"goal_slice {self.goal_slice} does not fit "
                                 f"{self.num_targets} objects into state_dim={self.state_dim}")
        if not (len(self.action_low) == len(self.action_high) == self.action_dim):
            raise ValueError(f"action_low/high must have action_dim={self.action_dim} entries, "
                             f"got {self.action_low} / {self.action_high}")
        if any(lo >= hi for lo, hi in zip(self.action_low, self.action_high, strict=True)):
            raise ValueError(f"action_low must be below action_high, got {self.action_low} / "
                             f"{self.action_high}")

    @property
    def input_channels(self) -> int:
        """Channels of one observation's image keys, stacked."""
        return sum(i.channels for i in self.images)

    @property
    def image_channels(self) -> int:
        """Channels the encoder sees per observation (the keys, then the goal's channel)."""
        return self.input_channels + (self.goal_channel is not None)

    @property
    def keys(self) -> tuple[str, ...]:
        """Every observation key the policy reads."""
        keys = [i.key for i in self.images] + ["target"]
        if self.tokens is not None:
            keys.append(self.tokens.key)
        if self.glimpse and GLIMPSE_KEY not in keys:
            keys.append(GLIMPSE_KEY)
        if self.state_key is not None:
            keys.append(self.state_key)
        if self.use_effector:
            keys.append("effector_translation")
        if self.use_setpoint:
            keys.append("effector_target_translation")
        return tuple(keys)

    @property
    def token_values(self) -> int:
        """Values per token the network reads: the observation's, and a glimpse's 3 x P x P
        before the position (``[..., features, patch, y, x, area, valid]``)."""
        return self.tokens.width + 3 * self.glimpse ** 2 if self.tokens is not None else 0

    @property
    def effector_width(self) -> int:
        """Values of the effector input per observation (xy, and the set-point's xy)."""
        return (2 + 2 * self.use_setpoint) * self.use_effector

    @classmethod
    def build(cls, network: NetworkConfig, **inputs: Any) -> PolicyConfig:
        """A policy config of ``network``'s settings and the data's ``inputs`` (the other
        fields); a subclass's extra fields (a tool's own options) are not carried over."""
        own = {f.name: getattr(network, f.name) for f in fields(NetworkConfig)}
        return cls(**own, **inputs)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown PolicyConfig fields {unknown}")
        data = dict(data)
        data["images"] = tuple(ImageInput(**i) for i in data.get("images", ()))
        if data.get("tokens") is not None:
            data["tokens"] = TokenInput(**data["tokens"])
        for key in ("image_size", "action_low", "action_high", "encoder_channels",
                    "spatial_channels", "spatial_strides", "goal_slice"):
            if data.get(key) is not None:
                data[key] = tuple(data[key])
        return cls(**data)


@dataclass(frozen=True)
class SamplerConfig:
    """How an implicit policy picks an action: derivative-free optimisation or Langevin MCMC."""

    method: Literal["dfo", "langevin"] = "dfo"
    """dfo (IBC's default for pushing) or langevin."""
    samples: int = 2048
    """Candidate actions per observation."""
    iterations: int = 3
    """DFO: rounds that score the candidates (resampled and perturbed between rounds; the
    last round's argmax is the action)."""
    noise: float = 0.33
    """DFO: initial perturbation std, in normalised action units, halved each round."""
    noise_shrink: float = 0.5
    """DFO: factor on the noise after each round."""
    langevin_steps: int = 100
    """Langevin: gradient steps."""
    langevin_step_start: float = 0.1
    """Langevin: the first step's size."""
    langevin_step_end: float = 1e-5
    """Langevin: the last step's size."""
    langevin_power: float = 2.0
    """Langevin: polynomial decay of the step size from start to end."""
    langevin_noise: float = 1.0
    """Langevin: scale of the Gaussian noise per step (relative to the step size)."""
    bf16: bool = False
    """Score candidates under bfloat16 autocast (about 2x faster matrix multiplies on CPUs
    with AVX512-BF16 or AMX, and on GPUs); the argmax is taken in float32."""

    action_gain: float = 1.0
    """A factor on the chosen action before the env's box clips it (both kinds). An MSE
    head regresses to the mean of the demonstrated actions where they disagree, so its
    steps come out shorter than the demonstrator's (0.77x on the token policy's training
    steps, results/policies-cpu); the ratio of the two, measured on the demonstrations
    (ibc_policy.shrinkage_gain), undoes that."""

    mixture_choice: Literal["mode", "sticky"] = "mode"
    """mdn kind: act with the most probable component's mean (mode), or with the component
    nearest the previous step's action among those at least sticky_ratio as probable as
    the most probable (sticky). The mode flips between components from one step to the next
    where the demonstrations go several ways, and the effector dithers (results/in-progress:
    the winning component points against the demonstrated step on 21-28% of steps)."""
    sticky_ratio: float = 0.2
    """sticky: a component is kept while its probability is at least this fraction of the
    most probable's (1 is the mode; near 0 keeps any component)."""
    replan_every: int = 1
    """A chunk policy (PolicyConfig.action_horizon H > 1) predicts a chunk every this many
    steps (1..H); each step's action is the weighted mean of the chunks that cover it
    (every step and H: temporal ensembling over H chunks; H: each chunk executed open loop)."""
    ensemble_decay: float = 0.0
    """The weight of a chunk's k-th action is exp(ensemble_decay * k) (ACT's exp(-m i), i
    counted from the oldest chunk): 0 averages the chunks alike, more trusts older plans
    (the committed way) over the newest."""

    goal_track: float | None = None
    """A token policy's goal heads follow what they attended at the step before: each head's
    logits less |token - its last attended position|^2 / (2 goal_track^2), in the tokens'
    position units (m for the board and effector frames, which are compared on the board);
    None: each frame on its own. A wrong block's token wins a frame where its score edges
    past the goal's for a step or two (results/in-progress/goal-pick/track_prior.py)."""

    def __post_init__(self) -> None:
        _check_choice("method", self.method, ("dfo", "langevin"))
        if self.goal_track is not None and not self.goal_track > 0:
            raise ValueError(f"goal_track must be > 0 (or None), got {self.goal_track}")
        _check_choice("mixture_choice", self.mixture_choice, ("mode", "sticky"))
        if not 0 < self.sticky_ratio <= 1:
            raise ValueError(f"sticky_ratio must be in (0, 1], got {self.sticky_ratio}")
        if self.replan_every < 1 or not self.ensemble_decay >= 0:
            raise ValueError(f"need replan_every >= 1 and ensemble_decay >= 0, got "
                             f"{self.replan_every} / {self.ensemble_decay}")
        if not self.action_gain > 0:
            raise ValueError(f"action_gain must be > 0, got {self.action_gain}")
        _check_positive(self, "samples", "langevin_steps", "langevin_step_start",
                        "langevin_step_end")
        if self.iterations < 1 or self.noise < 0 or not 0 < self.noise_shrink <= 1:
            raise ValueError(f"need iterations >= 1, noise >= 0, 0 < noise_shrink <= 1; got "
                             f"{self.iterations}, {self.noise}, {self.noise_shrink}")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation of a policy (IBC's settings unless noted)."""

    steps: int = 10_000
    """Gradient steps."""
    batch_size: int = 128
    """Observations per step (IBC: 128)."""
    lr: float = 1e-3
    """Adam learning rate."""
    lr_decay: float = 0.99
    """Factor on the learning rate every lr_decay_every steps."""
    lr_decay_every: int = 100
    counter_examples: int = 256
    """Uniform counter-examples per observation in the InfoNCE loss."""
    margin: float = 0.05
    """Counter-examples are drawn in the data's action range widened by this fraction on each
    side (then clipped to the env's action box)."""
    langevin_negatives: bool = False
    """Refine the counter-examples with Langevin MCMC and add IBC's gradient penalty (train a
    policy that will infer with --sampler.method langevin)."""
    gradient_penalty: float = 1.0
    """Weight of max(0, ||dE/da||_inf - 1)^2 when langevin_negatives."""
    grad_clip: float | None = None
    """Clip the gradient norm (None: no clipping)."""
    ema: float = 0.0
    """Evaluate and save an exponential moving average of the weights with this decay (0:
    off; 0.999 averages about the last thousand steps; warmed up as min(ema, (1 + t) /
    (10 + t))). The averaged weights move less from step to step than the trained ones, which
    a closed loop feels (Diffusion Policy and robomimic evaluate such an average)."""
    augment_shift: int = 0
    """Shift each training image by up to this many pixels (random shift, edges repeated;
    0: none). Against memorising the layouts of few demonstrations."""
    init_encoder: str | None = None
    """A saved policy (its folder, or a run folder: its best/ or final/) whose observation
    encoder and input statistics start this policy's; the two encoders must have the same
    shape. With freeze_encoder, a new head (a mixture, an energy head) learns on the
    embedding that, say, an MSE policy learnt to read."""
    freeze_encoder: bool = False
    """Train the head(s) only; the encoder keeps the weights of init_encoder. Without
    augmentation (augment_shift 0, no mirror) every row's embedding is computed once before
    the first step (ibc_policy.training.frozen_embeddings) and the encoder is not run again."""
    augment_mirror: bool = False
    """Mirror each training step across the board's centre line with probability 1/2 (token
    inputs on the board: ibc_policy.augment.mirror_board). The board and the demonstrator are
    symmetric about y = 0, so every layout is demonstrated twice."""
    goal_pick_weight: float = 0.0
    """Weight of an auxiliary loss on the token encoder's goal heads: each head's
    -log(attention mass on the goal block's tokens of the last frame), the label the data
    carries (PolicyData.goal_tokens); 0: off. Behaviour cloning alone leaves the heads on a
    wrong block on 6-12% of steps (results/in-progress, goal-pick)."""
    seed: int = 0
    """Seeds the weights, the batches and the counter-examples."""
    device: str = "auto"
    """auto (CUDA when present), cpu, cuda, cuda:1..."""
    bf16: bool = True
    """bf16 autocast on CUDA (ignored on CPU)."""
    log_every: int = 50
    """Steps between metric lines."""
    checkpoint_every: int = 500
    """Steps between checkpoints (and the end)."""
    eval_every: int = 0
    """Steps between rollout evaluations (0: none); the best checkpoint by success is kept."""

    def __post_init__(self) -> None:
        _check_positive(self, "steps", "batch_size", "lr", "lr_decay", "lr_decay_every",
                        "counter_examples", "log_every", "checkpoint_every")
        if self.margin < 0 or self.eval_every < 0:
            raise ValueError(f"margin and eval_every must be >= 0, got {self.margin}, "
                             f"{self.eval_every}")
        if self.augment_shift < 0:
            raise ValueError(f"augment_shift must be >= 0 pixels, got {self.augment_shift}")
        if self.freeze_encoder and self.init_encoder is None:
            raise ValueError("freeze_encoder keeps the weights of init_encoder: name one")
        if not 0 <= self.ema < 1:
            raise ValueError(f"ema must be in [0, 1), got {self.ema}")
        if self.goal_pick_weight < 0:
            raise ValueError(f"goal_pick_weight must be >= 0, got {self.goal_pick_weight}")
        if self.grad_clip is not None and self.grad_clip <= 0:
            raise ValueError(f"grad_clip must be > 0 or None, got {self.grad_clip}")


WEIGHTS_FILE = "policy.safetensors"
CONFIG_FILE = "policy.json"
FORMAT_VERSION = 2
"""2: DFO's iterations count scoring rounds (in 1 they counted resampling rounds, each
followed by a scoring, after a first one: version-1 files load with iterations + 1, the same
sampler)."""
