import contextlib
import importlib.util
import io
import runpy
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def import_tool(name: str):
    """A script of tools/ as a module (by its path: tools import only the packages)."""
    spec = importlib.util.spec_from_file_location(f"tools_{name}", TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up here
    spec.loader.exec_module(module)
    return module


def tool_body(name: str):
    """What a tool runs: its ``slots4robots.jobs`` module when it has one (the script is then
    its command line only), else the script itself."""
    try:
        return importlib.import_module(f"slots4robots.jobs.{name}")
    except ModuleNotFoundError:
        return import_tool(name)


@pytest.fixture
def load_tool():
    """A tool's body as a module (tool_body)."""
    return tool_body


@dataclass
class ToolResult:
    """What a tool run in-process ended with, as a subprocess's would read."""

    returncode: int
    stdout: str
    stderr: str


def run_script_here(script: Path, *args) -> ToolResult:
    """Run a script in this process as ``python SCRIPT ARGS...`` runs it (``__main__``, its
    folder first on sys.path), without the seconds a new interpreter takes to import torch;
    its output is captured (and usable in module-scope fixtures, unlike capsys)."""
    out, err = io.StringIO(), io.StringIO()
    argv, path = sys.argv, sys.path
    sys.argv, sys.path = [str(script), *map(str, args)], [str(script.parent), *sys.path]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(str(script), run_name="__main__")
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
    finally:
        sys.argv, sys.path = argv, path
    return ToolResult(code, out.getvalue(), err.getvalue())


def run_tool_here(tool: str, *args) -> ToolResult:
    """``tools/NAME.py ARGS...`` in this process (see run_script_here)."""
    return run_script_here(TOOLS / f"{tool}.py", *args)


@pytest.fixture
def run_script():
    return run_script_here


@pytest.fixture
def run_cli():
    return run_tool_here
