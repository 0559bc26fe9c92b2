"""The six stages: the items each needs (built from the config alone, so a stage finds its
inputs' folders without running them again) and what it keeps of their results."""

from __future__ import annotations

import functools
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ibc_policy import across_seeds
from slots4robots.reproduce import runners
from slots4robots.reproduce.action import action_prediction
from slots4robots.reproduce.cache import Item, item_folder
from slots4robots.reproduce.presets import (
    BLOCK_COUNTS,
    Config,
    EncoderSize,
    FineTune,
    SlotRecipe,
    TokenReading,
    as_dict,
)

POLICY_ENV = "BlockPush8-v0"
ENCODER_KIND = {"slot": "slot", "rgb+slot": "slot", "ae": "ae", "rgb+ae": "ae", "moco": "moco",
                "slot-tokens": "slot"}
"""The encoder each frozen-feature representation reads."""


ADDED_FIELDS = {"augment_shift": 0, "ema": 0.0,
                # NetworkOptions' spatial encoder: runs before it read ConvMaxpool, and the
                # spatial fields at these values did not change what they trained
                "image_encoder": "convmaxpool", "spatial_channels": [32, 64, 64],
                "spatial_strides": [2, 2, 1], "spatial_keypoints": 32, "goal_heads": 4,
                "readout_scale": None, "readout_norm": False,
                # the object-token input
                "tokens": None, "token_width": 128, "aux_mse_weight": 0.0,
                "trunk_layers": 0, "trunk_width": 512, "use_setpoint": False,
                "free_heads": 0, "board_from_image": None, "egocentric": False,
                "action_gain": 1.0, "mixture_components": 5, "action_frame": "setpoint",
                "mixture_choice": "mode", "sticky_ratio": 0.2, "augment_mirror": False,
                "init_encoder": None, "freeze_encoder": False, "action_horizon": 1,
                "replan_every": 1, "ensemble_decay": 0.0, "glimpse": 0,
                # slot_repr: the whole-frame reading and fine-tunes
                "crop_context": False, "read_bf16": False, "init_from": None,
                "tile_stride": None, "distill_from": None, "distill_weight": 1.0,
                "tile_merge_colour": None, "goal_pick_weight": 0.0, "goal_track": None,
                # reproduce's slot-tokens rows
                "token_reading": as_dict(TokenReading()), "measure_gain": False,
                "fine_tune": as_dict(FineTune()), "shifts": {},
                # Table V's early stopping
                "validation": 0.0, "select_every": 0, "calibrate": False}
"""Config fields added after runs were cached, and the values the runs made before they
existed effectively had: a spec leaves a field out at that value, so those runs keep their
keys."""


def settings(value: Any) -> Any:
    """A config as hashed: plain JSON without the device (it does not change a result) and
    without the ADDED_FIELDS at their defaults."""
    if isinstance(value, dict):
        return {k: settings(v) for k, v in value.items() if k != "device"
                and not (k in ADDED_FIELDS and v == ADDED_FIELDS[k])}
    if isinstance(value, list):
        return [settings(v) for v in value]
    return value


@dataclass(frozen=True)
class Unkeyed:
    """A run argument that does not change the run's result (where it runs, with how many
    processes), so it is left out of the item's key."""

    value: Any


@dataclass(frozen=True)
class KeyedAs:
    """A run argument passed as ``value`` and keyed by the spec ``entries`` (an input item's
    folder by the item's key, a config by its hashed form)."""

    value: Any
    entries: dict[str, Any]


def call(name: str, tool: str, run: Callable[..., dict], **arguments: Any) -> Item:
    """The item that calls ``run(folder, **arguments)``, its spec made from the same
    arguments: each under its own name as :func:`settings` hashes it, unless it is
    :class:`Unkeyed` or :class:`KeyedAs` (so no argument reaches a run without being in its
    key or marked as not changing it)."""
    spec: dict[str, Any] = {"tool": tool}
    passed = {}
    for key, value in arguments.items():
        if isinstance(value, Unkeyed):
            value = value.value
        elif isinstance(value, KeyedAs):
            spec.update(value.entries)
            value = value.value
        else:  # an argument added since (ADDED_FIELDS) is left out at its old value
            spec.update(settings({key: as_dict(value)}))
        passed[key] = value
    return Item(name, spec, functools.partial(run, **passed))


