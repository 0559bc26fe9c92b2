"""A rough CPU cost of a preset, from rates measured on this project's 2-core machine kind.

Rates (results/*/README.md, ANCHORS.md): collection 0.46 s a BlockPush8 episode at 64x128
(0.17 s for BlockPush1) with rendering about two thirds of a step; the official Slot
Attention at 128x128, batch 8: 8.7 s an Adam step; pixel IBC at 64x128, batch 32, head 256:
0.28 s a step; rollouts about 23 env steps/s at 180x320. Costs are scaled linearly with
pixels x batch and quadratically with the encoders' channels (the official model has 64);
they are orders of magnitude, not predictions (the cpu preset's tiled Slot Attention steps
measured 0.15 s on 2 threads against 0.27 s estimated).
"""

from __future__ import annotations

from slots4robots.reproduce.presets import BLOCK_COUNTS, Config

EPISODE_S = {1: 0.17, 4: 0.3, 8: 0.46}  # at 64x128
SLOT_STEP_S_PER_PIXEL_IMAGE = 8.7 / (128 * 128 * 8)
OFFICIAL_CHANNELS = 64
IBC_STEP_S_PER_PIXEL_SAMPLE = 0.28 / (64 * 128 * 32)
# the one-frame MSE recipe of results/policies-cpu: 5.4 steps/s (median) at batch 32, one
# thread beside another run (phi(I) maps through unstrided convs: 2.8)
MSE_STEP_S_PER_PIXEL_SAMPLE = 0.19 / (64 * 128 * 32)
ROLLOUT_STEPS_PER_S = 23.0
STEPS_PER_EPISODE = 100  # a rough mean of a policy's episode (200 when it fails)
FRAMES_PER_DEMO = {1: 30, 4: 35, 8: 48}  # the oracle's episodes, measured on data/
DATASET_BYTES_PER_PIXEL = 0.3  # JPEG frames and GT ids on disk, measured on data/
FEATURE_BYTES = 2  # float16 feature caches
TOKEN_STEP_S = 0.05  # a slot-tokens MSE step at batch 64 on one thread (results/policies-cpu)
TOKEN_IBC_STEP_S = 0.1  # an energy-head step on tokens, batch 64 x 64 counter-examples
TOKEN_READ_S = 0.034  # a frame read into tokens on one core: 46,559 frames in 13 min on 2
TOKEN_WIDTH = 68  # a token's float16 entries (the 64-d slot, centroid, area, mask; measured)


def _pixels(size) -> int:
    return int(size[0]) * int(size[1])


def _width(size) -> float:
    """Convolution cost against the official model's 64 channels (quadratic in width)."""
    return (size.channels / OFFICIAL_CHANNELS) ** 2


def _episode_s(blocks: int, size) -> float:
    return EPISODE_S[blocks] * (1 / 3 + 2 / 3 * _pixels(size) / (64 * 128))


def estimate(config: Config) -> list[tuple[str, str, float]]:
    """(stage, what, CPU hours) rows."""
    c, r, p = config.collect, config.repr, config.policy
    collect_s = sum(c.localization_episodes * _episode_s(n, c.localization_image_size)
                    for n in BLOCK_COUNTS)
    collect_s += c.policy_episodes * _episode_s(8, c.policy_image_size)
    loc_step = SLOT_STEP_S_PER_PIXEL_IMAGE * _pixels(r.localization_model.image_size) * \
        r.localization_train.batch_size * _width(r.localization_model)
    pol_step = SLOT_STEP_S_PER_PIXEL_IMAGE * _pixels(r.policy_model.image_size) * \
        r.policy_train.batch_size * _width(r.policy_model)
    recipe = r.localization_slot  # the Slot Attention models may have their own sizes
    slot_train = recipe.train
    slot_step = SLOT_STEP_S_PER_PIXEL_IMAGE * slot_train.batch_size * _pixels(
        recipe.training.train_crop or recipe.size.image_size) * _width(recipe.size)
    others = len([k for k in r.kinds if k != "slot"])
    repr_s = loc_step * r.localization_train.steps * len(BLOCK_COUNTS) * others
    if "slot" in r.kinds:
        repr_s += slot_step * slot_train.steps * len(BLOCK_COUNTS)
    if r.policy_encoders == "own":
        repr_s += pol_step * r.policy_train.steps * (2 + len(config.ablation.slots))
    else:  # the ablation's K other than the 8-block model's are trained by its recipe
        ks = set(config.ablation.slots) - {r.localization_slots[-1]}
        repr_s += slot_step * slot_train.steps * len(ks)
    t = p.training
    runs = len(p.representations) * len(p.demos) * len(p.seeds)
    ablation_runs = len(config.ablation.slots) * len(config.ablation.seeds)
    policy_s = len(p.demos) * len(p.seeds) * sum(
        _policy_run_s(p.training_of(r), r, c.policy_image_size) for r in p.representations)
    if "slot-tokens" in (*p.representations, *config.action.representations):
        # the dataset read into tokens once (the feature cache), and every rollout frame
        policy_s += c.policy_episodes * FRAMES_PER_DEMO[8] * TOKEN_READ_S
    s = p.sanity  # sanity checks: their dataset, trainings and rollouts (references too)
    if s.representations:
        collect_s += s.episodes * _episode_s(1, s.image_size)
        st = s.training
        policy_s += len(s.representations) * len(s.seeds) * (
            IBC_STEP_S_PER_PIXEL_SAMPLE * _pixels(s.image_size) * st.train.batch_size *
            st.train.steps) + (len(s.representations) * len(s.seeds) + len(s.references)) * \
            st.eval_episodes * STEPS_PER_EPISODE / ROLLOUT_STEPS_PER_S
    action_runs = len(config.action.representations) * len(config.action.fractions) * \
        len(config.action.seeds)
    return [
        ("collect", f"{3 * c.localization_episodes + c.policy_episodes} episodes",
         collect_s / 3600),
        ("repr", f"a step {slot_step:.2g} s (Slot Attention), {loc_step:.2g} s (others); "
         f"{slot_train.steps} and {r.localization_train.steps} steps a model", repr_s / 3600),
        ("policy", f"{runs} runs (rows without their own recipe: {t.train.steps} steps, "
         f"{_step_s(t.network.kind, t.train.batch_size, c.policy_image_size):.2f} s a step) "
         f"+ {t.eval_episodes} rollouts each", policy_s / 3600),
        ("action", f"{action_runs} MSE runs", action_runs * config.action.train.steps *
         _step_s(config.action.network.kind, config.action.train.batch_size,
                 c.policy_image_size) / 3600),
        ("ablation", f"{ablation_runs} policy runs", ablation_runs * _policy_run_s(
            p.training_of(config.ablation.representation), config.ablation.representation,
            c.policy_image_size) / 3600),
    ]


