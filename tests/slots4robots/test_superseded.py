"""The results-folder rule shared by the evaluation tools: old results go only when the first
new one is saved (their tools' own tests kill a run before that: test_policy_tool_errors,
test_eval_localization)."""

from slots4robots.superseded import Superseded


def test_old_results_stay_until_a_new_one_is_saved_then_all_go_but_the_new(tmp_path):
    old = [tmp_path / "a.json", tmp_path / "videos", tmp_path / "b.json"]
    old[0].write_text("{}")
    old[1].mkdir()
    (old[1] / "episode_000.mp4").write_bytes(b"x")
    old[2].write_text("{}")
    superseded = Superseded(old[:2])
    superseded.add([old[2], tmp_path / "never-written.json"])
    assert superseded and all(p.exists() for p in old)  # nothing goes before a new result
    old[2].write_text('{"new": 1}')  # the new result is saved where an old one was
    superseded.remove(keep=[old[2]])
    assert not old[0].exists() and not old[1].exists()
    assert old[2].read_text() == '{"new": 1}'
    assert not superseded
    superseded.remove()  # a later result removes nothing more
    assert old[2].exists()
