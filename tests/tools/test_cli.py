"""slots4robots.cli: every tool ends a failure with one `error:` line and a status, not a trace."""

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent('''
    from dataclasses import dataclass
    from slots4robots.cli import run_tool

    @dataclass
    class Args:
        fail: str = "none"
        """What to raise."""
        size: int = 1
        """Checked by the config itself."""

        def __post_init__(self):
            if self.size < 1:
                raise ValueError(f"size must be >= 1, got {self.size}")

    def main(args):
        errors = {"value": ValueError("--x must be > 0, got -1"), "interrupt": KeyboardInterrupt(),
                  "missing": FileNotFoundError(2, "No such file or directory", "data/x"),
                  "bug": ZeroDivisionError("division by zero")}
        if args.fail in errors:
            raise errors[args.fail]
        print("ok")

    run_tool(main, Args, description="A test tool.")
''')


def run(tmp_path, *flags):
    script = tmp_path / "tool.py"
    script.write_text(SCRIPT)
    return subprocess.run([sys.executable, str(script), *flags], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize(("fail", "status", "line"), [
    ("value", 2, "error: --x must be > 0, got -1"),
    ("missing", 2, "error: [Errno 2] No such file or directory: 'data/x'"),
    ("interrupt", 130, "error: interrupted (rerun the same command to resume where it can)"),
    ("bug", 1, "error: ZeroDivisionError: division by zero (rerun with --debug for the "
               "traceback)"),
])
def test_failures_end_in_one_line_and_a_status(tmp_path, fail, status, line):
    result = run(tmp_path, "--fail", fail)
    assert result.returncode == status
    assert result.stderr.strip().splitlines() == [line]
    assert "Traceback" not in result.stderr


def test_a_value_the_config_refuses_ends_in_one_line_not_tyros_box(tmp_path):
    result = run(tmp_path, "--size", "0")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == ["error: size must be >= 1, got 0"]


def test_debug_shows_the_traceback(tmp_path):
    result = run(tmp_path, "--fail", "value", "--debug")
    assert result.returncode == 1  # the exception propagates
    assert "Traceback" in result.stderr and "ValueError: --x must be > 0" in result.stderr


def test_success_and_help(tmp_path):
    assert run(tmp_path).stdout.strip() == "ok"
    help_text = run(tmp_path, "--help").stdout
    assert "A test tool." in help_text and "--debug" in help_text
