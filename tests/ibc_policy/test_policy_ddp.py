"""DDP on CPU: two gloo processes under torchrun train one policy; rank 0 alone writes."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from ibc_policy import load_run_policy

SCRIPT = textwrap.dedent("""
    import sys, torch
    sys.path.insert(0, {tests!r})
    from policy_cases import state_config, state_data
    from ibc_policy import TrainConfig, train
    torch.set_num_threads(1)
    config = TrainConfig(steps=6, batch_size=8, counter_examples=8, log_every=3,
                         checkpoint_every=3, device="cpu")
    policy = train(state_config(head_width=16, state_width=16), config, state_data(),
                   {out!r}, resume={resume})
    rank = torch.distributed.get_rank()
    torch.save(dict(policy.state_dict()), {out!r} + f"/rank{{rank}}.pt")
""")


def _torchrun(tmp_path, out, resume=False):
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent), out=str(out),
                                    resume=resume))
    # --standalone: the OS picks a free rendezvous port.
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone",
                    "--nproc-per-node", "2", str(script)], check=True, timeout=300,
                   capture_output=True)


@pytest.mark.slow
def test_two_gloo_processes_train_one_policy(tmp_path):
    out = tmp_path / "run"
    _torchrun(tmp_path, out)
    a = torch.load(out / "rank0.pt", weights_only=True)
    b = torch.load(out / "rank1.pt", weights_only=True)
    for key in a:  # gradients are averaged, so both replicas stay identical
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [3, 6]  # rank 0 logs alone
    saved = load_run_policy(out).state_dict()
    for key in a:
        torch.testing.assert_close(saved[key], a[key])
