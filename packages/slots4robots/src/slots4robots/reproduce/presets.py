"""What reproduce.py runs: one config dataclass a stage, the whole job's Config, four presets.

A preset is a Config instance; tyro parses the command line on top of it, so any field can be
overridden (``--policy.demos 100 200``). Fields that do not change a result (where to write,
how many workers and jobs, the device, the executor) live on Config itself and are kept out
of every hash; ``ddp`` too, except that a training under DDP is another item.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import tyro

from ibc_policy import SamplerConfig
from ibc_policy import TrainConfig as PolicyTrainConfig
from slot_repr.localization import ProbeConfig
from slot_repr.slot_autoencoder import SlotReading, SlotTraining
from slot_repr.training import TrainConfig as ReprTrainConfig
from slots4robots.inputs import TokenFrame
from slots4robots.jobs.train_policy import NetworkOptions

PresetName = Literal["smoke", "cpu", "paper", "test"]
StageName = Literal["collect", "repr", "localization", "policy", "action", "ablation"]
STAGES: tuple[str, ...] = ("collect", "repr", "localization", "policy", "action", "ablation")
BLOCK_COUNTS = (1, 4, 8)
PolicyRepresentation = Literal["rgb", "rgb+gtseg", "slot", "rgb+slot", "ae", "rgb+ae", "moco",
                               "slot-tokens"]
EncoderKind = Literal["slot", "ae", "moco"]


@dataclass(frozen=True)
class CollectStage:
    """Stage 1: oracle demonstrations for 1, 4 and 8 blocks (with GT segmentation)."""

    localization_episodes: int = 600
    """Episodes of each of BlockPush1/4/8 (the encoders and the localization probes)."""
    localization_image_size: tuple[int, int] = (64, 128)
    """Frame size (H, W) of those datasets."""
    policy_episodes: int = 1000
    """Episodes of the BlockPush8 policy dataset (at least the largest policy.demos); the
    same dataset as the 8-block one above when the episodes and size agree."""
    policy_image_size: tuple[int, int] = (64, 128)
    """Frame size (H, W) of the policy dataset (the policy's camera)."""
    seed: int = 0
    """Collection seed."""
    noise_std: float = 0.0
    """Gaussian noise on the oracle's actions (m)."""
    lossless: bool = False
    """Store raw frames instead of JPEG."""


@dataclass(frozen=True)
class EncoderSize:
    """Sizes shared by the Slot Attention, autoencoder and MoCo models of one role."""

    image_size: tuple[int, int] = (48, 96)
    """(H, W) the encoders take (frames are resized to it)."""
    channels: int = 32
    """Channels of the CNN encoder phi."""
    slot_dim: int = 64
    """Slot size."""
    mlp_hidden: int = 128
    """Slot Attention's MLP width."""
    decoder_grid: tuple[int, int] = (6, 12)
    """Grid the slots (and the autoencoder latent) are broadcast to."""
    decoder_channels: int = 16
    """Decoder channels."""
    decoder_stride: int = 2
    """Decode at 1/stride of the image size, then upsample (cheaper on CPUs)."""
    latent_dim: int = 128
    """Autoencoder bottleneck."""
    moco_queue: int = 16384
    """MoCo queue length (a multiple of the batch size)."""


@dataclass(frozen=True)
class SlotRecipe:
    """The localization Slot Attention models: sizes, training, and slot_repr's options
    (SlotAttentionConfig; their defaults are the paper's). The cpu preset uses the CPU
    recipe of results/slot-cpu: 32x32 crops of 96x192 frames, BO-QSA's noise and the
    implicit last iteration; tiles and the mixture posterior when reading whole frames."""

    size: EncoderSize = field(default_factory=EncoderSize)
    """Sizes of these models."""
    train: ReprTrainConfig = field(default_factory=ReprTrainConfig)
    """Their training."""
    implicit: bool = False
    """Implicit differentiation through the last attention iteration."""
    training: SlotTraining = field(default_factory=SlotTraining)
    """What the loss reconstructs (slot_repr.SlotTraining: whole frames or crops, BO-QSA's
    noise on the learned slots)."""
    reading: SlotReading = field(default_factory=SlotReading)
    """How whole frames are read (slot_repr.SlotReading: one pass, or tiles of the crop
    size merged into segments, the masks or the mixture's posterior)."""


@dataclass(frozen=True)
class ReprStage:
    """Stage 2: the frozen encoders, per block count for localization and one set for the
    policy (trained on the policy dataset)."""

    kinds: tuple[EncoderKind, ...] = ("slot", "ae", "moco")
    """Encoders trained for localization (slot, ae, moco)."""
    localization_slots: tuple[int, int, int] = (6, 8, 11)
    """K of the Slot Attention model for 1, 4 and 8 blocks (paper: 7, 11, 11)."""
    localization_model: EncoderSize = field(default_factory=EncoderSize)
    """Sizes of the localization autoencoder and MoCo models."""
    localization_train: ReprTrainConfig = field(default_factory=ReprTrainConfig)
    """Training of the localization autoencoder and MoCo models."""
    localization_slot: SlotRecipe = field(default_factory=SlotRecipe)
    """The localization Slot Attention models."""
    policy_encoders: Literal["own", "bp8"] = "own"
    """The frozen encoders the policies read: own (trained on the policy dataset by the
    three settings below, as the paper does) or bp8 (the 8-block localization encoders;
    the slot-count ablation then trains the localization Slot Attention recipe with its K)."""
    policy_slots: int = 8
    """K of the policy's own Slot Attention model (paper: 16)."""
    policy_model: EncoderSize = field(default_factory=EncoderSize)
    """Sizes of the policy's own encoders."""
    policy_train: ReprTrainConfig = field(default_factory=ReprTrainConfig)
    """Training of the policy's own encoders."""
    heldout: float = 0.1
    """Fraction of the episodes (the last ones) the encoders never see."""


@dataclass(frozen=True)
class LocalizationStage:
    """Stage 3: PCK@0.1 probes on the frozen encoders (paper Tables I-III)."""

    representations: tuple[str, ...] = ("moco", "ae", "slot", "slot-matched", "pixels",
                                        "gt-seg", "gt-matched")
    """Probes to run (tools/eval_localization.py --only)."""
    frame_stride: int = 6
    """Every this many-th frame of an episode."""
    val_fraction: float = 0.1
    """Episodes the probe is validated on."""
    test_fraction: float = 0.1
    """Episodes the probe is scored on (the encoders' held-out ones at the same fraction)."""
    pixel_size: tuple[int, int] = (48, 96)
    """Frame size of the raw-pixel CNN."""
    probe: ProbeConfig = field(default_factory=lambda: ProbeConfig(steps=2000))
    """Probe training."""
    pixel_probe: ProbeConfig = field(default_factory=lambda: ProbeConfig(steps=2000,
                                                                         batch_size=64))
    """Raw-pixel CNN training."""


@dataclass(frozen=True)
class TokenReading:
    """How a slot-tokens policy reads a frame into object tokens (train_policy.py's options
    of these names; at the defaults, the representation's own reading)."""

    tile_segments: int | None = None
    """Tokens a frame is read into (the largest segments; the smallest beyond are merged)."""
    tile_merge_colour: float | None = None
    """Tile slots merge into one segment only when their mean colours are also closer than
    this (RGB in [0, 1]; None: no colour gate)."""
    token_frame: TokenFrame = "image"
    """Where a token's position is read: image, board (metres) or effector (metres, from the
    effector)."""


@dataclass(frozen=True)
class FineTune:
    """A second training of a policy under another head, its encoder started from the first
    training's and learning on (train_policy.py's --train.init-encoder): IBC's energy head on
    an MSE token policy's encoder is the token recipe of results/policies-cpu."""

    steps: int = 0
    """Steps of the second training (0: none; the first training's policy acts)."""
    kind: Literal["ibc", "mse", "mdn"] = "ibc"
    """Its head."""
    counter_examples: int = 64
    """Its counter-examples (ibc)."""
    eval_every: int | None = None
    """Steps between its periodic validations (None: the first training's)."""
    periodic_eval_episodes: int | None = None
    """Episodes of each (None: the first training's)."""


@dataclass(frozen=True)
class PolicyTraining:
    """How every IBC policy of stages 4 and 6 is trained and evaluated."""

    network: NetworkOptions = field(default_factory=lambda: NetworkOptions(head_width=256))
    """The policy's networks."""
    train: PolicyTrainConfig = field(default_factory=lambda: PolicyTrainConfig(
        steps=10_000, batch_size=64, counter_examples=64, eval_every=2500))
    """Optimisation (train.seed is replaced by each training seed)."""
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    """DFO / Langevin at inference."""
    feature_size: tuple[int, int] | Literal["native", "frame"] = (24, 48)
    """Size of the frozen features fed to the policy: (h, w), the encoder's or the frame's."""
    periodic_eval_episodes: int = 20
    """Configurations of each periodic evaluation during training (0: none)."""
    eval_episodes: int = 200
    """Held-out configurations of the final evaluation (paper: 200)."""
    videos: int = 1
    """Rollout videos kept per final evaluation (the first episodes)."""
    token_reading: TokenReading = field(default_factory=TokenReading)
    """slot-tokens rows: how frames become tokens."""
    fine_tune: FineTune = field(default_factory=FineTune)
    """Then train the policy on under another head (off at 0 steps); the fine-tuned policy
    is the one evaluated."""
    measure_gain: bool = False
    """Score the policy with its steps lengthened by the gain measured on its own training
    demonstrations (tools/shrinkage_gain.py: an MSE head regresses to shorter steps than the
    demonstrator's); no evaluation episode enters it."""


SanityRepresentation = Literal["state", "rgb", "rgb+gtseg"]


@dataclass(frozen=True)
class SanityChecks:
    """Rows of Table IV that are not in the paper: IBC on an easier task (one block by
    default) at sizes the preset affords, beside uniform random actions and the oracle on the
    same held-out configurations, so a report says whether the learner learns at all when the
    paper's rows are at chance. Off (no representations) in the cpu and paper presets."""

    representations: tuple[SanityRepresentation, ...] = ()
    """Rows (none: off): state (the GT state vector), rgb or rgb+gtseg (frames, read by
    the network's image encoder); no frozen encoder is trained for them."""
    env: Literal["BlockPush1-v0", "BlockPush4-v0", "BlockPush8-v0"] = "BlockPush1-v0"
    """The task: its dataset and its held-out configurations."""
    episodes: int = 100
    """Episodes of its dataset (one item with the collect stage's dataset of the same env
    when the episodes and the frame size agree)."""
    image_size: tuple[int, int] = (32, 64)
    """Frame size (H, W) of its dataset."""
    demos: int = 100
    """Demonstrations each row trains on (the dataset's first episodes)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds."""
    training: PolicyTraining = field(default_factory=PolicyTraining)
    """Training and evaluation of the frame rows; its eval_episodes also of the references."""
    state_training: PolicyTraining = field(default_factory=PolicyTraining)
    """Training of the state row (it reads no frame: a step costs a fraction of a frame
    row's); its eval_episodes is training's."""
    references: tuple[Literal["random", "oracle"], ...] = ("random", "oracle")
    """Reference policies on the same configurations."""

    def training_of(self, representation: str) -> PolicyTraining:
        """The training of one row: every row is scored on the same configurations."""
        if representation != "state":
            return self.training
        return replace(self.state_training, eval_episodes=self.training.eval_episodes)


@dataclass(frozen=True)
class PolicyStage:
    """Stage 4: IBC for each representation x demonstrations x training seed (Table IV)."""

    representations: tuple[PolicyRepresentation, ...] = ("rgb", "rgb+gtseg", "ae", "rgb+ae",
                                                         "slot", "rgb+slot")
    """What the policies read."""
    demos: tuple[int, ...] = (250, 500, 1000)
    """Numbers of demonstrations (first episodes of the policy dataset)."""
    seeds: tuple[int, ...] = (0, 1)
    """Training seeds (mean and std over them)."""
    training: PolicyTraining = field(default_factory=PolicyTraining)
    """Training and evaluation of each row without a recipe of its own."""
    recipes: dict[str, PolicyTraining] = field(default_factory=dict)
    """Rows with a recipe of their own, by representation (object tokens; a frame row that
    needs other steps or options). Each is scored on training's eval_episodes: the
    configurations the references score."""
    references: tuple[Literal["random", "oracle"], ...] = ("random", "oracle")
    """Reference policies scored on the same held-out configurations: uniform random actions
    (the trivial baseline) and the scripted demonstrator."""
    sanity: SanityChecks = field(default_factory=SanityChecks)
    """Sanity-check rows on an easier task (off unless it names representations)."""

    def __post_init__(self):
        for representation, recipe in self.recipes.items():
            if representation not in typing.get_args(PolicyRepresentation):
                raise ValueError(f"policy.recipes: {representation!r} is not a representation "
                                 f"(one of {', '.join(typing.get_args(PolicyRepresentation))})")
            if recipe.eval_episodes != self.training.eval_episodes:
                raise ValueError(
                    f"policy.recipes[{representation!r}].eval_episodes is "
                    f"{recipe.eval_episodes}, training's {self.training.eval_episodes}: every "
                    "row is scored on the configurations the references score")

    def training_of(self, representation: str) -> PolicyTraining:
        """The recipe of one row."""
        return self.recipes.get(representation, self.training)


@dataclass(frozen=True)
class ActionStage:
    """Stage 5: action prediction (Table V): an MSE policy, history 1, from the frame and the
    target's one-hot, scored on the held-out episodes' steps."""

    representations: tuple[PolicyRepresentation, ...] = ("rgb", "slot", "rgb+slot")
    """Inputs compared (paper: RGB, Slot, Slot+RGB)."""
    fractions: tuple[float, ...] = (0.0625, 0.125, 0.25, 0.5, 1.0)
    """Fractions of the training episodes used."""
    heldout: float = 0.2
    """Fraction of the policy dataset's episodes (the last ones) scored (paper: 200/1080)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds."""
    network: NetworkOptions = field(default_factory=lambda: NetworkOptions(
        kind="mse", history=1, head_width=256))
    """The regression network (kind mse, history 1)."""
    train: PolicyTrainConfig = field(default_factory=lambda: PolicyTrainConfig(
        steps=3000, batch_size=64))
    """Its optimisation."""
    shifts: dict[str, int] = field(default_factory=dict)
    """Random shift of the training images per representation, in pixels of what its
    network reads (a frame, or a feature map): the shift a 64x128 frame takes is too large
    on a 24x48 map; a representation not named here takes train.augment_shift."""
    validation: float = 0.0
    """Fraction of the policy dataset's episodes (those just before the scored ones) kept out
    of training to choose its weights by their action error (0: the last step's weights)."""
    select_every: int = 0
    """Steps between the weights compared on the validation episodes (with validation)."""
    calibrate: bool = False
    """Refit each run's prediction to the validation episodes' actions, per axis (action = a
    + b * prediction, least squares), and score the refitted one (with validation)."""
    references: tuple[Literal["state"], ...] = ("state",)
    """Reference rows: the same network and training on the GT state vector, the goal
    block's entries handed over (goal_object): what a read-out of where every object is
    gives from one step, the floor a frame row can hope for."""


@dataclass(frozen=True)
class AblationStage:
    """Stage 6: IBC success against the number of slots K at one data size."""

    slots: tuple[int, ...] = (4, 8, 12)
    """K values (paper: up to 16 improves, 20 drops)."""
    demos: int = 1000
    """Demonstrations (paper: 1000)."""
    representation: PolicyRepresentation = "slot"
    """What the policies read (slot or rgb+slot)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds."""


@dataclass(frozen=True)
class Config:
    """The whole job."""

    preset: tyro.conf.Suppress[PresetName] = "smoke"
    """Scale: smoke (CPU, minutes), cpu (CPU, hours), paper (GPUs), test (seconds); on the
    command line, the subcommand."""
    out: Path | None = None
    """Run folder (default runs/reproduce-PRESET); a rerun into it resumes."""
    stages: tuple[StageName, ...] = STAGES
    """Stages to run (the ones they read are run too); the others are reported as not run."""
    executor: Literal["local", "ray"] = "local"
    """How the independent runs of a stage are executed: local (one after another) or ray."""
    workers: int = 0
    """Processes for collection and rollouts (0: the cores, shared among the jobs)."""
    ddp: int = 0
    """Processes per training under DDP (each trains a batch of its own, so a result of
    another count is another result): 0 = one per CUDA device when there are several."""
    jobs: int = 1
    """Items of a stage run side by side (local executor): worker processes sharing the
    cores, cpus // jobs threads each (one item at a time in this process when 1)."""
    device: str = "auto"
    """Where models train and run (auto: CUDA when present)."""
    yes: bool = False
    """Start the paper preset on a machine without CUDA (it prints the cost first)."""
    prune: bool = False
    """After a run in which every stage finished, delete the runs under OUT/items that this
    configuration did not use (those of earlier settings); nothing is deleted otherwise."""
    collect: CollectStage = field(default_factory=CollectStage)
    repr: ReprStage = field(default_factory=ReprStage)
    localization: LocalizationStage = field(default_factory=LocalizationStage)
    policy: PolicyStage = field(default_factory=PolicyStage)
    action: ActionStage = field(default_factory=ActionStage)
    ablation: AblationStage = field(default_factory=AblationStage)

    @property
    def folder(self) -> Path:
        return self.out if self.out is not None else Path(f"runs/reproduce-{self.preset}")


def as_dict(obj: Any) -> Any:
    """A config as plain JSON values (paths as strings)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: as_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): as_dict(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [as_dict(v) for v in obj]
    return str(obj) if isinstance(obj, Path) else obj


def _repr_train(steps: int, batch: int, **kw) -> ReprTrainConfig:
    every = max(1, steps // 4)
    # a checkpoint at least every 1000 steps: a job killed mid-run loses minutes, not an hour
    return ReprTrainConfig(**{"steps": steps, "batch_size": batch,
                              "warmup_steps": min(500, steps // 10),
                              "checkpoint_every": min(every, 1000), "eval_every": every,
                              "image_every": steps, "eval_frames": 64,
                              **kw})


def test() -> Config:
    """Seconds a stage: 16x32 frames, 4 episodes, a few steps of everything."""
    size = EncoderSize(image_size=(16, 32), channels=4, slot_dim=8, mlp_hidden=8,
                       decoder_grid=(4, 8), decoder_channels=4, decoder_stride=1,
                       latent_dim=8, moco_queue=4)
    repr_train = _repr_train(2, 2, eval_frames=4)
    probe = ProbeConfig(hidden=16, steps=20, batch_size=32, eval_every=10)
    small = {"spatial_channels": (4, 4), "spatial_strides": (2, 1), "spatial_keypoints": 4,
             "goal_heads": 2}
    training = PolicyTraining(
        network=NetworkOptions(head_width=16, encoder_channels=(4, 4), state_width=16,
                               **small),
        train=PolicyTrainConfig(steps=3, batch_size=8, counter_examples=8, log_every=1,
                                checkpoint_every=3, eval_every=3),
        sampler=SamplerConfig(samples=16, iterations=2), feature_size=(8, 16),
        periodic_eval_episodes=0, eval_episodes=1, videos=1)
    return Config(
        preset="test", workers=1,
        collect=CollectStage(localization_episodes=4, localization_image_size=(16, 32),
                             policy_episodes=4, policy_image_size=(16, 32)),
        repr=ReprStage(localization_slots=(2, 3, 3), localization_model=size,
                       localization_train=repr_train,
                       localization_slot=SlotRecipe(size=size, train=repr_train),
                       policy_slots=3, policy_model=size,
                       policy_train=repr_train, heldout=0.25),
        localization=LocalizationStage(frame_stride=4, val_fraction=0.25, test_fraction=0.25,
                                       pixel_size=(16, 32), probe=probe, pixel_probe=probe),
        policy=PolicyStage(representations=("rgb", "slot"), demos=(4,), seeds=(0, 1),
                           training=training,
                           sanity=SanityChecks(representations=("state", "rgb"), episodes=4,
                                               image_size=(16, 32), demos=4,
                                               training=training, state_training=training)),
        action=ActionStage(fractions=(0.5, 1.0), heldout=0.25, validation=0.25,
                           select_every=2, calibrate=True,
                           network=NetworkOptions(kind="mse", history=1, head_width=16,
                                                  encoder_channels=(4, 4), **small),
                           train=PolicyTrainConfig(steps=3, batch_size=8, log_every=1,
                                                   checkpoint_every=3)),
        ablation=AblationStage(slots=(2, 3), demos=4, seeds=(0,)))


def smoke() -> Config:
    """The whole pipeline at toy scale: 32x64 frames, 40 episodes, minutes of training.

    Rollouts dominate on a CPU (an untrained policy runs all 200 steps of an episode), so
    the policies are evaluated on 4 configurations, without periodic evaluations, and the
    autoencoder policies are left to the cpu preset (add them with --policy.representations).
    The BlockPush8 policies do not learn at this size; Table IV's sanity checks (IBC on the
    GT state, and frames with and without GT masks through the spatial encoder under the MSE
    head, on BlockPush1: 200 demonstrations, 10 held-out configurations) show whether the
    learner does.
    """
    size = EncoderSize(image_size=(32, 64), channels=16, slot_dim=32, mlp_hidden=64,
                       decoder_grid=(4, 8), decoder_channels=16, decoder_stride=2,
                       latent_dim=32, moco_queue=256)
    repr_train = _repr_train(150, 8)
    probe = ProbeConfig(hidden=128, steps=300, batch_size=128, eval_every=50)
    training = PolicyTraining(
        network=NetworkOptions(head_width=128, encoder_channels=(16, 32, 32),
                               spatial_channels=(16, 32, 32)),
        train=PolicyTrainConfig(steps=200, batch_size=32, counter_examples=32,
                                log_every=25, checkpoint_every=100, eval_every=100),
        sampler=SamplerConfig(samples=256, iterations=3), feature_size=(16, 32),
        periodic_eval_episodes=0, eval_episodes=4, videos=1)
    # sanity checks: BlockPush1 from the GT state and from frames through the spatial
    # encoder, long enough to learn (the BlockPush8 rows above are at chance at this size);
    # the frame rows by the recipe that learns BlockPush8 at CPU scale (results/policies-cpu:
    # the MSE head, one frame, the readout norm, random shifts, a moving average of the
    # weights). With two frames (measured alone, 10 configurations of evaluation seed 1):
    # rgb+gtseg 6/10 at 1000 and 2000 steps, rgb 1-5/10 at 1000-4000, random 1/10; a second
    # frame hands the policy its last action to copy (the copycat shortcut).
    sanity = SanityChecks(
        representations=("state", "rgb+gtseg", "rgb"), env="BlockPush1-v0", episodes=200,
        image_size=(32, 64), demos=200, seeds=(0,),
        training=PolicyTraining(
            network=NetworkOptions(kind="mse", head_width=256, use_effector=True, history=1,
                                   readout_norm=True, spatial_channels=(16, 32, 32),
                                   spatial_strides=(1, 2, 1)),
            train=PolicyTrainConfig(steps=1500, batch_size=32, augment_shift=2, ema=0.99,
                                    log_every=50, checkpoint_every=500),
            sampler=SamplerConfig(samples=256, iterations=3), periodic_eval_episodes=0,
            eval_episodes=10, videos=1),
        state_training=PolicyTraining(
            network=NetworkOptions(head_width=256),
            train=PolicyTrainConfig(steps=2000, batch_size=64, counter_examples=32,
                                    log_every=50, checkpoint_every=1000),
            sampler=SamplerConfig(samples=256, iterations=3), periodic_eval_episodes=0,
            videos=1))
    return Config(
        preset="smoke", jobs=2,
        collect=CollectStage(localization_episodes=40, localization_image_size=(32, 64),
                             policy_episodes=40, policy_image_size=(32, 64)),
        repr=ReprStage(localization_slots=(3, 5, 5), localization_model=size,
                       localization_train=repr_train,
                       localization_slot=SlotRecipe(size=size, train=repr_train),
                       policy_slots=6, policy_model=size,
                       policy_train=repr_train, heldout=0.1),
        localization=LocalizationStage(frame_stride=3, pixel_size=(32, 64), probe=probe,
                                       pixel_probe=replace(probe, batch_size=32)),
        policy=PolicyStage(representations=("rgb", "rgb+gtseg", "slot", "rgb+slot"),
                           demos=(10, 30), seeds=(0,), training=training, sanity=sanity),
        action=ActionStage(network=NetworkOptions(kind="mse", history=1, head_width=128,
                                                  encoder_channels=(16, 32, 32),
                                                  spatial_channels=(16, 32, 32)),
                           train=PolicyTrainConfig(steps=150, batch_size=32, log_every=50,
                                                   checkpoint_every=150)),
        ablation=AblationStage(slots=(3, 6), demos=30, seeds=(0,)))


def cpu() -> Config:
    """The CPU-scale study of results/, hours on 2 cores: localization on 400 episodes of
    96x192 frames, Slot Attention by the CPU recipe of results/slot-cpu (K=8 a 32x32 crop,
    18,000 steps of batch 16, read in tiles through the mixture posterior), the autoencoder
    and MoCo at 48x96 (2000 steps of batch 16); policies by the BlockPush8 pixel recipe of
    results/policies-cpu (64x128 frames, 1000 demonstrations, 2 seeds, the spatial encoder
    under the MSE head on one frame, 20,000 steps of batch 32, 5000 for rgb+gtseg, the
    measured shrinkage gain; rgb, slot then 15,000 steps under IBC's energy head; 200 held-out
    configurations) reading the 8-block localization encoders; the slot-tokens rows (Tables
    IV and V) by the token recipe of results/policies-cpu (20,000 steps of batch 64 under
    the MSE head, 15,000 more under IBC's energy head, the goal track; Table V trains the
    MSE head alone). Table V's frame rows take the frame recipe's network, its moving
    average of the weights and its random shifts (4 pixels on a frame, 2 on a feature map),
    and every row's last weights are scored refitted (per axis, slope and intercept) to 80
    validation episodes kept out of training. Two runs side by side (--jobs 2): two 1-thread Slot
    Attention trainings made 3.3-3.9 steps/s each against 6.7 for one on 2 threads
    (1.0-1.2x); the gain is in what one process cannot spread over 2 cores (rollouts, tiled
    reading) and in independent stages at once."""
    recipe = SlotRecipe(
        size=EncoderSize(image_size=(96, 192), channels=32, decoder_grid=(12, 24),
                         decoder_channels=32, decoder_stride=2),
        train=replace(_repr_train(18_000, 16, eval_frames=64), lr=4e-4, warmup_steps=200),
        implicit=True, training=SlotTraining(train_crop=(32, 32), slot_noise_steps=3000),
        reading=SlotReading(inference="tiled", posterior_sigma=0.2))
    # the frame rows by the one-frame recipes of results/policies-cpu: the spatial encoder
    # (train_policy's default) under the MSE head, one frame, random shifts, a moving average
    # of the weights, the steps lengthened by the gain measured on the training data (there,
    # pooled over 2 seeds x 200 held-out configurations: rgb 46.5%, rgb+gtseg 73.8%); rgb
    # and slot then go on under IBC's energy head from that encoder (rgb 61.3% there, slot
    # 40.5% on seed 0; rgb+gtseg so fell to 42.0% on seed 0)
    frames = PolicyTraining(
        network=NetworkOptions(kind="mse", head_width=256, use_effector=True, history=1,
                               readout_norm=True),
        train=PolicyTrainConfig(steps=20_000, batch_size=32, augment_shift=4, ema=0.999,
                                checkpoint_every=250, eval_every=1000),
        periodic_eval_episodes=20, eval_episodes=200, measure_gain=True)
    # the fine-tunes validate as results/policies-cpu's did (a training is bit-identical
    # under another validation cadence, but best/, which the next stage reads, is not)
    fine_tune = FineTune(steps=15_000, kind="ibc", counter_examples=64, eval_every=5000,
                         periodic_eval_episodes=10)
    # rgb+gtseg: the goal block's GT mask as its own channel, 5000 steps; slot: phi(I)'s
    # 24x48 maps through two unstrided convs, shifted by 2 (a shift of 4 on the frame)
    gtseg = replace(frames, network=replace(frames.network, readout_norm=False,
                                            goal_object=True),
                    train=replace(frames.train, steps=5000))
    rgb = replace(frames, fine_tune=fine_tune, measure_gain=False)
    slot = replace(rgb, network=replace(frames.network, spatial_channels=(64, 64),
                                        spatial_strides=(1, 1)),
                   train=replace(frames.train, augment_shift=2))
    # slot tokens by the recipe of results/policies-cpu (74.0% over 2 seeds x 200 held-out
    # configurations there): the tiles read into 64 segments under the colour gate, positions
    # from the effector, 4 goal-query heads and 2 free ones, a 9x9 glimpse of the frame, the
    # MSE head, then IBC's energy head fine-tuning its encoder, and the goal track in acting
    tokens = PolicyTraining(
        network=NetworkOptions(kind="mse", head_width=256, use_effector=True,
                               use_setpoint=True, history=1, goal_heads=4, free_heads=2,
                               token_width=128, glimpse=9),
        train=PolicyTrainConfig(steps=20_000, batch_size=64, ema=0.999, checkpoint_every=500,
                                eval_every=10_000),
        sampler=SamplerConfig(goal_track=0.04), periodic_eval_episodes=10, eval_episodes=200,
        token_reading=TokenReading(tile_segments=64, tile_merge_colour=0.15,
                                   token_frame="effector"),
        fine_tune=fine_tune)
    return Config(preset="cpu", jobs=2,
                  collect=CollectStage(localization_episodes=400,
                                       localization_image_size=(96, 192)),
                  repr=ReprStage(localization_slots=(8, 8, 8),
                                 localization_train=_repr_train(2000, 16, eval_frames=64),
                                 localization_slot=recipe, policy_encoders="bp8"),
                  localization=LocalizationStage(frame_stride=12),
                  policy=PolicyStage(representations=("rgb", "rgb+gtseg", "slot",
                                                      "slot-tokens"),
                                     demos=(1000,), seeds=(0, 1), training=rgb,
                                     recipes={"rgb+gtseg": gtseg, "slot": slot,
                                              "slot-tokens": tokens}),
                  # Table V with the policy recipes' regularisers: the spatial encoder
                  # without them memorised 50-200 episodes (every frame row 2.6-4.0 cm^2
                  # against the mean predictor's 2.38 up to a quarter of the data), and
                  # the shift alone took ConvMaxpool's RGB + Slot at 1/4 from 2.81 to 2.11
                  # (results/reproduce-cpu/action_variants)
                  action=ActionStage(representations=("rgb", "slot", "rgb+slot",
                                                      "slot-tokens"),
                                     network=replace(frames.network, use_effector=False),
                                     train=PolicyTrainConfig(steps=1500, batch_size=64,
                                                             ema=0.999),
                                     shifts={"rgb": 4, "slot": 2, "rgb+slot": 2},
                                     # the last weights refitted on 80 validation episodes:
                                     # at 1/16 and 1/8 every row's refitted last weights
                                     # err less on them than its refitted early-stopped
                                     # ones (results/reproduce-cpu/partial, 2026-12-24)
                                     validation=0.08, calibrate=True),
                  ablation=AblationStage(slots=(4, 8), seeds=(0,)))


def paper() -> Config:
    """The paper's settings (ANCHORS.md), meant for GPUs."""
    loc = EncoderSize(image_size=(256, 256), channels=64, decoder_grid=(8, 8),
                      decoder_channels=64, decoder_stride=1)
    pol = replace(loc, image_size=(160, 320), decoder_grid=(10, 20))
    loc_train = _repr_train(150_000, 16, warmup_steps=10_000, eval_frames=256,
                            image_every=10_000)
    return Config(
        preset="paper",
        collect=CollectStage(localization_episodes=160_000,
                             localization_image_size=(256, 256), policy_episodes=10_000,
                             policy_image_size=(160, 320)),
        repr=ReprStage(localization_slots=(7, 11, 11), localization_model=loc,
                       localization_train=loc_train,
                       localization_slot=SlotRecipe(size=loc, train=loc_train),
                       policy_slots=16, policy_model=pol,
                       policy_train=_repr_train(500_000, 8, warmup_steps=10_000,
                                                eval_frames=256, image_every=10_000)),
        localization=LocalizationStage(frame_stride=4, pixel_size=(128, 128),
                                       probe=ProbeConfig(steps=4000)),
        # the paper's ConvMaxpool encoder (IBC's), not train_policy's spatial default
        policy=PolicyStage(demos=(1000, 2000, 3000, 10_000), seeds=(0, 1, 2, 3),
                           training=PolicyTraining(
                               network=NetworkOptions(image_encoder="convmaxpool"),
                               train=PolicyTrainConfig(steps=100_000, eval_every=5000),
                               feature_size="frame", periodic_eval_episodes=100,
                               eval_episodes=200, videos=3)),
        action=ActionStage(network=NetworkOptions(kind="mse", history=1,
                                                  image_encoder="convmaxpool"),
                           train=PolicyTrainConfig(steps=20_000)),
        ablation=AblationStage(slots=(4, 8, 12, 16, 20), demos=1000, seeds=(0, 1, 2, 3)))


