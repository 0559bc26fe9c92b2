"""tools/reproduce.py end to end at the test preset: the report, resuming, caching, errors.

One pipeline run (module fixture) is shared; the tests that change it run after the ones that
read it, and each checks the stage statuses of its own rerun. Every test that reads that run
is slow (the run takes half a minute); the quick checks of presets and flags are not.
"""

import dataclasses
import json
import os
import re
from dataclasses import replace

import pytest
from conftest import run_tool_here, tool_body

STAGES = ("collect", "repr", "localization", "policy", "action", "ablation")


@pytest.fixture(scope="module")
def tool():
    # load_tool is function-scoped; the shared run needs the module once per module
    return tool_body("reproduce")


@pytest.fixture(scope="module")
def run(tool, tmp_path_factory):
    from slots4robots.reproduce.presets import test

    config = replace(test(), out=tmp_path_factory.mktemp("reproduce") / "run")
    lines = []
    results = tool.main(config, echo=lines.append)
    return config, results, lines


def rerun(tool, config, **changes):
    lines = []
    results = tool.main(replace(config, **changes), echo=lines.append)
    return {name: s["status"] for name, s in results["stages"].items()}, results


@pytest.mark.slow
def test_the_report_has_every_table(run):
    config, results, lines = run
    out = config.out
    assert {s["status"] for s in results["stages"].values()} == {"computed"}
    assert json.loads(lines[0])["preset"] == "test"  # the preset is printed first
    assert json.loads((out / "preset.json").read_text())["policy"]["demos"] == [4]
    md = (out / "report.md").read_text()
    for heading in ("1. Oracle demonstrations", "2. Encoders", "Tables I-III", "### 1 block",
                    "### 4 blocks", "### 8 blocks", "Table IV", "Table V",
                    "6. Slot-count ablation", "## Preset"):
        assert heading in md, heading
    assert "(95.8, " in md and "36.9, 5.8" in md and "(1.57, " in md  # the paper beside us
    assert "not run" not in md
    table_iv = md.split("## 4. IBC policies")[1].split("### Sanity checks")[0]
    assert re.search(r"\| RGB \| \d+\.\d ± \d+\.\d \(n=2; pooled \d/2, ", table_iv)
    assert "| RGB | IBC's energy head on the spatial encoder, 2 frames, 3 steps of batch" \
        in table_iv and "| Slot Attention | IBC's energy head on the spatial encoder over " \
        "the frozen encoder's feature maps" in table_iv
    assert not re.search(r"\bnan\b", md)  # FG-ARI is undefined on one block: left out
    assert "uniform random actions 0.0% (0 of 1;" in md and "the scripted oracle" in md
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 5  # masks, PCK, success, ablation
    assert "data:image/gif;base64," in page and "src='items/" not in page
    assert "](figures/rollout-rgb.gif)" in md  # rollouts as GIFs: inline in Markdown too
    saved = json.loads((out / "results.json").read_text())
    stage = saved["stages"]["policy"]["result"]
    assert [(r["representation"], r["seeds"]) for r in stage["rows"]] == [("rgb", 2),
                                                                          ("slot", 2)]
    references = stage["references"]
    assert list(references) == ["random", "oracle"] and references["oracle"]["successes"] == 1
    action = saved["stages"]["action"]["result"]["rows"]
    assert [(r["representation"], r["reference"]) for r in action[::2]] == [
        ("rgb", False), ("slot", False), ("rgb+slot", False), ("state", True)]
    assert "*GT state + the goal block's entries*" in md and "*predict the held-out mean*" in md
    runs = saved["stages"]["action"]["result"]["runs"]  # early stopping: 1 validation episode
    assert {(r["validation_episodes"], r["selected_step"] in (2, 3)) for r in runs} == {(1, True)}
    assert all("final_mse_cm2" in r for r in action) and "Early stopping:" in md
    assert all(len(r["calibration"]) == 2 and "uncalibrated_mse_cm2" in r for r in runs)
    assert all("uncalibrated_mse_cm2" in r for r in action) and "Calibration:" in md
    assert [r["slots"] for r in saved["stages"]["ablation"]["result"]["rows"]] == [2, 3]
    assert set(saved["stages"]["localization"]["result"]["pck"]) == {"1", "4", "8"}
    assert saved["machine"]["cpus"] >= 1 and saved["machine"]["cpu_kernels"] and all(
        saved["stages"][s]["wall_s"] >= 0 for s in STAGES)


