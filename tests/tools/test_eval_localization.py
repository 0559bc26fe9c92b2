"""tools/eval_localization.py end to end on a tiny dataset with untrained tiny encoders, and
what it is built from: slot_repr.probe_study (probe frames, one probe scored) and
slot_repr.localization_results (one result file per block count and representation)."""

import json
import multiprocessing as mp
import os

import numpy as np
import pytest
import torch

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from push_env.geometry import BOARD_DEPTH
from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig, probe_study, save_checkpoint
from slot_repr import localization_results as store
from slot_repr.autoencoder import AutoencoderConfig, ConvAutoencoder
from slot_repr.checkpoint import load_model
from slot_repr.localization import ProbeConfig, fit_probe
from slot_repr.moco import MoCo, MoCoConfig
from slot_repr.probe_study import ProbeData, probe_data, probe_one

SIZE = (32, 48)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("loc")
    data = root / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=10, image_size=SIZE, out=data,
                          segmentation=True))
    torch.manual_seed(0)
    tiny = {"image_size": (16, 32), "channels": 8}
    models = {
        "slot": SlotAttentionAutoEncoder(SlotAttentionConfig(
            **tiny, num_slots=3, slot_dim=8, mlp_hidden=8, decoder_channels=8,
            decoder_grid=(4, 8))),
        "ae": ConvAutoencoder(AutoencoderConfig(**tiny, decoder_channels=8, decoder_grid=(4, 8))),
        "moco": MoCo(MoCoConfig(**tiny, queue_size=16)),
    }
    for name, model in models.items():
        save_checkpoint(root / name, model, step=0)
    save_checkpoint(root / "slot2", models["slot"], step=1)
    return root, data


def _args(tool, root, data, out, **kwargs):
    probe = ProbeConfig(hidden=16, steps=30, eval_every=10)
    kwargs = {"slot": (str(root / "slot"),), "ae": (str(root / "ae"),),
              "moco": (str(root / "moco"),), "probe": probe, "pixel_probe": probe,
              "frame_stride": 2, "pixel_size": (16, 32), "val_fraction": 0.2,
              "test_fraction": 0.2, "device": "cpu", **kwargs}
    return tool.Args(data=(data,), out=out, **kwargs)


def _record(out, rep):
    return json.loads(store.result_path(out, 1, rep).read_text())


def test_study_writes_one_file_per_result_tables_plot_and_resumes(load_tool, study, tmp_path,
                                                                  monkeypatch):
    tool = load_tool("eval_localization")
    root, data = study
    out = tmp_path / "out"
    results = tool.main(_args(tool, root, data, out))
    reps = results["datasets"]["1"]["representations"]
    assert list(reps) == list(tool.REPRESENTATIONS)
    split = open_demos(data).split(0.2, 0.2).record()
    for name, record in reps.items():
        assert record == _record(out, name)  # the summary is the files
        assert set(record["pck"]) == {"mean", "effector", "blue_cube"}
        assert record["pck"]["mean"] == pytest.approx(
            (record["pck"]["effector"] + record["pck"]["blue_cube"]) / 2)
        assert record["split"] == split and record["frames"]["test"] > 0
        assert record["source"] == {"data": str(data), "env_id": "BlockPush1-v0",
                                    "episodes": 10}
    assert reps["slot"]["encoder"] == str(root / "slot" / "step_00000000")
    assert reps["gt-seg"]["encoder"] is None
    # GT centres of mass locate the effector far better than an untrained slot model does.
    assert reps["gt-seg"]["error_cm"]["effector"] < reps["slot"]["error_cm"]["effector"]
    assert json.loads((out / "results.json").read_text()) == results
    table = (out / "tables.md").read_text()
    assert "| *slot (paper)* | *95.8* | *97.2* | *94.4* |" in table.splitlines()
    assert (out / "pck_vs_blocks.png").stat().st_size > 1000

    # A rerun with the same settings trains nothing and gives the same results.
    monkeypatch.setattr(probe_study, "fit_probe", lambda *a, **k: pytest.fail("retrained"))
    assert tool.main(_args(tool, root, data, out)) == results
    # Other settings or encoders are refused unless --overwrite, naming what differs.
    with pytest.raises(ValueError, match="differ: settings.frame_stride"):
        tool.main(_args(tool, root, data, out, frame_stride=3))
    save_checkpoint(root / "ae2", load_model(root / "ae")[0], step=1)  # trained further
    with pytest.raises(ValueError, match="results of ae came from another"):
        tool.main(_args(tool, root, data, out, ae=(str(root / "ae2"),)))
    # With --overwrite a new encoder redoes only the results it feeds.
    retrained = []
    monkeypatch.setattr(probe_study, "fit_probe", lambda kind, *a, **k: retrained.append(kind)
                        or fit_probe(kind, *a, **k))
    tool.main(_args(tool, root, data, out, slot=(str(root / "slot2"),), overwrite=True))
    assert retrained == ["mlp", "slots"]
    assert _record(out, "slot")["encoder"] == _record(out, "slot-matched")["encoder"] == str(
        root / "slot2" / "step_00000001")
    # A run folder stands for its latest checkpoint: trained further, it is another encoder.
    save_checkpoint(root / "slot2", SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(16, 32), channels=8, num_slots=3, slot_dim=8, mlp_hidden=8,
        decoder_channels=8, decoder_grid=(4, 8))), step=5)
    with pytest.raises(ValueError, match="slot: .*slot2/step_00000001 -> .*slot2/step_00000005"):
        tool.main(_args(tool, root, data, out, slot=(str(root / "slot2"),)))
    assert _record(out, "ae") == reps["ae"] and _record(out, "gt-matched") == reps["gt-matched"]
    store.result_path(out, 1, "ae").write_text("{")
    with pytest.raises(ValueError, match="not a localization result file"):
        tool.main(_args(tool, root, data, out))


