"""What one item does: a call of an existing tool's main with its dataclass Args, resuming.

Each function takes the item's folder first and returns the JSON result the stages read;
paths in a result are relative to the run folder (``root``), so a moved run folder still
reports. The tools are imported inside the functions: a Ray worker imports what it runs.
"""

from __future__ import annotations

import importlib
import json
import os
import uuid
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from slots4robots.reproduce.cache import relative

SUMMARY_KEYS = ("num_episodes", "successes", "success_rate", "success_rate_ci95",
                "mean_length")
"""What an item keeps of an evaluation's summary (eval_policy.py's results.json)."""


def collect(folder: Path, root: Path, env: str, episodes: int, image_size: tuple[int, int],
            seed: int, segmentation: bool, noise_std: float, lossless: bool, workers: int
            ) -> dict[str, Any]:
    from push_env.collect import CollectConfig
    from slots4robots.jobs import collect_demos

    status = collect_demos.main(CollectConfig(
        env=env, num_episodes=episodes, out=folder / "data", image_size=tuple(image_size),
        workers=workers, seed=seed, segmentation=segmentation, noise_std=noise_std,
        lossless=lossless))
    return {"path": relative(folder / "data", root), "env": env, "episodes": status.episodes,
            "attempts": status.attempts, "failures": status.failures,
            "oracle_success_rate": status.success_rate}


def train_repr(folder: Path, root: Path, data: Path, model, train, heldout: float,
               device: str, ddp: int = 1) -> dict[str, Any]:
    from slots4robots.jobs import train_repr as tool

    run = folder / "run"
    processes = call_tool("train_repr", tool.Args(
        data=data, model=model, out=run, heldout=heldout, resume=True,
        train=replace(train, device=device)), ddp)
    masks = sorted(run.glob("masks_*.png"))
    metrics = _metrics(run / "metrics.jsonl")
    evals = [m for m in metrics if any(k.startswith("eval/") for k in m)]
    return {"run": relative(run, root), "masks": relative(masks[-1], root) if masks else None,
            "final_eval": evals[-1] if evals else None, "training_processes": processes}


def localization(folder: Path, root: Path, data: list[Path], encoders: dict[str, list],
                 stage, device: str) -> dict[str, Any]:
    from slots4robots.jobs import eval_localization as tool

    study = folder / "study"
    results = tool.main(tool.Args(
        data=tuple(data), out=study, **{k: tuple(str(p) if p else "-" for p in v)
                                        for k, v in encoders.items()},
        only=tuple(stage.representations), frame_stride=stage.frame_stride,
        val_fraction=stage.val_fraction, test_fraction=stage.test_fraction,
        pixel_size=tuple(stage.pixel_size), probe=stage.probe, pixel_probe=stage.pixel_probe,
        device=device))
    pck = {n: {name: record["pck"] for name, record in entry["representations"].items()}
           for n, entry in results["datasets"].items()}
    return {"pck": pck, "plot": relative(study / "pck_vs_blocks.png", root),
            "tables": relative(study / "tables.md", root)}


def policy(folder: Path, root: Path, data: Path, env: str, representation: str,
           encoder: Path | None, episodes: int, training, seed: int, workers: int,
           device: str, ddp: int = 1) -> dict[str, Any]:
    """Train one IBC policy (train_policy.py; with ``training.fine_tune``, then on under
    another head from the first run's encoder), then evaluate it on held-out configurations
    (eval_policy.py, evaluation seed 0; the periodic evaluations use seed 1), with its steps
    lengthened by the gain measured on its training demonstrations when ``training`` says so
    (shrinkage_gain.py)."""
    from slots4robots.jobs import train_policy

    t = training
    train_dir = folder / "train"

    def train_run(out: Path, network, train, validations: int) -> int:
        return call_tool("train_policy", train_policy.Args(
            data=data, out=out, representation=representation, encoder=encoder,
            feature_size=t.feature_size, num_episodes=episodes, network=network,
            train=replace(train, seed=seed, device=device,
                          eval_every=train.eval_every if validations else 0),
            sampler=t.sampler, eval_episodes=validations, eval_seed=1,
            eval_workers=workers, resume=True, encode_workers=workers,
            **asdict(t.token_reading)), ddp)  # train_policy's options of the same names

    processes = train_run(train_dir, t.network, t.train, t.periodic_eval_episodes)
    acting = train_dir
    if t.fine_tune.steps:  # train on under another head, the encoder from the first run
        ft, acting = t.fine_tune, folder / "fine-tune"
        processes = train_run(acting, replace(t.network, kind=ft.kind), replace(
            t.train, steps=ft.steps, counter_examples=ft.counter_examples,
            init_encoder=str(train_dir),
            eval_every=t.train.eval_every if ft.eval_every is None else ft.eval_every),
            t.periodic_eval_episodes if ft.periodic_eval_episodes is None
            else ft.periodic_eval_episodes)
    return evaluate_policy(folder, acting, root=root, env=env, representation=representation,
                           episodes=episodes, training=training, seed=seed, workers=workers,
                           device=device, processes=processes)