PRESETS = {"smoke": smoke, "cpu": cpu, "paper": paper, "test": test}


def preset(name: str) -> Config:
    """The named preset; ValueError naming the choices for another name."""
    if name not in PRESETS:
        raise ValueError(f"the preset must be one of {list(PRESETS)}, got {name!r}")
    return PRESETS[name]()


def check(config: Config) -> None:
    """Raise ValueError on settings the stages cannot run with."""
    c = config
    if not c.stages or len(set(c.stages)) != len(c.stages):
        raise ValueError(f"--stages: give each stage at most once, got {list(c.stages)}")
    if c.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0: one per core), got {c.workers}")
    if c.ddp < 0:
        raise ValueError(f"--ddp must be >= 0 (0: one process per CUDA device), got {c.ddp}")
    if c.ddp > 1 and c.executor == "ray":
        raise ValueError(f"--ddp {c.ddp} runs with --executor local; Ray gives each item one "
                         f"device and spreads the items instead")
    if c.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {c.jobs}")
    if c.collect.policy_episodes < max(c.policy.demos + (c.ablation.demos,)):
        raise ValueError(f"--collect.policy-episodes ({c.collect.policy_episodes}) must be at "
                         f"least the largest of --policy.demos {list(c.policy.demos)} and "
                         f"--ablation.demos {c.ablation.demos}")
    for name, values in (("--policy.demos", c.policy.demos), ("--policy.seeds", c.policy.seeds),
                         ("--action.fractions", c.action.fractions),
                         ("--action.seeds", c.action.seeds),
                         ("--ablation.slots", c.ablation.slots),
                         ("--ablation.seeds", c.ablation.seeds)):
        if not values:
            raise ValueError(f"{name}: give at least one value")
    if min(c.policy.demos) < 1 or min(c.ablation.slots) < 1:
        raise ValueError(f"--policy.demos and --ablation.slots must be >= 1, got "
                         f"{list(c.policy.demos)}, {list(c.ablation.slots)}")
    if not all(0 < f <= 1 for f in c.action.fractions):
        raise ValueError(f"--action.fractions must be in (0, 1], got {list(c.action.fractions)}")
    a = c.action
    if not (0 <= a.validation < 1 and 0 < a.heldout < 1 and a.validation + a.heldout < 1):
        raise ValueError(f"--action.validation ({a.validation}) and --action.heldout "
                         f"({a.heldout}) must be fractions that leave episodes to train on")
    if a.select_every < 0 or (a.select_every > 0 or a.calibrate) != (a.validation > 0):
        raise ValueError(f"--action.select-every ({a.select_every}) and --action.calibrate "
                         f"({a.calibrate}) read the --action.validation episodes "
                         f"({a.validation}): give validation with one of them, or none")
    rows = (*c.action.representations, *c.action.references)
    for rep, shift in c.action.shifts.items():
        if rep not in rows or shift < 0:
            raise ValueError(f"--action.shifts: {rep} {shift} must name a row of the stage "
                             f"({', '.join(rows)}) and a shift >= 0")
    if c.ablation.representation not in ("slot", "rgb+slot"):
        raise ValueError(f"--ablation.representation must be slot or rgb+slot, got "
                         f"{c.ablation.representation!r}")
    s = c.policy.sanity
    if s.representations:
        if not s.seeds:
            raise ValueError("--policy.sanity.seeds: give at least one value")
        if not 0 < s.demos <= s.episodes:
            raise ValueError(f"--policy.sanity.demos must be in 1..--policy.sanity.episodes "
                             f"({s.episodes}), got {s.demos}")
    unknown = sorted(set(c.localization.representations) - set(_probe_names()))
    if unknown:
        raise ValueError(f"--localization.representations: unknown {unknown}; choose from "
                         f"{list(_probe_names())}")


def _probe_names() -> tuple[str, ...]:
    from slot_repr.probe_study import REPRESENTATIONS
    return REPRESENTATIONS
