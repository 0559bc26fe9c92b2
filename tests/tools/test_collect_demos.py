"""tools/collect_demos.py from the command line: one `error:` line and an exit status, never a
traceback; bad input leaves nothing behind; Ctrl-C exits 130 and the same command resumes."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from push_env.collect import CollectConfig, collect

TOOL = Path(__file__).resolve().parents[2] / "tools" / "collect_demos.py"
ARGS = ("--env", "BlockPush1-v0", "--image-size", "32", "64")


@pytest.fixture
def collect_cli(run_cli):
    """collect_demos in-process, on a tiny BlockPush1."""
    return lambda *args: run_cli("collect_demos", *ARGS, *args)


def error_line(stderr: str) -> str:
    """The one `error:` line, all of stderr."""
    assert stderr.startswith("error:") and stderr.count("\n") == 1, stderr
    return stderr.rstrip("\n")


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "two"
    collect(CollectConfig(env="BlockPush1-v0", image_size=(32, 64), num_episodes=2, out=out))
    return out


@pytest.mark.parametrize(("args", "named"), [
    (("--image-size", "0", "0"), "got (0, 0)"),
    (("--num-episodes", "0"), "num_episodes must be >= 1, got 0"),
    (("--workers", "0"), "workers must be >= 1, got 0"),
    (("--seed", "-1"), "seed must be >= 0, got -1"),
    (("--noise-std", "nan"), "noise_std must be finite and >= 0, got nan"),
])
def test_bad_settings_are_one_line_and_leave_no_folder(collect_cli, tmp_path, args, named):
    out = tmp_path / "never"
    result = collect_cli("--out", out, *args)
    assert result.returncode == 2
    assert named in error_line(result.stderr)
    assert not out.exists()


def test_unknown_env_is_refused_by_the_parser_with_the_choices(collect_cli, tmp_path):
    """--env is a choice (EnvId): tyro refuses it with its usage box, before any work."""
    out = tmp_path / "never"
    result = collect_cli("--out", out, "--env", "BlockPush3-v0")
    assert result.returncode == 2
    assert "BlockPush3-v0" in result.stderr and "BlockPush8-v0" in result.stderr
    assert "Traceback" not in result.stderr and not out.exists()


def test_out_that_is_a_file(collect_cli, tmp_path):
    out = tmp_path / "notes.txt"
    out.write_text("mine")
    result = collect_cli("--out", out, "--num-episodes", "1")
    assert result.returncode == 2
    assert "is a file, not a dataset folder" in error_line(result.stderr)
    assert out.read_text() == "mine"


@pytest.mark.parametrize(("args", "named"), [
    (("--seed", "3", "--num-episodes", "2"), "seed=0 (now 3)"),
    (("--num-episodes", "1"), "holds 2 episodes, more than the 1 asked for"),
])
def test_a_collection_that_does_not_match_is_refused(collect_cli, tmp_path, collected, args, named):
    out = tmp_path / "copy"
    shutil.copytree(collected, out)
    result = collect_cli("--out", out, *args)
    assert result.returncode == 2
    assert named in error_line(result.stderr)


def test_the_same_command_repairs_and_says_so(collect_cli, tmp_path, collected):
    out = tmp_path / "copy"
    shutil.copytree(collected, out)
    part = out / "data" / "1" / "part-0.arrow"
    part.write_bytes(part.read_bytes()[:100])
    result = collect_cli("--out", out, "--num-episodes", "2")
    assert result.returncode == 0, result.stderr
    assert "2 episodes (0 new" in result.stdout
    assert "1 damaged or missing collected again" in result.stdout
    assert part.read_bytes() == (collected / "data" / "1" / "part-0.arrow").read_bytes()


@pytest.mark.slow
def test_ctrl_c_exits_130_in_one_line_and_the_same_command_resumes(tmp_path):
    """Ctrl-C in a terminal signals the whole process group, workers included."""
    out = tmp_path / "interrupted"
    args = [sys.executable, str(TOOL), *ARGS, "--num-episodes", "6", "--workers", "2",
            "--out", str(out)]
    # a suite started in the background (`cmd &`) ignores SIGINT, and children inherit that
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    state = out / "collection.json"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and json.loads(state.read_text())["episodes"] >= 1:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)
    assert json.loads(state.read_text())["episodes"] < 6, "the interrupt should land mid-run"
    assert proc.returncode == 130
    assert "Traceback" not in stderr  # the progress bar, then one line
    assert stderr.splitlines()[-1].startswith("error: interrupted")
    resumed = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{out}: 6 episodes" in resumed.stdout
