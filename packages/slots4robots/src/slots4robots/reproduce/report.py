"""OUT/report.md and OUT/report.html from the stages' results: the paper's tables with its
numbers beside ours and the difference, the figures, mask pictures and rollout videos."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from slot_repr.localization_results import PAPER as PAPER_PCK
from slots4robots.inputs import ENCODED
from slots4robots.reproduce import figures
from slots4robots.reproduce.doc import Doc
from slots4robots.reproduce.paper import ABLATION, ACTION, NAMES, POLICY, POLICY_NOTES

REFERENCE_NAMES = {"random": "uniform random actions", "oracle": "the scripted oracle"}
HEAD_NAMES = {"ibc": "IBC", "mse": "MSE head", "mdn": "mixture head"}
RECIPE_HEADS = {"ibc": "IBC's energy head", "mse": "the MSE head", "mdn": "the mixture head"}
PAPER_ROWS = ("moco", "ae", "slot")
"""The representations of the paper's Tables I-III (ours has more rows: probes it lacks)."""


def _vs(ours: float | None, paper: float | None, digits: int = 1) -> str:
    if ours is None:
        return "—"
    if paper is None:
        return f"{ours:.{digits}f}"
    return f"{ours:.{digits}f} ({paper:.{digits}f}, {ours - paper:+.{digits}f})"


