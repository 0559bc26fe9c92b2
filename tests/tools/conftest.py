import importlib.util
import runpy
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"
if str(TOOLS) not in sys.path:  # tools import their shared runner, tools/_cli.py
    sys.path.insert(0, str(TOOLS))


@pytest.fixture
def load_tool():
    """Import a script of tools/ as a module."""

    def load(name: str):
        spec = importlib.util.spec_from_file_location(f"tools_{name}", TOOLS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up here
        spec.loader.exec_module(module)
        return module

    return load


@dataclass
class ToolResult:
    """What a tool run in-process ended with, as a subprocess's would read."""

    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def run_script(capsys, monkeypatch):
    """Run a script in this process as ``python SCRIPT ARGS...`` runs it (``__main__``, its
    folder first on sys.path), without the seconds a new interpreter takes to import torch."""

    def run(script: Path, *args) -> ToolResult:
        monkeypatch.setattr(sys, "argv", [str(script), *map(str, args)])
        monkeypatch.setattr(sys, "path", [str(script.parent), *sys.path])
        capsys.readouterr()  # what the test printed before is not the script's
        code = 0
        try:
            runpy.run_path(str(script), run_name="__main__")
        except SystemExit as done:
            code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
        out, err = capsys.readouterr()
        return ToolResult(code, out, err)

    return run


@pytest.fixture
def run_cli(run_script):
    """Run ``tools/NAME.py ARGS...`` in this process (see run_script)."""
    return lambda tool, *args: run_script(TOOLS / f"{tool}.py", *args)
