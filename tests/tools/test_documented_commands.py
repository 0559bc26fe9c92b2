"""Every `uv run tools/...` command written in the README, docs/ and results/ READMEs parses as
the tool parses it today: a renamed or removed flag shows here, not to a reader who copies the
command. Commands with placeholders (RUN, $SEED, <...>, BlockPushN) are skipped. The shell
scripts under results/ run, with a `uv` that records its arguments in place of the real one,
so the commands they build (variables expanded, loops run) parse too (or, for a results/
script they run, name one that is there)."""

import json
import os
import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import tyro

import slots4robots.cli

ROOT = Path(__file__).resolve().parents[2]
PLACEHOLDER = re.compile(r"\$|<|\.\.\.|\b[A-Z][A-Z0-9_]+\b|BlockPushN")


def _commands() -> list[tuple[str, str, list[str]]]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted(ROOT.glob("packages/*/README.md")), *sorted(ROOT.glob("results/**/*.md"))]
    found = []
    for path in files:
        text = path.read_text()
        blocks = re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S)
        for block in blocks:
            for line in block.replace("\\\n", " ").splitlines():
                line = line.split(" #")[0].strip()
                match = re.search(r"uv run tools/(\w+)\.py(.*)", line)
                if match and not PLACEHOLDER.search(match.group(2)):
                    where = f"{path.relative_to(ROOT)}: {match.group(0)[:60]}"
                    found.append((where, match.group(1), match.group(2).split()))
    return found


COMMANDS = _commands()


def test_the_docs_hold_commands_to_check():
    assert len(COMMANDS) > 30 and {tool for _, tool, _ in COMMANDS} >= {
        "reproduce", "train_policy", "eval_policy", "train_repr", "collect_demos"}


def _assert_parses(monkeypatch, capsys, tool, args):
    parsed = []

    def parse_only(main, config_type, description=None, log_level=None, config=(),
                   parse=None, interrupt_hint=None):
        argv = sys.argv[1:]
        parsed.append(parse(argv) if parse is not None else
                      tyro.cli(config_type, args=argv, config=config))

    monkeypatch.setattr(slots4robots.cli, "run_tool", parse_only)
    monkeypatch.setattr(sys, "argv", [f"tools/{tool}.py", *args])
    try:
        runpy.run_path(str(ROOT / "tools" / f"{tool}.py"), run_name="__main__")
    except SystemExit as done:
        pytest.fail(f"tools/{tool}.py {' '.join(args)} does not parse (status {done.code}):\n"
                    f"{capsys.readouterr().err[-1500:]}")
    assert len(parsed) == 1


@pytest.mark.parametrize(("tool", "args"), [c[1:] for c in COMMANDS],
                         ids=[c[0] for c in COMMANDS])
def test_a_documented_command_parses(monkeypatch, capsys, tool, args):
    _assert_parses(monkeypatch, capsys, tool, args)


SCRIPTS = sorted(ROOT.glob("results/**/*.sh"))


def _recorded_commands(script: Path, tmp_path: Path) -> list[list[str]]:
    """What ``bash SCRIPT`` asks ``uv`` to run (its Example line's arguments, else the block
    counts of its Usage line), with a ``uv`` that records its arguments and does nothing."""
    log, fake = tmp_path / "uv.jsonl", tmp_path / "bin" / "uv"
    fake.parent.mkdir()
    fake.write_text(f"#!{sys.executable}\nimport json, sys\n"
                    f"open({str(log)!r}, 'a').write(json.dumps(sys.argv[1:]) + '\\n')\n")
    fake.chmod(0o755)
    text = script.read_text()
    usage = (re.search(r"Example: bash \S+ (.+)", text)
             or re.search(r"Usage: bash \S+ ((?:\d+ ?)+)", text))
    env = {**os.environ, "PATH": f"{fake.parent}{os.pathsep}{os.environ['PATH']}"}
    subprocess.run(["bash", str(script), *(usage.group(1).split() if usage else [])],
                   cwd=ROOT, env=env, check=True, timeout=60)
    return [json.loads(line) for line in log.read_text().splitlines()]


@pytest.mark.parametrize("script", SCRIPTS, ids=[str(p.relative_to(ROOT)) for p in SCRIPTS])
def test_a_results_script_runs_commands_that_parse(monkeypatch, capsys, tmp_path, script):
    commands = _recorded_commands(script, tmp_path)
    assert commands, f"{script} ran no uv command"
    for argv in commands:
        assert argv[0] == "run", argv
        if re.fullmatch(r"results/[\w/.-]+\.py", argv[1]):  # a study's own script: it is there
            assert (ROOT / argv[1]).is_file(), argv
            continue
        assert re.fullmatch(r"tools/\w+\.py", argv[1]), argv
        _assert_parses(monkeypatch, capsys, Path(argv[1]).stem, argv[2:])
