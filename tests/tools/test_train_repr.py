"""tools/train_repr.py end to end on a tiny dataset: a rerun into the same --out is refused
before the data is loaded, --resume continues, --overwrite starts over."""

import json

import pytest

from push_env.collect import CollectConfig, collect
from slot_repr.checkpoint import RunExistsError, load_model
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.training import TrainConfig


def test_rerun_refuses_resume_continues_overwrite_starts_over(load_tool, tmp_path,
                                                              monkeypatch):
    tool = load_tool("train_repr")
    data, out = tmp_path / "bp1", tmp_path / "run"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(16, 32), out=data))
    slot = SlotAttentionConfig(image_size=(16, 32), num_slots=2, channels=4, slot_dim=4,
                               mlp_hidden=4, decoder_grid=(4, 8), decoder_channels=4)

    def run(steps, **kwargs):
        config = TrainConfig(steps=steps, batch_size=2, warmup_steps=0, checkpoint_every=1,
                             eval_every=1, image_every=1, eval_frames=2, device="cpu")
        tool.main(tool.Args(model=slot, data=data, out=out, heldout=0.5, train=config,
                            **kwargs))

    run(2)
    assert (out / "masks_00000002.png").exists()
    # the frames as training reads them: written once (train and held-out), then reused
    cached = sorted(p.name.split("-")[0] for p in (data / "frame_cache").glob("*.npy"))
    assert cached == ["rgb", "rgb"]
    written = {p: p.stat().st_mtime_ns for p in (data / "frame_cache").iterdir()}
    with monkeypatch.context() as m:
        m.setattr(tool, "open_demos", lambda *a: pytest.fail("loaded the data to refuse"))
        with pytest.raises(RunExistsError, match="--resume"):
            run(3)
    run(3, resume=True)
    assert load_model(out)[1]["step"] == 3
    assert {p: p.stat().st_mtime_ns for p in (data / "frame_cache").iterdir()} == written
    run(1, overwrite=True)
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1] and sorted(p.name for p in out.glob("masks_*")) == ["masks_00000001.png"]
    # Every checkpoint records the split it trained on: DemoDataset.split's, the same test
    # episodes eval_localization scores with the same fraction.
    from push_env.data import open_demos

    saved = load_model(out)[1]["data"]
    assert saved["path"] == str(data) and saved["env_id"] == "BlockPush1-v0"
    ds = open_demos(data)
    assert saved["split"] == ds.split(test_fraction=0.5).record()
    assert saved["split"]["episodes"]["test"] == {"count": 1, "ranges": [[1, 2]]}


def test_resume_refuses_another_dataset_or_split_and_a_second_run(load_tool, tmp_path):
    from slot_repr.training import SettingsChangedError
    from slots4robots.run_lock import FolderInUseError, run_lock

    tool = load_tool("train_repr")
    first, other, out = tmp_path / "a", tmp_path / "b", tmp_path / "run"
    for seed, data in ((0, first), (7, other)):  # the same size, other episodes
        collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(16, 32),
                              out=data, seed=seed))
    slot = SlotAttentionConfig(image_size=(16, 32), num_slots=2, channels=4, slot_dim=4,
                               mlp_hidden=4, decoder_grid=(4, 8), decoder_channels=4)

    def run(data=first, heldout=0.5, resume=True):
        config = TrainConfig(steps=2, batch_size=2, warmup_steps=0, checkpoint_every=1,
                             eval_every=1, image_every=0, eval_frames=2, device="cpu")
        tool.main(tool.Args(model=slot, data=data, out=out, heldout=heldout, train=config,
                            resume=resume))

    run(resume=False)
    with pytest.raises(SettingsChangedError, match=r"data\.episode_seeds"):
        run(data=other)
    with pytest.raises(SettingsChangedError, match=r"data\.split"):
        run(heldout=0.4)  # the same one episode held out, by another rule
    with run_lock(out, "another train_repr"), pytest.raises(FolderInUseError,
                                                            match="another train_repr"):
        run()
    run()  # the same data and settings resume
    assert not (tmp_path / "a" / ".lock").exists()
