"""Give the rerun (`uv run tools/reproduce.py cpu`) the runs of results/policies-cpu that it
trains again bit for bit, instead of training them a second time (2-3 CPU hours each), and
evaluate them as the job does.

The job's rgb and rgb+gtseg seed-1 items are the same train_policy calls as two committed runs
of results/policies-cpu: on this machine kind the job's own training of each logged the same
numbers at every step it reached before a session ended (to step 6000 and 4800: the copies
then in results/in-progress/reproduce-*, kept in each item as job-training-so-far.jsonl), as
its seed-0 items did to their end. Run once, 2026-12-25; a rerun finds the items done. This
script checks that again (the settings, the dataset's episode checksums and those curves),
then copies the committed runs' weights and records into the item's folder (train/,
fine-tune/), runs the item's own second half (reproduce.runners.evaluate_policy: the gain where the
recipe measures one, the 200 held-out configurations of evaluation seed 0), compares that
evaluation with the committed one episode by episode and writes the item's done marker, with
`adopted_from` in it.

    uv run python results/reproduce-cpu/adopt_runs.py     # after the job's collect stage
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

from push_env.io import write_json_atomic
from slots4robots.reproduce import cache, runners, stages
from slots4robots.reproduce.presets import cpu

RUN = Path("runs/reproduce-cpu")
COMMITTED = Path("results/policies-cpu/bp8")
PREFIX = Path("results/in-progress")
ADOPTED = {  # (representation, seed): first phase, fine-tune phase, the job's training so far
    ("rgb", 1): ("mse-ema-rgb-h1-norm-n1000-s1", "mse-ema-rgb-h1-norm-ibc-ft-n1000-s1",
                 "reproduce-ibc-rgb-n1000-s1"),
    ("rgb+gtseg", 1): ("mse-ema-rgb-gtseg-h1-n1000-s1", None,
                       "reproduce-ibc-rgb-gtseg-n1000-s1")}
NOT_TRAINING = {"checkpoint_every", "log_every", "device", "init_encoder"}
"""Fields that do not change what a run computes (the encoder a fine-tune starts from is
checked by the phase before it)."""


def _logged(path: Path) -> dict:
    return {(m["step"], k): v for m in map(json.loads, path.read_text().splitlines())
            for k, v in m.items() if k != "step" and not k.startswith("perf/")}


def _check_settings(run: Path, network, train, sampler) -> None:
    record = json.loads((run / "run.json").read_text())
    expected = json.loads(json.dumps(  # as JSON: tuples are lists there
        {"policy": asdict(network), "train": asdict(train), "sampler": asdict(sampler)}))
    for part, fields in expected.items():
        differ = {k: (v, record[part][k]) for k, v in fields.items()
                  if k in record[part] and k not in NOT_TRAINING and v != record[part][k]}
        if differ:
            raise SystemExit(f"error: {run}: {part} settings differ from the job's: {differ}")


def _check_curve(prefix: Path, run: Path) -> int:
    ours, theirs = _logged(prefix / "metrics.jsonl"), _logged(run / "metrics.jsonl")
    common = set(ours) & set(theirs)
    differ = sorted(k for k in common if ours[k] != theirs[k])
    if differ or not common:
        raise SystemExit(f"error: the job's training ({prefix}) and {run} differ at "
                         f"{differ[:3] or 'every step (nothing in common)'}")
    return max(step for step, _ in common)


def _checksums(data: Path) -> list:
    return json.loads((data / "collection.json").read_text())["episode_checksums"]


def adopt(ctx: stages.Context, representation: str, seed: int) -> None:
    item = stages.policy(ctx, representation, 1000, seed)
    if cache.cached_result(RUN, item) is not None:
        print(f"{item.key}: done already")
        return
    first, fine_tune, prefix = ADOPTED[(representation, seed)]
    kw, start = item.run.keywords, time.perf_counter()
    t = kw["training"]
    data = kw["data"]
    named = Path(json.loads((COMMITTED / first / "run.json").read_text())["dataset"]["path"])
    if _checksums(named)[:kw["episodes"]] != _checksums(data)[:kw["episodes"]]:
        raise SystemExit(f"error: {named} (what {first} trained on) is not the job's {data}")
    train = replace(t.train, seed=seed)
    phases = [(first, "train", t.network, train)]  # as runners.policy trains them
    if fine_tune:
        ft = t.fine_tune
        phases.append((fine_tune, "fine-tune", replace(t.network, kind=ft.kind), replace(
            train, steps=ft.steps, counter_examples=ft.counter_examples,
            eval_every=train.eval_every if ft.eval_every is None else ft.eval_every)))
    folder = cache.item_folder(RUN, item.key)
    for name, part, net, tr in phases:
        _check_settings(COMMITTED / name, net, tr, t.sampler)
        shutil.rmtree(folder / part, ignore_errors=True)  # a run the job began: replaced
        (folder / part).mkdir(parents=True)
        shutil.copytree(COMMITTED / name / "best", folder / part / "best")
        for f in ("metrics.jsonl", "run.json"):
            shutil.copy(COMMITTED / name / f, folder / part / f)
    last = _check_curve(PREFIX / prefix, COMMITTED / first)
    shutil.copy(PREFIX / prefix / "metrics.jsonl", folder / "job-training-so-far.jsonl")
    acting = folder / phases[-1][1]
    result = runners.evaluate_policy(folder, acting, **kw)
    committed = json.loads((COMMITTED / phases[-1][0] / (
        "eval-shrinkage-gain.json" if t.measure_gain else "eval.json")).read_text())
    theirs = [e["success"] for e in committed["episodes"]]
    ours = [e["success"] for e in
            map(json.loads, (folder / "eval" / "episodes.jsonl").read_text().splitlines())]
    same = sum(a == b for a, b in zip(ours, theirs, strict=True))
    write_json_atomic(folder / cache.ITEM_FILE, {
        "key": item.key, "hash": item.hash, "spec": item.spec, "result": result,
        "wall_s": time.perf_counter() - start,
        "adopted_from": {"runs": [str(COMMITTED / p[0]) for p in phases],
                         "job_curve_equal_to_step": last,
                         "episodes_as_committed": f"{same}/{len(theirs)}"}}, indent=1)
    print(f"{item.key}: adopted from {[p[0] for p in phases]}; the job's curve equal to step "
          f"{last}; {result['successes']}/{result['num_episodes']} successes, "
          f"{same}/{len(theirs)} episodes as committed ({committed['successes']})")


if __name__ == "__main__":
    config = replace(cpu(), out=RUN)
    context = stages.Context(config, RUN, None)
    for rep, s in ADOPTED:
        adopt(context, rep, s)
