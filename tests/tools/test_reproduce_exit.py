"""tools/reproduce.py's exit status: a failed stage still writes the report, then exits 1."""

import sys

import pytest

from slots4robots.cli import run_tool
from slots4robots.reproduce.presets import Config


def test_a_failed_stage_writes_the_report_and_exits_1_naming_it(load_tool, tmp_path,
                                                                monkeypatch, capsys):
    tool = load_tool("reproduce")
    from slots4robots.reproduce import stages

    def broken(ctx):
        raise ValueError("no demonstrations here")

    monkeypatch.setitem(stages.STAGE_FUNCTIONS, "collect", broken)
    out = tmp_path / "run"
    monkeypatch.setattr(sys, "argv", ["reproduce.py", "test", "--out", str(out),
                                      "--stages", "collect"])
    with pytest.raises(SystemExit) as exit_:
        run_tool(tool.command, Config, parse=tool.parse)
    assert exit_.value.code == 1
    captured = capsys.readouterr()
    assert "[collect] failed: ValueError: no demonstrations here" in captured.out
    assert captured.err.startswith("error: stage collect failed")
    assert captured.err.count("\n") == 1
    assert "no demonstrations here" in (out / "report.md").read_text()
    assert (out / "results.json").is_file()