@pytest.mark.slow
def test_the_sanity_checks_are_a_part_of_table_iv_of_their_own(run):
    config, results, _ = run
    md = (config.out / "report.md").read_text()
    table_iv = md.split("## 4. IBC policies")[1].split("## 5. Action prediction")[0]
    paper_rows, part = table_iv.split("### Sanity checks: BlockPush1, not in the paper")
    assert "| RGB |" in paper_rows and "GT state" not in paper_rows
    assert "| GT state, IBC | 4 |" in part and "| RGB (spatial encoder, IBC) | 4 |" in part
    assert "| *uniform random actions* | — | 0.0% (0 of 1;" in part
    assert "| *the scripted oracle* | — | 100.0% (1 of 1;" in part
    assert "RGB + Slot" not in part and "[36.9" not in part  # no paper numbers there
    sanity = results["stages"]["policy"]["result"]["sanity"]
    assert sanity["env"] == "BlockPush1-v0" and sanity["image_encoder"] == "spatial"
    assert sanity["heads"] == {"frames": "ibc", "state": "ibc"}
    assert [(r["representation"], r["demonstrations"], r["seeds"]) for r in sanity["rows"]] \
        == [("state", 4, 1), ("rgb", 4, 1)]
    for run_ in sanity["runs"]:  # trained on BlockPush1 and scored there
        scored = json.loads((config.out / run_["eval"] / "settings.json").read_text())
        assert scored["env"] == "BlockPush1-v0"
    # its dataset is the collect stage's BlockPush1 one (one item), listed with the others
    datasets = results["stages"]["collect"]["result"]["datasets"]
    assert datasets["sanity"]["path"] == datasets["bp1"]["path"]
    assert "rollout-blockpush1-rgb.gif" in md


def test_the_sanity_checks_are_off_in_the_cpu_and_paper_presets(load_tool):

    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import cpu, paper, smoke

    for config in (cpu(), paper()):
        assert not config.policy.sanity.representations
        # left out of the stage settings: the stages keep their hashes of before
        assert "sanity" not in stages.stage_settings(config, "policy")
        assert "sanity" not in stages.stage_settings(config, "collect")
    assert smoke().policy.sanity.representations == ("state", "rgb+gtseg", "rgb")
    assert "sanity" in stages.stage_settings(smoke(), "policy")


def test_the_pipeline_knows_every_representation_the_tools_train(load_tool):

    import typing

    import slots4robots.inputs as pi
    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import PolicyRepresentation

    assert set(typing.get_args(PolicyRepresentation)) == set(pi.REPRESENTATIONS) - {"state"}
    assert set(stages.ENCODER_KIND) == set(pi.ENCODED)
    for representation, kind in stages.ENCODER_KIND.items():  # the family of its output
        assert pi.ENCODED[representation][0].startswith(f"{kind}_")


@pytest.mark.slow
def test_a_rerun_skips_every_stage(tool, run):
    config, first, _ = run
    statuses, again = rerun(tool, config)
    assert set(statuses.values()) == {"cached"}
    assert again["stages"]["policy"]["result"] == first["stages"]["policy"]["result"]


@pytest.mark.slow
def test_selected_stages_run_with_what_they_read(tool, run):
    statuses, _ = rerun(tool, run[0], stages=("localization",))
    assert statuses == {"collect": "cached", "repr": "cached", "localization": "cached",
                        "policy": "not run", "action": "not run", "ablation": "not run"}
    assert "not run" in (run[0].out / "report.md").read_text()


