"""Every `uv run tools/...` command written in the README, docs/ and results/ (READMEs and
scripts) parses as the tool parses it today: a renamed or removed flag shows here, not to a
reader who copies the command. Commands with placeholders (RUN, $SEED, <...>, BlockPushN) are
skipped."""

import re
import runpy
import sys
from pathlib import Path

import pytest
import tyro

import slots4robots.cli

ROOT = Path(__file__).resolve().parents[2]
PLACEHOLDER = re.compile(r"\$|<|\.\.\.|\b[A-Z][A-Z0-9_]+\b|BlockPushN")


def _commands() -> list[tuple[str, str, list[str]]]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted(ROOT.glob("packages/*/README.md")), *sorted(ROOT.glob("results/**/*.md")),
             *sorted(ROOT.glob("results/**/*.sh"))]
    found = []
    for path in files:
        text = path.read_text()
        blocks = re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S) if path.suffix == ".md" \
            else [text]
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


@pytest.mark.parametrize(("tool", "args"), [c[1:] for c in COMMANDS],
                         ids=[c[0] for c in COMMANDS])
def test_a_documented_command_parses(monkeypatch, capsys, tool, args):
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
