"""A saved policy's evaluation on held-out configurations (tools/eval_policy.py).

The tool's help says what it does; this module is its body, importable: the pipeline
(slots4robots.reproduce) calls ``main`` with an ``Args`` of its own.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import imageio.v2 as imageio
from tqdm import tqdm

from ibc_policy import run_weights, summarise
from ibc_policy.ensemble import PolicyEnsemble
from ibc_policy.evaluation import EpisodeResult, Predictor, episode_record, episode_result
from ibc_policy.files import read_json_object
from ibc_policy.policy import policy_digest
from push_env.collect import evaluation_seed
from push_env.data import open_demos
from push_env.io import write_json_atomic
from push_env.registration import EnvId
from slots4robots.envs import own_env_id
from slots4robots.inputs import (
    ORACLE,
    RANDOM,
    Evaluator,
    check_disjoint,
    load_ensemble,
    load_predictor,
)
from slots4robots.run_lock import run_lock
from slots4robots.superseded import Superseded

if TYPE_CHECKING:
    from slot_repr.wrappers import FrozenFeatures

EPISODES_FILE, RESULTS_FILE, SETTINGS_FILE = "episodes.jsonl", "results.json", "settings.json"


@dataclass(frozen=True)
class Args:
    policy: str
    """A training run folder, a saved policy folder, oracle or random."""
    ensemble: tuple[str, ...] = ()
    """More learned policies (run or policy folders) acting with --policy as one, by the
    mean of their actions; all must read the same observations (keys, frames, encoder)."""
    env: EnvId | None = None
    """Environment id (default: the one the policy learned from, named in its env.json or
    run.json; BlockPush8-v0 for oracle and random)."""
    num_episodes: int = 200
    """Evaluation episodes (initial configurations)."""
    seed: int = 0
    """Evaluation seed: episode i is reset with evaluation_seed(seed, i)."""
    workers: int = 2
    """Env worker processes (1 runs the env in this process)."""
    threads: int = 1
    """torch threads of the policy in this process. One action for a few observations is
    too small to spread, and on a machine another job keeps busy more threads wait on each
    other: an rgb policy took 83 s an episode on the default 2 threads beside two trainings,
    3.2 s on one."""
    out: Path = Path("out/eval")
    """Output folder."""
    videos: int = 3
    """Episodes (the first ones) saved as mp4 videos."""
    sampler: Literal["saved", "dfo", "langevin"] = "saved"
    """Sampler of an implicit policy: as saved, or DFO / Langevin with their defaults."""
    action_gain: float | None = None
    """A factor on a learned policy's actions before the env's box clips them (None: as
    saved, SamplerConfig.action_gain): e.g. ibc_policy.shrinkage_gain of an MSE policy."""
    mixture_choice: Literal["mode", "sticky"] | None = None
    """How a mixture (mdn) policy picks its component (None: as saved; see
    SamplerConfig.mixture_choice)."""
    sticky_ratio: float | None = None
    """sticky: the least probability, as a fraction of the most probable component's, of a
    component kept from the step before (None: as saved)."""
    replan_every: int | None = None
    """A chunk policy (--network.action-horizon H): steps between its plans, 1..H (None: as
    saved; see SamplerConfig.replan_every)."""
    ensemble_decay: float | None = None
    """A chunk policy: the weight of a plan's k-th action is exp(decay * k) (None: as
    saved)."""
    goal_track: float | None = None
    """A token policy's goal heads follow what they attended the step before (the spread of
    the prior, in the tokens' position units: m on the board; SamplerConfig.goal_track;
    None: as saved)."""
    data: Path | None = None
    """Dataset to check the seeds against (default: the one the policy was trained on)."""
    device: str = "auto"
    """Where the policy runs (auto: CUDA when present)."""
    overwrite: bool = False
    """Replace results of other settings in --out."""


COMPARED = ("policy_sha256", "ensemble_sha256", "env", "num_episodes", "seed", "sampler",
            "action_gain", "mixture_choice", "sticky_ratio", "replan_every", "ensemble_decay",
            "goal_track")
"""The settings that decide the results: the policy by what it is, not by the path typed (a
moved folder or a trailing slash is the same evaluation); workers, threads, device and videos do
not."""


def _settings(args: Args) -> dict:
    """The settings saved with an evaluation: :data:`COMPARED`, the policy as typed and the
    weights it was scored with (a run's best/ or final/)."""
    named = args.policy in (ORACLE, RANDOM)
    weights = None if named else run_weights(args.policy)
    return {"policy": args.policy, "weights": None if named else str(weights),
            "policy_sha256": args.policy if named else policy_digest(weights),
            "ensemble": list(args.ensemble) or None,
            "ensemble_sha256": [policy_digest(run_weights(m)) for m in args.ensemble] or None,
            "env": args.env, "num_episodes": args.num_episodes, "seed": args.seed,
            "sampler": args.sampler, "action_gain": args.action_gain,
            "mixture_choice": args.mixture_choice, "sticky_ratio": args.sticky_ratio,
            "replan_every": args.replan_every, "ensemble_decay": args.ensemble_decay,
            "goal_track": args.goal_track, "data": None if args.data is None else str(args.data)}


def _changed(old: dict, new: dict) -> list[str]:
    """The deciding settings that differ (an older settings.json, without the policy's
    sha256, names the policy by its path)."""
    if "policy_sha256" not in old:
        same_policy = Path(str(old.get("policy"))) == Path(new["policy"])
        return ([] if same_policy else ["policy"]) + [
            k for k in COMPARED[1:] if old.get(k) != new[k]]
    return [k for k in COMPARED if old.get(k) != new[k]]


def _prepare(args: Args, settings: dict) -> tuple[dict[int, dict], Superseded]:
    """The episodes already done in --out (after the settings rule), and the evaluation of
    other settings there that the first new episode replaces (--overwrite: slots4robots.
    superseded)."""
    settings_path = args.out / SETTINGS_FILE
    if settings_path.is_file():
        old = read_json_object(settings_path)
        changed = _changed(old, settings)
        if changed == ["num_episodes"] and isinstance(old.get("num_episodes"), int) and \
                settings["num_episodes"] > old["num_episodes"]:
            changed = []  # more episodes: the same evaluation extended (its seeds a prefix)
        if changed and not args.overwrite:
            raise ValueError(f"{args.out} holds an evaluation with other settings "
                             f"({', '.join(changed)}); use another --out or --overwrite")
        if changed:
            return {}, Superseded(args.out / name for name in (
                EPISODES_FILE, RESULTS_FILE, SETTINGS_FILE, "videos"))
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(settings_path, settings, indent=1)
    done: dict[int, dict] = {}
    path = args.out / EPISODES_FILE
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
                done[record["index"]] = record
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # the line a kill cut short: that episode runs again
    return done, Superseded()


def _training_seeds(args: Args, policy: str):
    """The demonstrations' seeds of ``policy``: --data, or the dataset its run names when it
    is on this machine (a committed policy travels without its data)."""
    if args.data is not None:
        return open_demos(args.data).episode_seeds
    for folder in (Path(policy), Path(policy).parent):
        run = folder / "run.json"
        if policy not in (ORACLE, RANDOM) and run.is_file():
            path = read_json_object(run).get("dataset", {}).get("path")
            if path is not None and Path(path).is_dir():
                return open_demos(path).episode_seeds
    return None


def _own_env(policy: str) -> str:
    if policy in (ORACLE, RANDOM):
        return "BlockPush8-v0"
    return own_env_id(policy, "pass --env")


def main(args: Args) -> dict:
    if args.action_gain is not None and not args.action_gain > 0:
        raise ValueError(f"--action-gain must be > 0, got {args.action_gain}")
    if args.goal_track is not None and not args.goal_track > 0:
        raise ValueError(f"--goal-track must be > 0, got {args.goal_track}")
    if args.num_episodes < 1 or args.workers < 1 or args.videos < 0 or args.threads < 1:
        raise ValueError(f"need --num-episodes >= 1, --workers >= 1, --videos >= 0, "
                         f"--threads >= 1; got {args.num_episodes}, {args.workers}, "
                         f"{args.videos}, {args.threads}")
    if args.env is None:
        args = replace(args, env=_own_env(args.policy))
    import torch  # here: --help and bad arguments answer before torch loads

    torch.set_num_threads(args.threads)
    sampler = None
    if args.sampler != "saved":
        from ibc_policy import SamplerConfig
        sampler = replace(SamplerConfig(), method=args.sampler)
    if args.ensemble:
        predictor, keys, size, oracle, features = load_ensemble(
            [args.policy, *args.ensemble], args.device, sampler)
    else:
        predictor, keys, size, oracle, features = load_predictor(args.policy, args.device,
                                                                 sampler)
    if args.action_gain is not None:
        if isinstance(predictor, PolicyEnsemble):
            predictor.set_action_gain(args.action_gain)
        elif hasattr(predictor, "sampler"):
            predictor.sampler = replace(predictor.sampler, action_gain=args.action_gain)
        else:
            raise ValueError(f"--action-gain scales a learned policy's actions, not "
                             f"{args.policy}'s")
    choice = {k: v for k, v in (("mixture_choice", args.mixture_choice),
                                ("sticky_ratio", args.sticky_ratio)) if v is not None}
    if choice:
        if getattr(predictor, "kind", None) != "mdn":
            raise ValueError(f"--mixture-choice and --sticky-ratio set how a mixture (mdn) "
                             f"policy acts; {args.policy} is not one")
        predictor.sampler = replace(predictor.sampler, **choice)
    chunking = {k: v for k, v in (("replan_every", args.replan_every),
                                  ("ensemble_decay", args.ensemble_decay)) if v is not None}
    if chunking:
        horizon = getattr(getattr(predictor, "config", None), "action_horizon", 1)
        if horizon == 1:
            raise ValueError(f"--replan-every and --ensemble-decay set how a chunk policy "
                             f"(action_horizon > 1) acts; {args.policy} is not one")
        if chunking.get("replan_every", 1) > horizon:
            raise ValueError(f"--replan-every {chunking['replan_every']} is longer than "
                             f"{args.policy}'s chunk of {horizon} actions")
        predictor.sampler = replace(predictor.sampler, **chunking)
    if args.goal_track is not None:
        if getattr(getattr(predictor, "config", None), "tokens", None) is None:
            raise ValueError(f"--goal-track sets how a token policy's goal heads follow the "
                             f"goal; {args.policy} reads no tokens")
        predictor.sampler = replace(predictor.sampler, goal_track=args.goal_track)
    seeds = [evaluation_seed(args.seed, i) for i in range(args.num_episodes)]
    for policy in (args.policy, *args.ensemble):
        check_disjoint(seeds, _training_seeds(args, policy))
    settings = _settings(args)
    with run_lock(args.out, "eval_policy"):
        return _evaluate(args, predictor, keys, size, oracle, features, seeds, settings)


def _evaluate(args: Args, predictor: Predictor, keys: tuple[str, ...], size: tuple[int, int],
              oracle: bool, features: FrozenFeatures | None, seeds: list[int], settings: dict
              ) -> dict:
    """Run the episodes --out does not hold yet, then summarise them all."""
    done, superseded = _prepare(args, settings)
    todo = [i for i in range(args.num_episodes) if i not in done]
    with contextlib.ExitStack() as files:
        # closed on the way out of an interrupt too: the tool's error line starts a line
        bar = files.enter_context(tqdm(total=args.num_episodes, initial=len(done),
                                       desc=f"{args.policy} on {args.env}", unit="ep"))
        log = None

        def finished(result: EpisodeResult) -> None:
            nonlocal log
            if superseded:  # the first new episode is in hand: the old evaluation goes
                superseded.remove()
                write_json_atomic(args.out / SETTINGS_FILE, settings, indent=1)
            if log is None:
                (args.out / "videos").mkdir(exist_ok=True)
                log = files.enter_context(open(args.out / EPISODES_FILE, "a"))
            index = todo[result.index]
            record = {**episode_record(result), "index": index}
            if result.frames:
                imageio.mimsave(args.out / "videos" / f"episode_{index:03d}.mp4",
                                result.frames, fps=10, macro_block_size=1)
            log.write(json.dumps(record) + "\n")
            log.flush()
            os.fsync(log.fileno())
            done[index] = record
            bar.update(1)
            bar.set_postfix(success=f"{sum(r['success'] for r in done.values()) / len(done):.1%}")

        if todo:
            with Evaluator(args.env, size, keys, oracle, min(args.workers, len(todo)),
                           features) as evaluator:
                record = sum(i < args.videos for i in todo)
                evaluator(predictor, [seeds[i] for i in todo], record=record,
                          on_episode=finished)
    episodes = [episode_result(r) for r in done.values()]
    summary = {**summarise(episodes), "settings": settings}
    write_json_atomic(args.out / RESULTS_FILE, summary, indent=1)
    low, high = summary["success_rate_ci95"]
    weights = f" ({settings['weights']})" if settings["weights"] else ""
    if args.ensemble:
        weights += f" with {', '.join(args.ensemble)}"
    print(f"{args.policy}{weights} on {args.env}: success {summary['success_rate']:.1%} "
          f"({summary['successes']}/{summary['num_episodes']}, 95% CI {low:.1%}-{high:.1%}), "
          f"mean length {summary['mean_length']:.1f} steps -> {args.out / RESULTS_FILE}")
    if summary.get("failures"):
        print("failures: " + ", ".join(f"{k} {v}" for k, v in summary["failures"].items()))
    return summary