@pytest.mark.slow
def test_a_changed_setting_recomputes_only_what_it_affects(tool, run):
    config = run[0]
    slot = config.repr.localization_slot
    repr_stage = replace(config.repr, localization_train=replace(
        config.repr.localization_train, steps=3), localization_slot=replace(
        slot, train=replace(slot.train, steps=3)))
    statuses, results = rerun(tool, config, repr=repr_stage)
    assert statuses == {"collect": "cached", "repr": "computed", "localization": "computed",
                        "policy": "cached", "action": "cached", "ablation": "cached"}
    items = results["stages"]["repr"]["items"]
    # the localization encoders were retrained; the policy's (other settings) were found
    assert sorted(items.values()).count("computed") == 9
    assert items[results["stages"]["repr"]["result"]["encoders"]["policy/slot"]["key"]] \
        == "cached"


@pytest.mark.slow
def test_a_killed_stage_resumes_and_skips_finished_work(tool, run, monkeypatch):
    from slots4robots.reproduce import runners

    config = run[0]
    training = replace(config.policy.training, eval_episodes=2)
    changed = replace(config, policy=replace(config.policy, training=training))
    original, calls = runners.policy, []

    def killed_at_the_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # as if the job were killed here
        return original(*args, **kwargs)

    monkeypatch.setattr(runners, "policy", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        tool.main(changed, echo=lambda _: None)
    monkeypatch.setattr(runners, "policy", original)
    statuses, results = rerun(tool, changed)
    assert statuses["collect"] == statuses["repr"] == statuses["localization"] == "cached"
    assert statuses["policy"] == "computed"
    items = sorted(v for k, v in results["stages"]["policy"]["items"].items()
                   if k.startswith("ibc-"))
    assert items == ["cached", "computed", "computed", "computed"]  # the first was done
    assert all(r["num_episodes"] == 2 for r in results["stages"]["policy"]["result"]["runs"])


@pytest.mark.slow
def test_a_corrupt_cache_entry_is_recomputed(tool, run):
    config = run[0]
    out = config.out
    before = json.loads((out / "stages" / "action.json").read_text())
    (out / "stages" / "localization.json").write_text('{"stage": "localiz')  # cut short
    key = next(k for k in before["items"] if k.startswith("action-"))
    item = out / "items" / key / "item.json"
    record = json.loads(item.read_text())
    item.write_text(json.dumps({**record, "hash": "0" * 64}))  # not the spec's hash
    action = out / "stages" / "action.json"
    action.write_text(json.dumps({**before, "hash": "f" * 64}))
    statuses, results = rerun(tool, config)
    assert statuses["localization"] == statuses["action"] == "computed"
    assert statuses["collect"] == statuses["repr"] == "cached"
    assert results["stages"]["action"]["items"][key] == "computed"
    assert sorted(results["stages"]["action"]["items"].values()).count("computed") == 1
    assert results["stages"]["action"]["result"]["rows"] == before["result"]["rows"]


@pytest.mark.slow
def test_prune_deletes_only_the_runs_of_earlier_settings(tool, run):
    config = run[0]
    items = config.out / "items"
    before = {p.name for p in items.iterdir()}
    statuses, _ = rerun(tool, config, stages=("policy",), prune=True)
    assert {p.name for p in items.iterdir()} == before  # not every stage ran: nothing goes
    statuses, results = rerun(tool, config, prune=True)
    assert set(statuses.values()) == {"cached"}
    used = {k for s in results["stages"].values() for k in s["items"]}
    left = {p.name for p in items.iterdir()}
    assert left == used and len(before - left) > 0  # the earlier tests' other settings
    statuses, _ = rerun(tool, config)
    assert set(statuses.values()) == {"cached"}  # nothing the configuration needs was lost


def test_bad_presets_and_flags_are_refused_clearly(load_tool, tmp_path):
    done = run_tool_here("reproduce", "huge", "--out", str(tmp_path / "x"))
    assert done.returncode == 2 and "Traceback" not in done.stderr  # tyro's usage error
    assert "huge" in done.stderr and "smoke" in done.stderr  # the preset and the choices
    assert not (tmp_path / "x").exists()
    tool = load_tool("reproduce")
    from slots4robots.reproduce.presets import test

    base = replace(test(), out=tmp_path / "y")
    bad = {"--policy.demos": replace(base, policy=replace(base.policy, demos=(0,))),
           "--collect.policy-episodes": replace(base, collect=replace(
               base.collect, policy_episodes=2)),
           "--action.fractions": replace(base, action=replace(base.action, fractions=(1.5,))),
           "--stages": replace(base, stages=()), "--workers": replace(base, workers=-1),
           "--jobs": replace(base, jobs=0), "--ddp": replace(base, ddp=-1),
           "--policy.sanity.demos": replace(base, policy=replace(base.policy, sanity=replace(
               base.policy.sanity, demos=5))),
           "--executor local": replace(base, ddp=2, executor="ray"),
           "--action.shifts: rgb -1": replace(base, action=replace(base.action,
                                                                    shifts={"rgb": -1})),
           "--action.shifts: moco 2": replace(base, action=replace(base.action,
                                                                    shifts={"moco": 2})),
           r"--action.validation \(0.8\)": replace(base, action=replace(base.action,
                                                                   validation=0.8)),
           r"--action.select-every \(0\) and --action.calibrate \(False\)": replace(
               base, action=replace(base.action, select_every=0, calibrate=False)),
           r"--action.select-every \(2\)": replace(base, action=replace(base.action,
                                                                   validation=0.0))}
    for flag, config in bad.items():
        with pytest.raises(ValueError, match=flag):
            tool.main(config, echo=lambda _: None)
    assert not (tmp_path / "y").exists()
    with pytest.raises(SystemExit):  # tyro's own usage error for an unknown flag
        tool.parse(["test", "--no-such-flag"])
    parsed = tool.parse(["test", "--policy.demos", "2", "3"])
    assert parsed.policy.demos == (2, 3) and parsed.repr == test().repr
    assert parsed.preset == "test" and tool.parse([]).preset == "smoke"  # the default


def test_a_rows_own_recipe_must_name_a_representation_and_its_configurations(load_tool):
    from slots4robots.reproduce.presets import PolicyStage, PolicyTraining

    stage = PolicyStage(training=PolicyTraining(eval_episodes=50),
                        recipes={"rgb": PolicyTraining(eval_episodes=50)})
    assert stage.training_of("rgb") is stage.recipes["rgb"]
    assert stage.training_of("slot") is stage.training
    with pytest.raises(ValueError, match="'rgb-gtseg' is not a representation"):
        PolicyStage(recipes={"rgb-gtseg": PolicyTraining()})
    with pytest.raises(ValueError, match=r"recipes\['slot'\].eval_episodes is 50"):
        PolicyStage(recipes={"slot": PolicyTraining(eval_episodes=50)})


def test_the_report_says_how_each_cpu_row_is_trained(load_tool):
    from slots4robots.reproduce.presets import cpu
    from slots4robots.reproduce.report import recipe_text
    from slots4robots.reproduce.stages import stage_settings

    policy = stage_settings(cpu(), "policy")  # as the stage's record saves it
    text = {r: recipe_text(r, policy["recipes"].get(r, policy["training"]))
            for r in policy["representations"]}
    assert text["rgb"].startswith("the MSE head on the spatial encoder, 1 frame, 20,000 steps "
                                  "of batch 32, random shifts of 4, EMA 0.999; then 15,000 "
                                  "steps under IBC's energy head from its encoder")
    assert "the goal block's input apart; acts with its steps lengthened by the gain" \
        in text["rgb+gtseg"] and "5,000 steps" in text["rgb+gtseg"]
    assert "over the frozen encoder's feature maps" in text["slot"]
    assert text["slot-tokens"].startswith("the MSE head on object tokens") and \
        "acts with the goal track" in text["slot-tokens"]
    assert all(t.endswith("the best weights of its periodic validations scored")
               for t in text.values())


def test_a_success_cell_gives_the_seeds_spread_only_where_there_are_two(load_tool):
    from slots4robots.reproduce.report import success_cell

    one = {"mean": 0.09, "std": 0.0, "seeds": 1, "pooled_rate": 0.09, "episodes": 200,
           "pooled_ci95": [0.0577, 0.1378]}
    assert success_cell(one) == "9.0 (n=1; pooled 18/200, 5.8-13.8)"
    two = {**one, "mean": 0.6125, "std": 0.124, "seeds": 2, "pooled_rate": 0.6125,
           "episodes": 400, "pooled_ci95": [0.564, 0.659]}
    assert success_cell(two) == "61.3 ± 12.4 (n=2; pooled 245/400, 56.4-65.9)"


def test_the_paper_preset_asks_before_it_runs_on_a_cpu(load_tool, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA is present: the paper preset starts without asking")
    tool = load_tool("reproduce")
    lines = []
    config = dataclasses.replace(tool.parse(["paper"]), out=tmp_path / "p")
    assert config.policy.demos == (1000, 2000, 3000, 10_000) and config.repr.policy_slots == 16
    with pytest.raises(ValueError, match="--yes"):
        tool.main(config, echo=lines.append)
    assert "Rough cost of the paper preset" in lines[-1] and "total" in lines[-1]
    assert not (tmp_path / "p").exists()


def test_the_ray_executor_needs_ray(load_tool, monkeypatch):
    import builtins

    from slots4robots.reproduce.executor import make_executor

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)  # as on an install without the extra
    with pytest.raises(ValueError, match="pip install ray"):
        make_executor("ray", "cpu")


@pytest.mark.slow
def test_the_job_runs_its_items_as_ray_tasks(tool, run, tmp_path, monkeypatch):
    """The test preset through a local Ray instance (2 CPUs): every stage's items run as
    tasks in Ray's worker processes and the report has the tables of the local run."""
    # Workers run this interpreter: Ray's uv integration would build each worker a venv of
    # its own from the repo (minutes), which a cluster needs and one machine does not.
    monkeypatch.setenv("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    ray = pytest.importorskip("ray")
    config = replace(run[0], out=tmp_path / "ray", executor="ray")
    try:
        ray.init(num_cpus=2, include_dashboard=False)
        statuses, results = rerun(tool, config)
    finally:
        ray.shutdown()
    assert set(statuses.values()) == {"computed"}
    local = run[1]["stages"]
    for name in ("policy", "action", "ablation"):
        assert [(r.get("representation"), r.get("slots")) for r in
                results["stages"][name]["result"]["rows"]] == \
            [(r.get("representation"), r.get("slots")) for r in local[name]["result"]["rows"]]
    assert set(results["stages"]["localization"]["result"]["pck"]) == {"1", "4", "8"}
    assert "Table IV" in (tmp_path / "ray" / "report.md").read_text()


@pytest.mark.slow
def test_local_jobs_run_items_side_by_side_in_worker_processes(load_tool, tmp_path):
    import functools
    import os

    import _jobs_helper

    from slots4robots.reproduce.cache import Item, execute
    from slots4robots.reproduce.executor import LocalExecutor

    items = [Item(f"i{n}", {"n": n}, functools.partial(_jobs_helper.meet, others=1))
             for n in range(3)]
    execute(tmp_path, replace(items[0], run=_jobs_helper.process))
    executor = LocalExecutor(jobs=2)
    results = executor.map(tmp_path, items + items[1:])  # asked twice: run once
    executor.close()
    assert len(list((tmp_path / "items" / "started").iterdir())) == 2
    # the repeats of items 1 and 2 wait for the same runs
    assert [status for _, status in results] == ["cached"] + ["computed"] * 4
    assert results[0][0]["pid"] == os.getpid()  # found cached: not run again
    workers = [result for result, _ in results[1:]]
    assert all(r["met"] for r in workers)  # the two ran at the same time
    assert len({r["pid"] for r in workers} | {os.getpid()}) == 3
    assert all(r["threads"] == max(1, os.cpu_count() // 2) for r in workers)
    broken = [Item("bad", {}, _jobs_helper.fail), Item("good", {}, _jobs_helper.process)]
    executor = LocalExecutor(jobs=2)
    with pytest.raises(ValueError, match="item in bad-"):
        executor.map(tmp_path, broken)
    executor.close()
    with pytest.raises(ValueError, match="--jobs must be >= 1, got 0"):
        LocalExecutor(jobs=0)


@pytest.mark.slow
def test_with_jobs_independent_stages_run_side_by_side(tool, run, tmp_path):
    """--jobs 2: the four stages after repr start together and share two worker processes;
    the item the slot-count ablation shares with the policy stage runs once; the tables
    are those of the one-at-a-time run."""
    lines = []
    results = tool.main(replace(run[0], out=tmp_path / "jobs", jobs=2), echo=lines.append)
    assert {n: s["status"] for n, s in results["stages"].items()} == dict.fromkeys(
        STAGES, "computed"), [s.get("reason") for s in results["stages"].values()]
    later = ("localization", "policy", "action", "ablation")
    first_done = min(i for i, line in enumerate(lines)
                     if any(line.startswith(f"[{n}] done") for n in later))
    assert all(lines.index(f"[{n}] running") < first_done for n in later)
    local = run[1]["stages"]
    for name in ("policy", "action", "ablation"):
        assert [(r.get("representation"), r.get("slots")) for r in
                results["stages"][name]["result"]["rows"]] == \
            [(r.get("representation"), r.get("slots")) for r in local[name]["result"]["rows"]]
    shared = set(results["stages"]["policy"]["items"]) & set(
        k for k in results["stages"]["ablation"]["items"] if k.startswith("ibc-"))
    assert len(shared) == 1  # K=3, seed 0: one folder, one training
    record = json.loads((tmp_path / "jobs" / "items" / shared.pop() / "item.json").read_text())
    assert record["result"]["training_processes"] == 1


@pytest.mark.slow
def test_a_second_job_into_a_folder_in_use_is_refused(tool, run):
    from slots4robots.reproduce import pipeline

    config = run[0]
    busy = f"in use by another reproduce.py job \\(pid {os.getpid()}\\)"
    with pipeline.exclusive(config.out), pytest.raises(ValueError, match=busy):
        tool.main(config, echo=lambda _: None)
    statuses, _ = rerun(tool, config)  # released with its holder
    assert set(statuses.values()) == {"cached"}


@pytest.mark.slow
def test_trainings_run_under_ddp_in_two_gloo_processes(tool, run):
    """--ddp 2 on a CPU: an encoder and a policy each train in two processes (torchrun's
    launcher, gloo); they are items of their own beside the one-process ones."""
    from slots4robots.reproduce import stages
    from slots4robots.reproduce.executor import LocalExecutor

    one = stages.Context(run[0], run[0].out, LocalExecutor())
    ctx = stages.Context(replace(run[0], ddp=2), run[0].out, LocalExecutor())
    items = [stages.encoder(ctx, "policy", "slot"), stages.policy(ctx, "rgb", 4, 0)]
    assert [i.spec["ddp"] for i in items] == [2, 2]
    assert "ddp" not in stages.policy(one, "rgb", 4, 0).spec  # one process: keys as before
    assert items[0].key != stages.encoder(one, "policy", "slot").key
    results = ctx.run(items)
    assert [r["training_processes"] for r in results] == [2, 2]
    assert results[1]["num_episodes"] == 1 and (run[0].out / results[0]["run"]).is_dir()


def test_the_cpu_preset_trains_its_localization_slots_by_the_cpu_recipe(load_tool, tmp_path):
    from slots4robots.reproduce import stages
    from slots4robots.reproduce.presets import cpu

    config = replace(cpu(), out=tmp_path / "cpu")
    ctx = stages.Context(config, tmp_path / "cpu", executor=None)
    slot = stages.encoder(ctx, "bp4", "slot").spec["model_config"]
    assert slot["image_size"] == [96, 192] and slot["train_crop"] == [32, 32]
    assert slot["inference"] == "tiled" and slot["posterior_sigma"] == 0.2
    assert slot["num_slots"] == 8 and slot["implicit"] and slot["slot_noise_steps"] == 3000
    assert stages.encoder(ctx, "bp4", "slot").spec["train"]["steps"] == 18_000
    ae = stages.encoder(ctx, "bp4", "ae").spec
    assert ae["model_config"]["image_size"] == [48, 96] and ae["train"]["steps"] == 2000
    # the policies read the 8-block localization encoders, as results/ibc-cpu's slot row
    bp8 = stages.encoder(ctx, "bp8", "slot")
    assert stages.policy_encoder(ctx, "slot").key == bp8.key
    assert stages.policy(ctx, "slot", 1000, 0).spec["encoder"] == bp8.key
    ablation = [stages.policy_encoder(ctx, "slot", k) for k in config.ablation.slots]
    assert [e.spec["model_config"]["num_slots"] for e in ablation] == [4, 8]
    assert ablation[1].key == bp8.key and ablation[0].spec["model_config"]["train_crop"]
    # with their own encoders (the other presets) the policy's is trained on whole frames
    own = replace(config, repr=replace(config.repr, policy_encoders="own"))
    own_ctx = stages.Context(own, tmp_path / "cpu", executor=None)
    policy = stages.policy_encoder(own_ctx, "slot").spec
    assert policy["model_config"]["train_crop"] is None and policy["data"] == \
        stages.datasets(own_ctx)["policy"].key
    # the policies follow results/policies-cpu's one-frame recipes, each row its own
    training = stages.policy(ctx, "rgb+gtseg", 1000, 0).spec["training"]
    assert training["network"]["goal_object"] and training["network"]["kind"] == "mse"
    assert training["network"]["history"] == 1 and training["measure_gain"]
    assert training["train"]["steps"] == 5000 and training["train"]["batch_size"] == 32
    rgb, slot = (stages.policy(ctx, r, 1000, 0).spec["training"] for r in ("rgb", "slot"))
    assert rgb["train"]["steps"] == slot["train"]["steps"] == 20_000
    assert rgb["network"]["readout_norm"] and not training["network"].get("readout_norm")
    assert rgb["fine_tune"]["kind"] == "ibc" and rgb["fine_tune"]["steps"] == 15_000
    assert "fine_tune" not in training and slot["fine_tune"] == rgb["fine_tune"]
    assert not rgb.get("measure_gain") and training["measure_gain"]  # the energy head acts
    assert (rgb["train"]["augment_shift"], slot["train"]["augment_shift"]) == (4, 2)
    assert slot["network"]["spatial_strides"] == [1, 1]
    # Table V's rows shift what their networks read by the policy recipes' amounts
    shifts = {r: stages.action(ctx, r, 0.25, 0).spec["train"].get("augment_shift", 0)
              for r in (*config.action.representations, *config.action.references)}
    assert shifts == {"rgb": 4, "slot": 2, "rgb+slot": 2, "slot-tokens": 0, "state": 0}
    assert stages.action(ctx, "rgb", 0.25, 0).spec["train"]["ema"] == 0.999
    # the other presets keep the paper's options on their localization slots
    from slots4robots.reproduce.presets import smoke

    smoke_ctx = stages.Context(smoke(), tmp_path / "smoke", executor=None)
    smoke_slot = stages.encoder(smoke_ctx, "bp4", "slot").spec["model_config"]
    assert smoke_slot["train_crop"] is None and smoke_slot["posterior_sigma"] == 0.0
