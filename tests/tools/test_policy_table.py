import json

import pytest


def _evaluation(tmp_path, name, representation, seed, successes, n=10):
    run = tmp_path / f"run-{name}"
    (run / "best").mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({
        "dataset": {"representation": representation, "episodes": 1000},
        "train": {"seed": seed}}))
    out = tmp_path / f"eval-{name}"
    out.mkdir()
    (out / "results.json").write_text(json.dumps({
        "num_episodes": n, "successes": successes, "success_rate": successes / n,
        "settings": {"policy": str(run / "best"), "env": "BlockPush8-v0"}}))
    return out


def test_one_row_per_representation_with_the_seeds_mean_and_std(load_tool, tmp_path):
    tool = load_tool("policy_table")
    evaluations = (_evaluation(tmp_path, "a1", "rgb", 1, 3),
                   _evaluation(tmp_path, "a0", "rgb", 0, 1),
                   _evaluation(tmp_path, "b0", "rgb+gtseg", 0, 8))
    tool.main(tool.Args(evaluations=evaluations, out=tmp_path / "t" / "table.md"))
    rows = json.loads((tmp_path / "t" / "table.json").read_text())["rows"]
    assert [(r["representation"], r["training_seeds"], r["per_seed"]) for r in rows] == [
        ("rgb", [0, 1], [0.1, 0.3]), ("rgb+gtseg", [0], [0.8])]
    assert rows[0]["mean"] == pytest.approx(0.2) and rows[0]["pooled_rate"] == 0.2
    text = (tmp_path / "t" / "table.md").read_text()
    assert "| BlockPush8-v0 | rgb | 1000 | 2 | 20.0 ± 14.1 |" in text
    assert "s0: 10.0, s1: 30.0" in text


def test_a_folder_without_results_or_a_policy_without_its_run_is_named(load_tool, tmp_path):
    tool = load_tool("policy_table")
    with pytest.raises(FileNotFoundError, match="not an eval_policy.py output"):
        tool.main(tool.Args(evaluations=(tmp_path,)))
    evaluation = _evaluation(tmp_path, "x", "rgb", 0, 1)
    (tmp_path / "run-x" / "run.json").unlink()
    with pytest.raises(FileNotFoundError, match="cannot tell its representation"):
        tool.main(tool.Args(evaluations=(evaluation,)))
