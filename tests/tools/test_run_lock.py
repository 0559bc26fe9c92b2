"""The run-folder lock: one holder at a time, and a dead holder's lock taken over and said so."""

import json
import logging
import subprocess
import sys

import pytest

from slots4robots.run_lock import LOCK_FILE, FolderInUseError, run_lock


def test_a_second_holder_is_refused_with_the_first_ones_name(tmp_path):
    with (run_lock(tmp_path / "run", "train_policy"),
          pytest.raises(FolderInUseError, match=r"in use by train_policy \(pid \d+\)"),
          run_lock(tmp_path / "run", "eval_policy")):
        pass
    with run_lock(tmp_path / "run", "eval_policy"):  # free again once the first one ends
        pass


def test_the_lock_of_a_killed_process_is_taken_over_and_reported(tmp_path, caplog):
    folder = tmp_path / "run"
    folder.mkdir()
    # A holder killed by SIGKILL: the kernel drops its flock; its pid stays in the file.
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    (folder / LOCK_FILE).write_text(json.dumps({"pid": pid, "tool": "collect_demos"}))
    with caplog.at_level(logging.WARNING), run_lock(folder, "collect_demos"):
        held = json.loads((folder / LOCK_FILE).read_text())
    assert f"taking over the lock of collect_demos (pid {pid})" in caplog.text
    assert held["tool"] == "collect_demos" and held["pid"] != pid
