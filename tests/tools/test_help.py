"""Every tool and benchmark answers --help with a description and help text on every flag.

Each script runs as a user runs it (`python SCRIPT --help`), in this process, so torch is
imported once for all of them.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = [*sorted(p for p in (ROOT / "tools").glob("*.py") if not p.name.startswith("_")),
           *sorted((ROOT / "benchmarks").glob("*.py"))]

# What tyro appends to a flag's help; a flag whose help is only this has no docstring.
TYRO_NOTE = re.compile(r"\((?:default|required|fixed to|sets)\b(?:[^()]|\([^()]*\))*\)")
SPHINX = re.compile(r"``|:(?:func|class|meth|mod|attr|data|obj|ref|doc|py:\w+):`")
DEBUG_LINE = "Add --debug to see tracebacks."


@pytest.fixture
def help_of(run_script, monkeypatch):
    # Wide, so that tyro seldom wraps a flag's help onto the lines below it.
    monkeypatch.setenv("COLUMNS", "200")
    # tyro draws its boxes in UTF-8 only where stdout's encoding is spelt "utf-8" (a pipe's);
    # pytest's capture spells it "UTF-8".
    monkeypatch.setattr("tyro._fmtlib._FORCE_UTF8_BOXES", True)
    return lambda script: run_script(script, "--help")


def box_lines(text: str) -> list[str]:
    """The content of tyro's option boxes, one line each, its left margin kept."""
    lines = []
    for raw in text.splitlines():
        line = raw.rstrip()
        if line.startswith("│"):
            content = line[1:].removesuffix("│")
            lines.append(content[1:] if content.startswith(" ") else content)
        elif line.startswith(("╭", "╰")):
            lines.append("")  # a box boundary ends the flag before it
    return lines


def flag_help(text: str) -> dict[str, str]:
    """Each flag of a tyro --help (its spec as printed, e.g. "--seed INT") and its help text,
    with the lines it wraps onto joined."""
    flags: dict[str, str] = {}
    current = None
    for line in box_lines(text):
        if line.startswith("-"):  # a flag starts at the box's margin, its wrapped help indented
            spec, _, rest = line.partition("  ")
            if current is not None and current.endswith(",") and not flags[current]:
                del flags[current]  # "--x," wrapped before its "--no-x": one flag
                spec = f"{current} {spec.strip()}"
            current = spec.strip()
            flags[current] = rest.strip()
        elif current is not None and line.startswith(" ") and line.strip():
            flags[current] = f"{flags[current]} {line.strip()}".strip()
        else:  # a group's description, a rule or the end of a box
            current = None
    return flags


def description(text: str) -> list[str]:
    """The lines between tyro's usage line(s) and its first option box."""
    head = text.split("╭", 1)[0]
    _, _, after_usage = head.strip().partition("\n\n")
    return [line.strip() for line in after_usage.splitlines()
            if line.strip() and line.strip() != DEBUG_LINE]


def test_parser_reads_tyro_help():
    text = """usage: x.py [-h] [OPTIONS]

What x does.

╭─ options ─────────────────────────────────╮
│ -h, --help            show this help message and exit │
│ --seed INT            Reset seed. (default: 3)        │
│ --env {A,B}                                           │
│                       Environment id. (default: A)    │
│ --out PATH            (default: out/x.png)            │
│ --data PATH           (required)                      │
│ --fast,                                               │
│ --no-fast                                             │
│                       Skip checks. (default: False)   │
╰───────────────────────────────────────────────╯
╭─ probe options ─────────────────────────────╮
│ Training of a probe.                                  │
│ ───────────────────────────────────────────────────── │
│ --probe.layers INT                                    │
│                       (default: 2)                    │
╰───────────────────────────────────────────────╯
"""
    flags = flag_help(text)
    assert {k: TYRO_NOTE.sub("", v).strip() for k, v in flags.items()} == {
        "-h, --help": "show this help message and exit", "--seed INT": "Reset seed.",
        "--env {A,B}": "Environment id.", "--out PATH": "", "--data PATH": "",
        "--fast, --no-fast": "Skip checks.", "--probe.layers INT": ""}
    assert description(text) == ["What x does."]


def test_every_script_is_covered():
    names = {f"{p.parent.name}/{p.name}" for p in SCRIPTS}
    assert {"tools/collect_demos.py", "benchmarks/env_throughput.py"} <= names


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_help(help_of, script):
    result = help_of(script)
    assert result.returncode == 0, f"--help exited {result.returncode}:\n{result.stderr[-3000:]}"
    text = result.stdout
    summary = ast.get_docstring(ast.parse(script.read_text())).splitlines()[0]
    lines = description(text)
    assert lines, f"no description in:\n{text}"
    assert " ".join(summary.split()) in " ".join(" ".join(lines).split()), \
        "the description is not the module docstring"
    flags = flag_help(text)
    assert flags, f"found no flags in:\n{text}"
    bare = [flag for flag, words in flags.items() if not TYRO_NOTE.sub("", words).strip()]
    assert not bare, f"flags without help text: {bare}"
    markup = sorted(set(SPHINX.findall(text)))
    assert not markup, f"Sphinx markup in the help: {markup}"