def _fast(tool, root, data, out, **kwargs):
    return _args(tool, root, data, out, only=("gt-seg",), **kwargs)


def test_changed_settings_recompute_with_overwrite(load_tool, study, tmp_path, monkeypatch):
    tool = load_tool("eval_localization")
    root, data = study
    out = tmp_path / "out"
    tool.main(_args(tool, root, data, out, only=("gt-seg", "pixels")))
    tool.main(_fast(tool, root, data, out, frame_stride=3, overwrite=True))
    assert _record(out, "gt-seg")["settings"]["frame_stride"] == 3
    # The pixels result of the old settings went when the new one was saved: no mixed table.
    assert not store.result_path(out, 1, "pixels").exists()
    # The files are of the new settings now: their rerun resumes instead of refusing.
    monkeypatch.setattr(probe_study, "fit_probe", lambda *a, **k: pytest.fail("retrained"))
    tool.main(_fast(tool, root, data, out, frame_stride=3))
    monkeypatch.undo()
    # What is not a result file is replaced with --overwrite, as the refusal says.
    store.result_path(out, 1, "gt-seg").write_text("{")
    results = tool.main(_fast(tool, root, data, out, overwrite=True))
    assert list(results["datasets"]["1"]["representations"]) == ["gt-seg"]
    assert _record(out, "gt-seg")["settings"]["frame_stride"] == 2


def test_side_by_side_writers_both_survive_and_a_crash_leaves_no_half_file(
        load_tool, study, tmp_path, monkeypatch):
    tool = load_tool("eval_localization")
    root, data = study
    out = tmp_path / "out"
    real = probe_study.probe_one
    # Run B (pixels) saves its result while run A (gt-seg) is probing, after A looked at OUT.
    calls = []

    def probe_then_other_run(*a, **k):
        if not calls:
            calls.append(1)
            tool.main(_args(tool, root, data, out, only=("pixels",)))
        return real(*a, **k)

    monkeypatch.setattr(tool, "probe_one", probe_then_other_run)
    results = tool.main(_fast(tool, root, data, out))
    assert list(results["datasets"]["1"]["representations"]) == ["pixels", "gt-seg"]
    monkeypatch.undo()
    before = {p: p.read_bytes() for p in out.rglob("*.json")}

    def crash(src, dst):
        raise OSError("killed")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="killed"):
        tool.main(_args(tool, root, data, out, only=("gt-matched",)))
    monkeypatch.undo()
    assert {p: p.read_bytes() for p in out.rglob("*.json")} == before
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def _write_many(out, rep, n):
    for i in range(n):
        store.save_result(out, {"blocks": 4, "representation": rep, "settings": {},
                                "source": {}, "encoder": None, "pck": {"mean": float(i)}})


@pytest.mark.slow
def test_concurrent_processes_writing_other_representations_keep_both(tmp_path):
    ctx = mp.get_context("spawn")
    workers = [ctx.Process(target=_write_many, args=(tmp_path, rep, 30)) for rep in ("a", "b")]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert [w.exitcode for w in workers] == [0, 0]
    records = [store.read_result(p) for p in store.result_files(tmp_path)]
    assert [(r["representation"], r["pck"]["mean"]) for r in records] == [("a", 29.0),
                                                                           ("b", 29.0)]