def _metric(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else "n/a"  # e.g. FG-ARI of older runs


def _not_run(doc: Doc, stage: dict) -> bool:
    if stage["status"] in ("cached", "computed"):
        return False
    doc.text(f"**{stage['status']}** ({stage.get('reason', '')})")
    return True


def _overview(doc: Doc, results: dict) -> None:
    m = results["machine"]
    doc.text(f"Preset **{results['preset']}**; git commit {results['git_commit']}; machine: "
             f"{m['cpus']} CPUs ({m.get('cpu', '?')}, torch kernels "
             f"{m.get('cpu_kernels', '?')}), GPU {m['gpu'] or 'none'}, {m['platform']}, Python "
             f"{m['python']}, torch {m['torch']}; this invocation took "
             f"{results['wall_s']:.0f} s.")
    rows = []
    for name, s in results["stages"].items():
        items = s.get("items", {})
        runs = (f"{sum(v == 'computed' for v in items.values())} computed, "
                f"{sum(v == 'cached' for v in items.values())} cached") if items else ""
        wall = f"{s['wall_s']:.1f}" if "wall_s" in s else ""
        work = f"{s['runs_wall_s']:.1f}" if "runs_wall_s" in s else ""
        rows.append([name, s["status"] + (f": {s['reason']}" if s.get("reason") else ""),
                     wall, work, runs])
    doc.table(["stage", "status", "wall time (s, when computed)",
               "its runs' time (s, when each was computed)", "runs"], rows)


def _collect(doc: Doc, stage: dict) -> None:
    doc.heading("1. Oracle demonstrations")
    if _not_run(doc, stage):
        return
    doc.table(["dataset", "env", "episodes", "attempts", "oracle success", "folder"],
              [[role, d["env"], str(d["episodes"]), str(d["attempts"]),
                f"{100 * d['oracle_success_rate']:.1f}%", d["path"]]
               for role, d in stage["result"]["datasets"].items()])


def _repr(doc: Doc, stage: dict) -> None:
    doc.heading("2. Encoders")
    if _not_run(doc, stage):
        return
    encoders = stage["result"]["encoders"]
    rows = []
    for name, e in encoders.items():
        last = e.get("final_eval") or {}
        shown = ", ".join(f"{k.split('/')[-1]} {_metric(v)}" for k, v in last.items()
                          if k.startswith("eval/"))
        rows.append([name, str(last.get("step", "")), shown, e["run"]])
    doc.table(["encoder", "step", "held-out metrics", "run"], rows)
    doc.text("Slot masks on held-out frames (per row: input, reconstruction, each slot's mask).")
    for name, e in encoders.items():
        if name.endswith("/slot"):
            doc.media(e.get("masks"), f"{name}: masks")


def _localization(doc: Doc, stage: dict) -> None:
    doc.heading("3. Localization (paper Tables I-III)")
    if _not_run(doc, stage):
        return
    result = stage["result"]
    doc.text("PCK@0.1 (%) on the test episodes; each cell: ours (paper, ours - paper).")
    for n, reps in sorted(result["pck"].items(), key=lambda kv: int(kv[0])):
        objects = [k for k in next(iter(reps.values())) if k != "mean"]
        paper = PAPER_PCK.get(int(n), {})
        doc.heading(f"{n} block{'s' if n != '1' else ''}", 3)
        rows = []
        for name in (*PAPER_ROWS, *[r for r in reps if r not in PAPER_ROWS]):
            if name not in reps:
                continue
            p = paper.get(name, {})
            rows.append([NAMES.get(name, name)] + [_vs(reps[name].get(o), p.get(o))
                                                   for o in ("mean", *objects)])
        doc.table(["representation", "mean", *objects], rows)
    doc.media(result.get("plot"), "mean PCK against the number of blocks (paper dashed)")


def _policy(doc: Doc, stage: dict) -> None:
    doc.heading("4. IBC policies (paper Table IV)")
    if _not_run(doc, stage):
        return
    result, out = stage["result"], doc.out
    demos = sorted({r["demonstrations"] for r in result["rows"]})
    doc.text("Success (%) on held-out configurations, mean ± sample std over training seeds, "
             "then every seed's episodes pooled (successes / episodes, Wilson 95% interval); "
             "where the paper has the same number of demonstrations: [paper mean ± std, "
             "ours - paper]. " + POLICY_NOTES)
    rows = []
    for rep in dict.fromkeys(r["representation"] for r in result["rows"]):
        cells = [NAMES.get(rep, rep)]
        for n in demos:
            row = next((r for r in result["rows"] if r["representation"] == rep
                        and r["demonstrations"] == n), None)
            if row is None:
                cells.append("—")
                continue
            cell = success_cell(row)
            if n in POLICY.get(rep, {}):
                pm, ps = POLICY[rep][n]
                cell += f" [{pm:.1f} ± {ps:.1f}, {100 * row['mean'] - pm:+.1f}]"
            cells.append(cell)
        rows.append(cells)
    doc.table(["representation", *[f"{n} demos" for n in demos]], rows)
    policy = stage.get("config") or {}  # the policy stage's settings (stage_settings)
    if policy.get("training"):
        doc.text("How each row was trained and scored (policy.training, or the row's own "
                 "recipe in policy.recipes):")
        doc.table(["representation", "recipe"], [
            [NAMES.get(rep, rep), recipe_text(rep, policy.get("recipes", {}).get(
                rep, policy["training"]))]
            for rep in dict.fromkeys(r["representation"] for r in result["rows"])])
    references = result.get("references") or {}
    if references:
        doc.text("On the same held-out configurations: " + "; ".join(
            f"{REFERENCE_NAMES.get(name, name)} {_rate(r)}" for name, r in references.items())
            + ".")
    doc.text("The paper's Table IV (success %, mean, std):")
    paper_n = sorted({n for v in POLICY.values() for n in v})
    doc.table(["representation", *[f"{n} eps" for n in paper_n]],
              [[NAMES[r], *[f"{v[n][0]}, {v[n][1]}" for n in paper_n]]
               for r, v in POLICY.items()])
    doc.media(_rel(figures.success_vs_demos(result["rows"], out / "figures" /
                                            "success_vs_demos.png"), out),
              "success against demonstrations (±std over seeds; paper dashed)")
    doc.media(_rel(figures.validation_curves(result["runs"], out / "figures" /
                                             "validation_success.png"), out),
              "validation success during training (metrics.jsonl)")
    _videos(doc, result["runs"])
    if result.get("sanity"):
        _sanity(doc, result["sanity"])


def recipe_text(representation: str, training: dict[str, Any]) -> str:
    """One line on how a policy row reading ``representation`` is trained and acts, from its
    PolicyTraining (as the stage's config saves it)."""
    net, train = training["network"], training["train"]
    frames = net.get("history", 2)
    reads = {"slot-tokens": "object tokens", "state": "the state vector"}.get(
        representation, f"the {net.get('image_encoder', 'spatial')} encoder")
    if representation in ENCODED and representation != "slot-tokens":
        reads += " over the frozen encoder's feature maps"
    text = (f"{RECIPE_HEADS.get(net.get('kind', 'ibc'), net.get('kind'))} on {reads}, "
            f"{frames} frame{'s' if frames != 1 else ''}, {train['steps']:,} steps of batch "
            f"{train['batch_size']}")
    extras = [f"random shifts of {train['augment_shift']}" if train.get("augment_shift") else "",
              f"EMA {train['ema']}" if train.get("ema") else "",
              "the goal block's input apart" if net.get("goal_object") else ""]
    text += "".join(f", {e}" for e in extras if e)
    fine_tune = training.get("fine_tune") or {}
    if fine_tune.get("steps"):
        text += (f"; then {fine_tune['steps']:,} steps under "
                 f"{RECIPE_HEADS.get(fine_tune['kind'], fine_tune['kind'])} from its encoder")
    if training.get("measure_gain"):
        text += "; acts with its steps lengthened by the gain measured on its training data"
    if (training.get("sampler") or {}).get("goal_track"):
        text += "; acts with the goal track"
    weights = "the best weights of its periodic validations" \
        if training.get("periodic_eval_episodes") else "its final weights"
    return text + f"; {weights} scored"


def _sanity(doc: Doc, sanity: dict) -> None:
    """Table IV's sanity checks, apart from the paper's rows: the learner on an easier task,
    beside the references on the same configurations."""
    task = sanity["env"].split("-")[0]
    doc.heading(f"Sanity checks: {task}, not in the paper", 3)
    heads = sanity.get("heads", {})
    doc.text(f"Policies on {task} ({sanity['env']}), with the sanity checks' own settings "
             f"(policy.sanity in the preset), trained on that task's own dataset and scored "
             f"on its held-out configurations beside the references there: these rows show "
             f"whether the learner learns at this preset's size at all; they are not part of "
             f"the paper's table. Success, every training seed's episodes pooled (Wilson 95% "
             f"interval).")
    rows = []
    for row in sanity["rows"]:
        low, high = row["pooled_ci95"]
        rep = row["representation"]
        head = HEAD_NAMES.get(heads.get("state" if rep == "state" else "frames"), "IBC")
        name = f"GT state, {head}" if rep == "state" else \
            f"{NAMES.get(rep, rep)} ({sanity.get('image_encoder', '?')} encoder, {head})"
        wins = round(row["pooled_rate"] * row["episodes"])
        rows.append([name, str(row["demonstrations"]),
                     f"{100 * row['pooled_rate']:.1f}% ({wins} of {row['episodes']}; 95% CI "
                     f"{100 * low:.1f}-{100 * high:.1f})", str(row["seeds"])])
    for name, r in (sanity.get("references") or {}).items():
        rows.append([f"*{REFERENCE_NAMES.get(name, name)}*", "—", _rate(r), "—"])
    doc.table(["representation", "demos", "success", "training seeds"], rows)
    _videos(doc, sanity["runs"], prefix=f"{task.lower()}-")


def _rate(evaluation: dict) -> str:
    low, high = evaluation["success_rate_ci95"]
    return (f"{100 * evaluation['success_rate']:.1f}% ({evaluation['successes']} of "
            f"{evaluation['num_episodes']}; 95% CI {100 * low:.1f}-{100 * high:.1f})")


def _videos(doc: Doc, runs: list[dict], prefix: str = "") -> None:
    """A rollout GIF per representation (its largest data size, first seed); the MP4s stay
    in the policy items' eval folders."""
    shown = set()
    for run in sorted(runs, key=lambda r: (-r["demonstrations"], r["seed"])):
        rep = run["representation"]
        if rep in shown or not run.get("videos"):
            continue
        shown.add(rep)
        gif = figures.rollout_gif(doc.out / run["videos"][0], doc.out / "figures" /
                                  f"rollout-{prefix}{rep.replace('+', '-')}.gif")
        doc.media(_rel(gif, doc.out), f"{rep}, {run['demonstrations']} demos, seed "
                  f"{run['seed']}: first held-out episode")


def _action(doc: Doc, stage: dict) -> None:
    doc.heading("5. Action prediction (paper Table V)")
    if _not_run(doc, stage):
        return
    rows, runs = stage["result"]["rows"], stage["result"]["runs"]
    fractions = sorted({r["fraction"] for r in rows})
    doc.text("MSE of the predicted action on the held-out episodes' steps, in cm² (ours, "
             "simulated BlockPush8) beside the paper's (a real robot, no unit given), and "
             "their difference; the numbers are not on one scale, the trend is what compares. "
             "The rows in italics are references of ours, not in the paper.")
    table = []
    for rep in dict.fromkeys(r["representation"] for r in rows if not r.get("reference")):
        table.append([NAMES.get(rep, rep), *[_vs(_mse(rows, rep, f), ACTION.get(rep, {}).get(f),
                                                 2) for f in fractions]])
    if runs:
        mean = runs[0]["mean_prediction_mse_cm2"]
        table.append(["*predict the held-out mean*", *[f"{mean:.2f}"] * len(fractions)])
    for rep in dict.fromkeys(r["representation"] for r in rows if r.get("reference")):
        table.append([f"*{NAMES.get(rep, rep)}*", *[_vs(_mse(rows, rep, f), None, 2)
                                                    for f in fractions]])
    doc.table(["input", *[f"{f:g}" for f in fractions]], table)
    if runs:
        train = {r["fraction"]: r["train_episodes"] for r in runs}
        doc.text(f"Training episodes: {', '.join(f'{train[f]} ({f:g})' for f in fractions)}; "
                 f"scored on {runs[0]['test_steps']} steps of {runs[0]['test_episodes']} "
                 f"held-out episodes.")
    if runs and all("selected_step" in r for r in runs):
        doc.text(f"Early stopping: each run is scored with its weights of the step (of every "
                 f"{runs[0]['select_every']}th) with the least error on "
                 f"{runs[0]['validation_episodes']} validation episodes that neither training "
                 f"nor scoring sees; steps chosen: "
                 f"{', '.join(str(r['selected_step']) for r in runs)}. The same runs scored "
                 f"with their last step's weights:")
        _action_table(doc, rows, fractions, "final_mse_cm2")
    if runs and all("calibration" in r for r in runs):
        slopes = [s for r in runs for s, _ in r["calibration"]]
        doc.text(f"Calibration: each run's prediction is refitted, per action axis, to the "
                 f"{runs[0]['validation_episodes']} validation episodes' actions (a slope and "
                 f"an intercept, least squares; slopes {min(slopes):.2f}-{max(slopes):.2f}: "
                 f"below 1, the network overshoots what carries over to unseen episodes). "
                 f"The same runs without it:")
        _action_table(doc, rows, fractions, "uncalibrated_mse_cm2")


def _action_table(doc: Doc, rows: list[dict], fractions: list[float], key: str) -> None:
    doc.table(["input", *[f"{f:g}" for f in fractions]], [
        [NAMES.get(rep, rep), *[_vs(_mse(rows, rep, f, key), None, 2) for f in fractions]]
        for rep in dict.fromkeys(r["representation"] for r in rows)])


def _mse(rows: list[dict], representation: str, fraction: float, key: str = "mse_cm2"
         ) -> float | None:
    return next((r.get(key) for r in rows if r["representation"] == representation
                 and r["fraction"] == fraction), None)


def _ablation(doc: Doc, stage: dict) -> None:
    doc.heading("6. Slot-count ablation")
    if _not_run(doc, stage):
        return
    rows = stage["result"]["rows"]
    doc.text("Success (%) on the held-out configurations, as in Table IV. " + ABLATION)
    doc.table(["slots K", "success %"], [[str(r["slots"]), success_cell(r)] for r in rows])
    doc.media(_rel(figures.slot_ablation(rows, doc.out / "figures" / "slot_ablation.png"),
                   doc.out), "success against K")


def success_cell(row: dict) -> str:
    """A success cell: the mean over training seeds (± their sample std from 2 seeds on), the
    seeds' episodes pooled and their Wilson 95% interval."""
    low, high = row["pooled_ci95"]
    wins = round(row["pooled_rate"] * row["episodes"])
    spread = f" ± {100 * row['std']:.1f}" if row["seeds"] > 1 else ""
    return (f"{100 * row['mean']:.1f}{spread} (n={row['seeds']}; pooled {wins}/{row['episodes']}"
            f", {100 * low:.1f}-{100 * high:.1f})")


def _rel(path: Path | None, out: Path) -> str | None:
    return None if path is None else str(path.relative_to(out))


def write(out: Path, results: dict[str, Any]) -> None:
    doc = Doc(out)
    doc.heading(f"slots4robots: reproduction report ({results['preset']})", 1)
    _overview(doc, results)
    s = results["stages"]
    _collect(doc, s["collect"])
    _repr(doc, s["repr"])
    _localization(doc, s["localization"])
    _policy(doc, s["policy"])
    _action(doc, s["action"])
    _ablation(doc, s["ablation"])
    doc.heading("Preset")
    doc.code(json.dumps(results["config"], indent=1))
    (out / "report.md").write_text(doc.markdown())
    (out / "report.html").write_text(doc.html(f"slots4robots {results['preset']}"))
