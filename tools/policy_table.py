"""Success over training seeds: one row per (env, representation, demonstrations).

    uv run tools/policy_table.py out/eval-rgb-bp8-s0 out/eval-rgb-bp8-s1 \
        out/eval-rgb-gtseg-bp8-s0 out/eval-rgb-gtseg-bp8-s1 --out results/ibc-cpu/bp8.md

Each argument is an eval_policy.py output folder; its results.json names the policy, whose
run.json (in the policy's folder or the one above it) gives the representation, the number
of demonstrations and the training seed. A row has the mean and sample std of the seeds'
success rates, every episode pooled with its Wilson 95% interval, and each seed's rate.
--out writes the table as Markdown and, beside it, the same numbers as JSON.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import tyro

from ibc_policy import across_seeds
from ibc_policy.files import read_json_object
from push_env.io import write_json_atomic
from slots4robots.cli import run_tool


@dataclass
class Args:
    evaluations: tyro.conf.Positional[tuple[Path, ...]]
    """eval_policy.py output folders (each holds results.json)."""
    out: Path | None = None
    """Markdown file to write (and OUT with .json); without it the table is only printed."""


def describe(evaluation: Path) -> tuple[tuple[str, str, int], int, dict]:
    """(env, representation, demonstrations), the training seed and the results."""
    path = evaluation / "results.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: not an eval_policy.py output folder")
    results = read_json_object(path)
    policy = Path(results["settings"]["policy"])
    runs = [p / "run.json" for p in (policy, policy.parent) if (p / "run.json").is_file()]
    if not runs:
        raise FileNotFoundError(f"no run.json in {policy} or {policy.parent} (the policy "
                                f"{path} evaluated): cannot tell its representation and seed")
    run = read_json_object(runs[0])
    key = (results["settings"]["env"], run["dataset"]["representation"],
           int(run["dataset"]["episodes"]))
    return key, int(run["train"]["seed"]), results


def table(evaluations: tuple[Path, ...]) -> list[dict]:
    groups: dict[tuple, list] = defaultdict(list)
    for evaluation in evaluations:
        key, seed, results = describe(evaluation)
        groups[key].append((seed, results))
    rows = []
    for (env, representation, demos), runs in sorted(groups.items()):
        runs.sort(key=lambda r: r[0])
        rows.append({"env": env, "representation": representation, "demonstrations": demos,
                     "training_seeds": [s for s, _ in runs],
                     **across_seeds([r for _, r in runs])})
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| env | representation | demos | seeds | mean ± std | pooled (95% CI) | per seed |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        low, high = r["pooled_ci95"]
        per_seed = ", ".join(f"s{s}: {100 * v:.1f}" for s, v in zip(r["training_seeds"],
                                                                    r["per_seed"], strict=True))
        lines.append(f"| {r['env']} | {r['representation']} | {r['demonstrations']} | "
                     f"{r['seeds']} | {100 * r['mean']:.1f} ± {100 * r['std']:.1f} | "
                     f"{100 * r['pooled_rate']:.1f} ({100 * low:.1f}-{100 * high:.1f}, "
                     f"n={r['episodes']}) | {per_seed} |")
    return "\n".join(lines) + "\n"


def main(args: Args):
    if not args.evaluations:
        raise ValueError("give at least one eval_policy.py output folder")
    rows = table(args.evaluations)
    text = markdown(rows)
    print(text, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out.with_suffix(".json"), {
            "rows": rows, "evaluations": [str(e) for e in args.evaluations]})
        tmp = args.out.with_name(f".{args.out.name}.tmp")
        tmp.write_text(text)
        tmp.replace(args.out)


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