def evaluate_policy(folder: Path, acting: Path, root: Path, env: str, representation: str,
                    episodes: int, training, seed: int, workers: int, device: str,
                    processes: int = 1, **_: Any) -> dict[str, Any]:
    """The second half of :func:`policy`: the trained run ``acting`` (its gain measured when
    ``training`` says so) evaluated on held-out configurations, and the item's result. Takes
    :func:`policy`'s keywords (those it does not read are ignored)."""
    from slots4robots.jobs import eval_policy, shrinkage_gain

    eval_dir = folder / "eval"
    gain = shrinkage_gain.main(shrinkage_gain.Args(
        policy=acting, out=folder / "shrinkage-gain.json")) if training.measure_gain else None
    summary = eval_policy.main(eval_policy.Args(
        policy=str(acting), env=env, num_episodes=training.eval_episodes, seed=0,
        workers=workers, out=eval_dir, videos=training.videos, device=device,
        action_gain=gain))
    curve = [(m["step"], m["eval/success_rate"]) for m in _metrics(acting / "metrics.jsonl")
             if "eval/success_rate" in m]
    videos = sorted((eval_dir / "videos").glob("*.mp4"))
    return {"representation": representation, "demonstrations": episodes, "seed": seed,
            "eval": relative(eval_dir, root), **{k: summary[k] for k in SUMMARY_KEYS},
            "validation_curve": curve, "videos": [relative(v, root) for v in videos],
            "training_processes": processes, **({} if gain is None else {"action_gain": gain})}


def reference(folder: Path, root: Path, env: str, policy: str, episodes: int, seed: int,
              workers: int) -> dict[str, Any]:
    """A reference policy (random or oracle) on the configurations of evaluation ``seed``
    (eval_policy.py; the policies are scored on seed 0's)."""
    from slots4robots.jobs import eval_policy

    eval_dir = folder / "eval"
    summary = eval_policy.main(eval_policy.Args(
        policy=policy, env=env, num_episodes=episodes, seed=seed, workers=workers, out=eval_dir,
        videos=0))
    return {"policy": policy, "eval": relative(eval_dir, root),
            **{k: summary[k] for k in SUMMARY_KEYS}}


def call_tool(tool: str, args, ddp: int = 1) -> int:
    """``tool.main(args)`` in this process, or in ``ddp`` processes under DDP as torchrun
    would start them (a local rendezvous on a free port; rank 0 writes, every rank trains
    on batches of its own); returns the number of processes that trained."""
    if ddp <= 1:
        _tool_main(tool, args)
        return 1
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    launch = LaunchConfig(min_nodes=1, max_nodes=1, nproc_per_node=ddp, run_id=uuid.uuid4().hex,
                          rdzv_backend="c10d", rdzv_endpoint="localhost:0", max_restarts=0,
                          monitor_interval=0.5)
    try:
        ranks = elastic_launch(launch, _tool_main)(tool, args)
    except ChildFailedError as e:
        raise RuntimeError(f"{tool} under DDP ({ddp} processes) failed: "
                           f"{e.format_msg().strip()}") from None
    return len(ranks)


def _tool_main(tool: str, args) -> int:
    """One process's run of a tool (module level: the DDP launcher spawns it by name)."""
    importlib.import_module(f"slots4robots.jobs.{tool}").main(args)
    return int(os.environ.get("RANK", 0))


def _metrics(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    lines = []
    for line in path.read_text().splitlines():
        try:
            lines.append(json.loads(line))
        except ValueError:
            continue
    return lines
