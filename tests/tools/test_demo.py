import subprocess
import sys

import imageio.v2 as imageio
import numpy as np
import pytest


def test_demo_reports_success_and_writes_the_first_episode(load_tool, tmp_path, capsys):
    demo = load_tool("demo")
    video = tmp_path / "first.gif"
    rate = demo.main(demo.Args(env="BlockPush1-v0", num_episodes=2, seed=100,
                               image_size=(16, 24), out=video))
    assert rate == 1.0
    assert "oracle success 100.0% (2/2)" in capsys.readouterr().out
    frames = imageio.mimread(video)
    assert len(frames) >= 5 and np.asarray(frames[0]).shape[:2] == (16, 24)


@pytest.mark.parametrize(("field", "value", "flag"), [
    ("num_episodes", 0, "--num-episodes"), ("seed", -1, "--seed"),
    ("out", "out/demo.avi", "--out")])
def test_demo_rejects_bad_arguments(load_tool, field, value, flag):
    demo = load_tool("demo")
    args = demo.Args(num_episodes=1)
    setattr(args, field, type(getattr(args, field))(value))
    with pytest.raises(ValueError, match=flag):
        demo.main(args)


def test_demo_episode_is_the_collections_attempt(load_tool, tmp_path, capsys):
    """Demo's episode 0 of --seed s is attempt 0 of a collection seeded s: same steps."""
    from push_env.collect import CollectConfig, collect
    from push_env.data import open_demos
    out = tmp_path / "demos"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=1, image_size=(16, 24), out=out,
                          seed=5))
    steps = open_demos(out).episode(0).num_steps
    demo = load_tool("demo")
    capsys.readouterr()
    demo.main(demo.Args(env="BlockPush1-v0", num_episodes=1, seed=5, image_size=(16, 24),
                        out=tmp_path / "v.gif"))
    assert f"mean episode length {steps:.1f} steps" in capsys.readouterr().out


def test_render_scene_writes_frame_and_segmentation(load_tool, tmp_path):
    tool = load_tool("render_scene")
    out = tmp_path / "scene.png"
    tool.main(tool.Args(env="BlockPush4-v0", image_size=(20, 30), out=out))
    picture = imageio.imread(out)
    assert picture.shape == (20, 30 + 4 + 30, 3)


def test_demo_bad_input_is_one_line_and_status_2(tmp_path):
    from conftest import TOOLS
    result = subprocess.run(
        [sys.executable, str(TOOLS / "demo.py"), "--num-episodes", "0", "--out",
         str(tmp_path / "v.mp4")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr == "error: --num-episodes must be >= 1, got 0\n"
    assert "Traceback" not in result.stderr