def test_bad_arguments(load_tool, study, tmp_path):
    tool = load_tool("eval_localization")
    root, data = study
    with pytest.raises(ValueError, match="at least one dataset"):
        tool.main(tool.Args(data=(), out=tmp_path))
    with pytest.raises(ValueError, match="nothing to probe"):  # and writes no tables
        tool.main(_args(tool, root, data, tmp_path / "none", slot=("-",), only=("slot",)))
    assert not (tmp_path / "none" / "tables.md").exists()
    with pytest.raises(ValueError, match="one entry per --data"):
        tool.main(_args(tool, root, data, tmp_path, slot=("a", "b")))
    with pytest.raises(ValueError, match="unknown representations"):
        tool.main(_args(tool, root, data, tmp_path, only=("sift",)))
    with pytest.raises(ValueError, match="too few"):
        tool.main(_args(tool, root, data, tmp_path, val_fraction=0.5, test_fraction=0.5))


def test_probe_frames_take_every_kth_frame_of_the_datasets_split(study):
    _, data = study
    ds = open_demos(data)
    probed = probe_data(ds.split(0.2, 0.2), frame_stride=3)
    episodes = list(ds.episodes())
    expected = np.concatenate([np.concatenate(
        [ep.ground_truth["effector_translation"][::3, None],
         ep.ground_truth["block_translations"][::3]], axis=1) for ep in episodes])
    np.testing.assert_array_equal(probed.targets, expected)
    np.testing.assert_array_equal(probed.frames, np.concatenate([ep.rgb[::3] for ep in episodes]))
    counts = [len(ep.rgb[::3]) for ep in episodes]  # 10 episodes: 6 train, 2 val, 2 test
    assert [len(probed.parts[k]) for k in ("train", "val", "test")] == [
        sum(counts[:6]), sum(counts[6:8]), sum(counts[8:])]
    np.testing.assert_array_equal(np.concatenate(list(probed.parts.values())),
                                  np.arange(len(probed.frames)))
    assert probed.split == ds.split(0.2, 0.2).record()
    assert probed.segmentation_ids == ds.segmentation_ids


class _Fixed:
    def __init__(self, pred):
        self.pred = pred

    def predict(self, x):
        return self.pred


def test_probe_scores_a_known_prediction_exactly(monkeypatch):
    """Test frames 4..7; the effector is off by 1 cm in all, the block by 1 cm in one and by
    10 cm in three: PCK@4.5 cm 100 and 25, errors 1 and 7.75 cm."""
    targets = np.zeros((8, 2, 2))
    pred = np.zeros((4, 2, 2))
    pred[:, 0, 0] = 0.01
    pred[:, 1, 1] = [0.01, 0.1, 0.1, 0.1]
    data = ProbeData(("effector", "cube"), np.zeros((8, 1)), targets, None, {},
                     {"train": np.arange(2), "val": np.arange(2, 4), "test": np.arange(4, 8)},
                     {})
    monkeypatch.setattr(probe_study, "fit_probe", lambda *a: (_Fixed(pred), [{"val_loss": 2.0},
                                                                            {"val_loss": 1.5}]))
    record = probe_one("mlp", np.zeros((8, 1)), data, ProbeConfig(), 0.1 * BOARD_DEPTH)
    assert record["pck"] == {"mean": 62.5, "effector": 100.0, "cube": 25.0}
    assert record["error_cm"] == pytest.approx({"effector": 1.0, "cube": 7.75})
    assert record["best_val_loss"] == 1.5 and record["frames"] == {"train": 2, "val": 2,
                                                                  "test": 4}


def test_gt_seg_probe_learns_better_than_the_mean(study):
    """The probe on GT centres of mass, trained a little, beats predicting the training mean
    for every object (test error in cm), as it must if it learns anything."""
    _, data = study
    probed = probe_data(open_demos(data).split(0.2, 0.2), frame_stride=2)
    kind, inputs = probe_study.representation_inputs("gt-seg", probed, None, {})
    record = probe_one(kind, inputs, probed, ProbeConfig(hidden=64, steps=400, eval_every=50),
                       0.1 * BOARD_DEPTH)
    tr, te = probed.parts["train"], probed.parts["test"]
    mean_error = 100 * np.linalg.norm(probed.targets[tr].mean(axis=0) - probed.targets[te],
                                      axis=-1).mean(axis=0)
    for j, name in enumerate(probed.names):
        assert record["error_cm"][name] < 0.5 * mean_error[j], (record, mean_error)