def _step_s(kind: str, batch_size: int, image_size) -> float:
    """A training step of a frame (or feature-map) row on one thread."""
    rate = MSE_STEP_S_PER_PIXEL_SAMPLE if kind == "mse" else IBC_STEP_S_PER_PIXEL_SAMPLE
    return rate * _pixels(image_size) * batch_size


def _policy_run_s(training, representation: str, image_size) -> float:
    """One row's training (and fine-tune) and held-out rollouts."""
    if representation == "slot-tokens":
        step = TOKEN_STEP_S * training.train.batch_size / 64
        fine_step = TOKEN_IBC_STEP_S
    else:
        width = max(1.0, training.network.head_width / 256)
        step = _step_s(training.network.kind, training.train.batch_size, image_size) * width
        fine_step = _step_s(training.fine_tune.kind, training.train.batch_size,
                            image_size) * width
    return (step * training.train.steps + fine_step * training.fine_tune.steps
            + training.eval_episodes * STEPS_PER_EPISODE / ROLLOUT_STEPS_PER_S)


def disk(config: Config) -> list[tuple[str, str, float]]:
    """(what, how, GB) rows of the disk a preset fills: the datasets, the frame files that
    representation training reads (uncompressed, at each model's size) and the policies'
    frozen-feature caches."""
    c, r, p = config.collect, config.repr, config.policy
    loc_frames = sum(c.localization_episodes * FRAMES_PER_DEMO[n] for n in BLOCK_COUNTS)
    policy_frames = c.policy_episodes * FRAMES_PER_DEMO[8]
    datasets = DATASET_BYTES_PER_PIXEL * (loc_frames * _pixels(c.localization_image_size)
                                          + policy_frames * _pixels(c.policy_image_size))
    frame_files = 3 * (loc_frames * _pixels(r.localization_model.image_size)
                       + policy_frames * _pixels(r.policy_model.image_size))
    size = p.training.feature_size
    if size == "frame":
        size = c.policy_image_size
    elif size == "native":
        size = r.policy_model.decoder_grid  # a lower bound: the encoder's map is larger
    frozen = [x for x in p.representations if x not in ("rgb", "rgb+gtseg", "slot-tokens")]
    features = len(frozen) * policy_frames * _pixels(size) * r.policy_model.channels * \
        FEATURE_BYTES
    reading = p.training_of("slot-tokens").token_reading
    tokens = policy_frames * (reading.tile_segments or 32) * TOKEN_WIDTH * FEATURE_BYTES \
        if "slot-tokens" in p.representations else 0
    return [
        ("datasets", f"{loc_frames + policy_frames:,} frames as JPEG", datasets / 1e9),
        ("frame files", "the frames representation training reads, raw", frame_files / 1e9),
        ("features", f"{len(frozen)} float16 caches of {size[0]}x{size[1]} maps", features / 1e9),
        *([("tokens", "the slot-tokens cache", tokens / 1e9)] if tokens else []),
    ]


def describe(config: Config) -> str:
    rows = estimate(config)
    lines = [f"Rough cost of the {config.preset} preset on this CPU (no CUDA found):"]
    lines += [f"  {stage:11s} {hours:12,.1f} h  {what}" for stage, what, hours in rows]
    lines.append(f"  {'total':11s} {sum(h for *_, h in rows):12,.1f} h")
    space = disk(config)
    lines.append("and the disk it fills:")
    lines += [f"  {what:11s} {gb:12,.1f} GB {how}" for what, how, gb in space]
    lines.append(f"  {'total':11s} {sum(gb for *_, gb in space):12,.1f} GB")
    return "\n".join(lines)
