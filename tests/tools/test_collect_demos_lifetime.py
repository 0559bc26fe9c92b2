"""tools/collect_demos.py and its processes: one collection per folder; the workers end with
the main process, even when it is killed; SIGTERM is an interrupt."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_tool_here

from slots4robots.run_lock import run_lock

TOOL = Path(__file__).resolve().parents[2] / "tools" / "collect_demos.py"
ARGS = ["--env", "BlockPush1-v0", "--image-size", "16", "32"]


def test_a_second_collection_into_a_folder_in_use_is_refused(tmp_path):
    import minari

    from push_env.data import open_demos

    out = tmp_path / "demos"

    def run():
        return run_tool_here("collect_demos", *ARGS, "--num-episodes", "1", "--out", str(out))

    with run_lock(out, "collect_demos"):
        refused = run()
    assert refused.returncode == 2
    assert refused.stderr == (f"error: {out} is in use by collect_demos (pid "
                              f"{os.getpid()}); wait for it to end or use another folder\n")
    assert [p.name for p in out.iterdir()] == [".lock"]  # nothing was collected
    assert run().returncode == 0  # the lock file left in the folder is no foreign file to
    assert run().returncode == 0  # the collection, its resume (nothing left), the reader or Minari
    assert open_demos(out).num_episodes == 1
    assert minari.MinariDataset(out / "data").total_episodes == 1


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; its new parent has not reaped it yet


def _start(out: Path) -> tuple[subprocess.Popen, list[int]]:
    """collect_demos with 2 workers, once it has collected an episode; and its workers."""
    proc = subprocess.Popen([sys.executable, str(TOOL), *ARGS, "--num-episodes", "40",
                             "--workers", "2", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    state, deadline = out / "collection.json", time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and json.loads(state.read_text())["episodes"] >= 1:
            break
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) >= 2, "the collection should be running"
    return proc, workers


def _left_after(pids: list[int], seconds: float) -> list[int]:
    """Those of ``pids`` still running after ``seconds``; killed, so a failure leaks none."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(map(_alive, pids)):
        time.sleep(0.1)
    left = [p for p in pids if _alive(p)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_of_the_main_process_ends_its_workers(tmp_path):
    proc, workers = _start(tmp_path / "killed")
    proc.kill()
    proc.wait(timeout=30)  # not its pipes: workers left behind would hold them open
    assert _left_after(workers, 5) == []
    proc.communicate(timeout=30)


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_is_an_interrupt_with_one_line_and_status_130(tmp_path):
    proc, workers = _start(tmp_path / "terminated")
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    assert _left_after(workers, 5) == []
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert "Traceback" not in stderr  # the progress bar, then one line
    assert stderr.splitlines()[-1].startswith("error: interrupted")
