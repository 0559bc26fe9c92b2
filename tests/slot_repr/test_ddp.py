"""DDP on CPU: two gloo processes under torchrun train one model, and rank 0 checkpoints it."""

import json
import subprocess
import sys
import textwrap

import pytest

from slot_repr.checkpoint import load_model

SCRIPT = textwrap.dedent("""
    import sys, torch
    sys.path.insert(0, {tests!r})
    from synthetic import squares
    from slot_repr.slot_autoencoder import SlotAttentionConfig
    from slot_repr.training import TrainConfig, train
    torch.set_num_threads(1)
    frames, ids = squares(48)
    config = SlotAttentionConfig(image_size=(16, 32), num_slots=3, channels=8, slot_dim=8,
                                 mlp_hidden=16, decoder_grid=(4, 8), decoder_channels=8)
    model = train(config, TrainConfig(steps=4, batch_size=4, warmup_steps=0,
                  checkpoint_every=2, eval_every=2, image_every=0, eval_frames=8, device="cpu"),
                  {out!r}, frames[:32], frames[32:], ids[32:])
    rank = torch.distributed.get_rank()
    torch.save({{k: v for k, v in model.state_dict().items()}}, {out!r} + f"/rank{{rank}}.pt")
""")


@pytest.mark.slow
def test_two_gloo_processes_train_in_lockstep(tmp_path):
    script = tmp_path / "ddp_train.py"
    out = tmp_path / "run"
    script.write_text(SCRIPT.format(tests=str(__import__("pathlib").Path(__file__).parent),
                                    out=str(out)))
    # --standalone: a rendezvous on localhost at a port the OS picks free, so two runs (or
    # anything else on the machine) never collide on a fixed port.
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone",
                    "--nproc-per-node", "2", str(script)], check=True, timeout=300,
                   capture_output=True)
    import torch

    a = torch.load(out / "rank0.pt", weights_only=True)
    b = torch.load(out / "rank1.pt", weights_only=True)
    for key in a:  # gradients are averaged, so both replicas stay identical
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    model, config = load_model(out)
    assert config["step"] == 4
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [2, 4]  # rank 0 logs alone
    torch.testing.assert_close(model.state_dict()["slots_init.slots"], a["slots_init.slots"])