@dataclass
class Context:
    """What a stage reads: the config, the run folder, the executor; it records the status
    of every item it asks for."""

    config: Config
    out: Path
    executor: Any
    items: dict[str, str] = field(default_factory=dict)

    def run(self, items: list[Item]) -> list[dict]:
        unique = list({item.key: item for item in items}.values())
        results = dict(zip([i.key for i in unique], self.executor.map(self.out, unique),
                           strict=True))
        for key, (_, status) in results.items():
            self.items[key] = status
        return [results[item.key][0] for item in items]

    def path(self, item: Item, *parts: str) -> Path:
        return item_folder(self.out, item.key).joinpath(*parts)

    def input(self, item: Item | None, part: str, name: str) -> KeyedAs:
        """An item's output folder ``part`` as a run argument, keyed by the item's key under
        ``name`` (None: no item)."""
        return KeyedAs(item and self.path(item, part), {name: item and item.key})


# ----------------------------------------------------------------------------- items
def workers(ctx: Context) -> int:
    """Processes of a collection or an evaluation: --workers, or (0) the cores this job's
    items share (cpus / --jobs)."""
    return ctx.config.workers or max(1, (os.cpu_count() or 1) // ctx.config.jobs)


def ddp_processes(ctx: Context) -> int:
    """Processes each training runs in: --ddp, or (0) one per CUDA device when there are
    several and the job runs on CUDA (one under Ray, which spreads the items instead)."""
    if ctx.config.ddp or ctx.config.executor == "ray":
        return ctx.config.ddp or 1
    import torch

    gpus = torch.cuda.device_count() if ctx.config.device in ("auto", "cuda") else 0
    return gpus if gpus > 1 else 1


def ddp(ctx: Context) -> KeyedAs:
    """A training's processes: under DDP each trains a batch, so the result differs from one
    process's and the key says how many (nothing when it runs in one, as before)."""
    n = ddp_processes(ctx)
    return KeyedAs(n, {"ddp": n} if n > 1 else {})


def dataset(ctx: Context, env: str, episodes: int, size: tuple[int, int]) -> Item:
    """Oracle demonstrations of ``env`` by the collect stage's seed, noise and storage."""
    c = ctx.config.collect
    name = f"data-{env.split('-')[0].lower()}-{size[0]}x{size[1]}-{episodes}"
    return call(name, "collect_demos", runners.collect, root=Unkeyed(ctx.out), env=env,
                episodes=episodes, image_size=tuple(size), seed=c.seed, segmentation=True,
                noise_std=c.noise_std, lossless=c.lossless, workers=Unkeyed(workers(ctx)))


def datasets(ctx: Context) -> dict[str, Item]:
    """The BlockPush1/4/8 datasets (bp1, bp4, bp8) and the policy's (one item when equal)."""
    c = ctx.config.collect
    out = {f"bp{n}": dataset(ctx, f"BlockPush{n}-v0", c.localization_episodes,
                             c.localization_image_size) for n in BLOCK_COUNTS}
    out["policy"] = dataset(ctx, POLICY_ENV, c.policy_episodes, c.policy_image_size)
    return out


def sanity_on(config: Config) -> bool:
    return bool(config.policy.sanity.representations)


def sanity_dataset(ctx: Context) -> Item | None:
    """The sanity checks' dataset (None when they are off): the same item as a collect
    stage dataset of the same env, episodes and frame size."""
    s = ctx.config.policy.sanity
    return dataset(ctx, s.env, s.episodes, s.image_size) if sanity_on(ctx.config) else None


def _model(kind: str, size: EncoderSize, slots: int | None, recipe: SlotRecipe | None = None):
    from slot_repr.autoencoder import AutoencoderConfig
    from slot_repr.moco import MoCoConfig
    from slot_repr.slot_autoencoder import SlotAttentionConfig

    common = {"image_size": tuple(size.image_size), "channels": size.channels}
    if kind == "slot":
        options = {} if recipe is None else {"implicit": recipe.implicit,
                                             "training": recipe.training,
                                             "reading": recipe.reading}
        return SlotAttentionConfig(**common, num_slots=slots, slot_dim=size.slot_dim,
                                   mlp_hidden=size.mlp_hidden,
                                   decoder_grid=tuple(size.decoder_grid),
                                   decoder_channels=size.decoder_channels,
                                   decoder_stride=size.decoder_stride, **options)
    if kind == "ae":
        return AutoencoderConfig(**common, latent_dim=size.latent_dim,
                                 decoder_grid=tuple(size.decoder_grid),
                                 decoder_channels=size.decoder_channels,
                                 decoder_stride=size.decoder_stride)
    return MoCoConfig(**common, queue_size=size.moco_queue)


def encoder(ctx: Context, role: str, kind: str, slots: int | None = None) -> Item:
    """A train_repr.py run of ``kind`` on dataset ``role`` (bp1/bp4/bp8 or policy)."""
    r = ctx.config.repr
    size, train = ((r.policy_model, r.policy_train) if role == "policy"
                   else (r.localization_model, r.localization_train))
    recipe = None
    if kind == "slot" and role != "policy":
        recipe = r.localization_slot
        size, train = recipe.size, recipe.train
    if kind == "slot" and slots is None:
        slots = r.policy_slots if role == "policy" else \
            r.localization_slots[BLOCK_COUNTS.index(int(role[2:]))]
    model = _model(kind, size, slots if kind == "slot" else None, recipe)
    data = datasets(ctx)[role]
    # a Slot Attention config hashed in its flat layout, as the runs before its split
    hashed = settings(as_dict(model.flat_dict() if kind == "slot" else model))
    # named by the data, not the role: the 8-block and the policy dataset may be one item
    name = f"{kind}" + (f"-k{slots}" if kind == "slot" else "") + data.name.removeprefix("data")
    return call(name, "train_repr", runners.train_repr, root=Unkeyed(ctx.out),
                data=ctx.input(data, "data", "data"),
                model=KeyedAs(model, {"model": kind, "model_config": hashed}), train=train,
                heldout=r.heldout, device=Unkeyed(ctx.config.device), ddp=ddp(ctx))


def policy_encoder(ctx: Context, representation: str, slots: int | None = None) -> Item | None:
    """The encoder a policy reading ``representation`` is fed by (None: it reads none)."""
    kind = ENCODER_KIND.get(representation)
    role = "policy" if ctx.config.repr.policy_encoders == "own" else "bp8"
    return None if kind is None else encoder(ctx, role, kind, slots)


def policy(ctx: Context, representation: str, demos: int, seed: int,
           slots: int | None = None) -> Item:
    """Train and evaluate one IBC policy on the policy dataset."""
    data, enc = datasets(ctx)["policy"], policy_encoder(ctx, representation, slots)
    return _policy_item(ctx, f"ibc-{representation.replace('+', '-')}-n{demos}-s{seed}",
                        data, POLICY_ENV, enc, representation, demos, seed,
                        ctx.config.policy.training_of(representation))


def sanity_policy(ctx: Context, representation: str, seed: int) -> Item:
    """Train and evaluate one sanity-check policy on its own task and dataset."""
    s = ctx.config.policy.sanity
    name = (f"sanity-{s.env.split('-')[0].lower()}-{representation.replace('+', '-')}"
            f"-n{s.demos}-s{seed}")
    return _policy_item(ctx, name, sanity_dataset(ctx), s.env, None, representation,
                        s.demos, seed, s.training_of(representation))


def _policy_item(ctx: Context, name: str, data: Item, env: str, enc: Item | None,
                 representation: str, demos: int, seed: int, training) -> Item:
    return call(name, "train_policy+eval_policy", runners.policy, root=Unkeyed(ctx.out),
                data=ctx.input(data, "data", "data"), env=env,
                representation=representation, encoder=ctx.input(enc, "run", "encoder"),
                episodes=demos, training=training, seed=seed, workers=Unkeyed(workers(ctx)),
                device=Unkeyed(ctx.config.device), ddp=ddp(ctx))


def reference(ctx: Context, policy: str, env: str = POLICY_ENV,
              episodes: int | None = None) -> Item:
    """A reference policy (random or oracle) on the held-out configurations of ``env``
    (by default the policies')."""
    if episodes is None:
        episodes = ctx.config.policy.training.eval_episodes
    # the policies' env keeps the name of before (and its key): the others name theirs
    name = f"eval-{policy}-{episodes}" if env == POLICY_ENV else \
        f"eval-{env.split('-')[0].lower()}-{policy}-{episodes}"
    return call(name, "eval_policy", runners.reference, root=Unkeyed(ctx.out), env=env,
                policy=policy, episodes=episodes, seed=0, workers=Unkeyed(workers(ctx)))


def action(ctx: Context, representation: str, fraction: float, seed: int) -> Item:
    a = ctx.config.action
    data, enc = datasets(ctx)["policy"], policy_encoder(ctx, representation)
    network, reading = a.network, TokenReading()
    if representation == "state":  # a reference row: no image options, the goal's entries
        network = replace(network, goal_object=True, goal_film=False, keypoints=False)
    if representation == "slot-tokens":  # the token rows' network and reading, one frame
        t = ctx.config.policy.training_of("slot-tokens")
        network, reading = replace(t.network, kind="mse", history=1), t.token_reading
    name = f"action-{representation.replace('+', '-')}-f{fraction:g}-s{seed}"
    return call(name, "train_policy+mse", action_prediction, root=Unkeyed(ctx.out),
                data=ctx.input(data, "data", "data"), representation=representation,
                encoder=ctx.input(enc, "run", "encoder"), fraction=fraction,
                heldout=a.heldout, validation=a.validation, select_every=a.select_every,
                calibrate=a.calibrate,
                network=network,
                train=replace(a.train, augment_shift=a.shifts.get(representation,
                                                                  a.train.augment_shift)),
                feature_size=ctx.config.policy.training.feature_size, seed=seed,
                device=Unkeyed(ctx.config.device), ddp=ddp(ctx), token_reading=reading)


# ----------------------------------------------------------------------------- stages
def collect(ctx: Context) -> dict:
    items = datasets(ctx)
    if sanity_on(ctx.config):
        items["sanity"] = sanity_dataset(ctx)
    return {"datasets": dict(zip(items, ctx.run(list(items.values())), strict=True))}


def _policy_encoders(ctx: Context) -> list[Item]:
    c = ctx.config
    reps = [*c.policy.representations, *c.action.representations]
    return [e for e in (policy_encoder(ctx, r) for r in reps) if e is not None]


def _ablation_encoders(ctx: Context) -> list[Item]:
    a = ctx.config.ablation
    return [policy_encoder(ctx, a.representation, k) for k in a.slots]


def represent(ctx: Context) -> dict:
    c = ctx.config
    items = {f"bp{n}/{kind}": encoder(ctx, f"bp{n}", kind)
             for n in BLOCK_COUNTS for kind in c.repr.kinds}
    items.update({f"policy/{e.spec['model']}": e for e in _policy_encoders(ctx)})
    items.update({f"ablation/slot-k{k}": e
                  for k, e in zip(c.ablation.slots, _ablation_encoders(ctx), strict=True)})
    # the Slot Attention runs are the long ones: started first, the short ones fill in
    # beside them when items run side by side (--jobs) instead of one running alone at the end
    order = sorted(items.values(), key=lambda item: item.spec["model"] != "slot")
    results = dict(zip([i.key for i in order], ctx.run(order), strict=True))
    results = [results[item.key] for item in items.values()]
    return {"encoders": {name: {**result, "key": item.key}
                         for (name, item), result in zip(items.items(), results, strict=True)}}


def localization(ctx: Context) -> dict:
    c = ctx.config
    data = datasets(ctx)
    roles = [f"bp{n}" for n in BLOCK_COUNTS]
    encoders = {kind: [ctx.path(encoder(ctx, role, kind), "run") if kind in c.repr.kinds
                       else None for role in roles] for kind in ("slot", "ae", "moco")}
    keys = {k: [encoder(ctx, r, k).key if k in c.repr.kinds else None for r in roles]
            for k in encoders}
    item = call("localization", "eval_localization", runners.localization,
                root=Unkeyed(ctx.out),
                data=KeyedAs([ctx.path(data[r], "data") for r in roles],
                             {"data": [data[r].key for r in roles]}),
                encoders=KeyedAs(encoders, {"encoders": keys}), stage=c.localization,
                device=Unkeyed(c.device))
    return ctx.run([item])[0]


def _group(runs: list[dict], key: Callable[[dict], Any]) -> list[tuple[Any, dict]]:
    groups: dict[Any, list[dict]] = defaultdict(list)
    for run in runs:
        groups[key(run)].append(run)
    return [(k, {**across_seeds(v), "training_seeds": [r["seed"] for r in v]})
            for k, v in sorted(groups.items())]


def policies(ctx: Context) -> dict:
    p = ctx.config.policy
    ctx.run([e for e in (policy_encoder(ctx, r) for r in p.representations) if e])  # cached
    # seed-major: two items side by side (--jobs) read different encoders' features, so
    # neither waits on the other's encoding of the dataset (the feature cache's lock)
    runs = ctx.run([policy(ctx, r, n, s) for s in p.seeds for n in p.demos
                    for r in p.representations])
    rows = [{"representation": rep, "demonstrations": n, **stats} for (rep, n), stats
            in _group(runs, lambda r: (r["representation"], r["demonstrations"]))]
    references = ctx.run([reference(ctx, name) for name in p.references])
    result = {"runs": runs, "rows": rows,
              "references": dict(zip(p.references, references, strict=True))}
    if sanity_on(ctx.config):
        result["sanity"] = sanity_checks(ctx)
    return result


def sanity_checks(ctx: Context) -> dict:
    """The sanity-check rows (policies on an easier task) and their references."""
    s = ctx.config.policy.sanity
    runs = ctx.run([sanity_policy(ctx, r, seed) for seed in s.seeds
                    for r in s.representations])
    rows = [{"representation": rep, "demonstrations": s.demos, **stats}
            for rep, stats in _group(runs, lambda r: r["representation"])]
    rows.sort(key=lambda row: s.representations.index(row["representation"]))
    references = ctx.run([reference(ctx, name, s.env, s.training.eval_episodes)
                          for name in s.references])
    return {"env": s.env, "image_encoder": s.training.network.image_encoder,
            "heads": {"frames": s.training.network.kind, "state": s.state_training.network.kind},
            "runs": runs, "rows": rows,
            "references": dict(zip(s.references, references, strict=True))}


def action_prediction_stage(ctx: Context) -> dict:
    a = ctx.config.action
    ctx.run([e for e in (policy_encoder(ctx, r) for r in a.representations) if e])  # cached
    # fraction-major, as the policy stage is seed-major: two items side by side (--jobs)
    # read different encoders, so one does not wait on the other's feature encoding
    runs = ctx.run([action(ctx, r, f, s) for s in a.seeds for f in a.fractions
                    for r in (*a.representations, *a.references)])
    rows = []
    for rep in (*a.representations, *a.references):
        for f in a.fractions:
            mine = [r for r in runs if r["representation"] == rep and r["fraction"] == f]
            row = {"representation": rep, "fraction": f,
                   "mse_cm2": sum(r["mse_cm2"] for r in mine) / len(mine), "seeds": len(mine),
                   "reference": rep in a.references}
            for key in ("final_mse_cm2", "uncalibrated_mse_cm2"):  # the same runs scored so
                if all(key in r for r in mine):
                    row[key] = sum(r[key] for r in mine) / len(mine)
            rows.append(row)
    return {"runs": runs, "rows": rows}


def ablation(ctx: Context) -> dict:
    a = ctx.config.ablation
    encoders = ctx.run(_ablation_encoders(ctx))  # cached (repr)
    runs = ctx.run([policy(ctx, a.representation, a.demos, s, slots=k)
                    for k in a.slots for s in a.seeds])
    for run, (k, _) in zip(runs, [(k, s) for k in a.slots for s in a.seeds], strict=True):
        run["slots"] = k
    rows = [{"slots": k, **stats} for k, stats in _group(runs, lambda r: r["slots"])]
    return {"runs": runs, "rows": rows,
            "encoders": {str(k): e for k, e in zip(a.slots, encoders, strict=True)}}


STAGE_FUNCTIONS: dict[str, Callable[[Context], dict]] = {
    "collect": collect, "repr": represent, "localization": localization,
    "policy": policies, "action": action_prediction_stage, "ablation": ablation}
INPUTS: dict[str, tuple[str, ...]] = {
    "collect": (), "repr": ("collect",), "localization": ("collect", "repr"),
    "policy": ("collect", "repr"), "action": ("collect", "repr"),
    "ablation": ("collect", "repr")}
"""The stages whose outputs each stage reads (they run first)."""


def input_items(ctx: Context, name: str) -> list[Item]:
    """The items of earlier stages a stage reads: their keys (hashes of their specs, which
    hold their own inputs' keys) go into the stage's hash, so a stage reruns when what it
    reads changes, and not when another part of an earlier stage does."""
    c, data = ctx.config, datasets(ctx)
    if name == "collect":
        return []
    if name == "repr":
        return list(data.values())
    if name == "localization":
        return [data[f"bp{n}"] for n in BLOCK_COUNTS] + [
            encoder(ctx, f"bp{n}", kind) for n in BLOCK_COUNTS for kind in c.repr.kinds]
    if name == "ablation":
        return [data["policy"], *_ablation_encoders(ctx)]
    reps = {"policy": c.policy.representations, "action": c.action.representations}[name]
    sanity = [sanity_dataset(ctx)] if name == "policy" and sanity_on(c) else []
    return [data["policy"], *sanity] + [e for e in (policy_encoder(ctx, r) for r in reps) if e]


def stage_settings(config: Config, name: str) -> Any:
    """The part of the config a stage's result depends on (besides its inputs)."""
    c = config
    kinds = sorted({ENCODER_KIND[r] for r in (*c.policy.representations,
                                              *c.action.representations) if r in ENCODER_KIND})
    collect = as_dict(c.collect)
    policy = as_dict(c.policy)
    if sanity_on(c):  # its dataset is collected with the others
        s = c.policy.sanity
        collect["sanity"] = {"env": s.env, "episodes": s.episodes, "image_size": s.image_size}
    else:  # off: left out, so the stages keep the hashes of before it existed
        del policy["sanity"]
    parts = {"collect": collect,
             "repr": {"repr": c.repr, "policy_encoders": kinds,
                      "ablation_encoders": (c.ablation.representation, c.ablation.slots)},
             "localization": c.localization,
             "policy": policy,
             "action": {"action": c.action, "feature_size": c.policy.training.feature_size},
             "ablation": {"ablation": c.ablation,
                          "training": c.policy.training_of(c.ablation.representation)}}[name]
    return settings(as_dict(parts))
