"""slots4robots.reproduce.doc: the report embeds only files of its run folder."""

import pytest

from slots4robots.reproduce.doc import Doc


@pytest.fixture
def out(tmp_path):
    (tmp_path / "secret.png").write_bytes(b"not for the report")
    run = tmp_path / "run"
    (run / "figures").mkdir(parents=True)
    (run / "figures" / "plot.png").write_bytes(b"png")
    (run / "figures" / "link.png").symlink_to(tmp_path / "secret.png")
    return run


def test_media_of_the_run_folder_are_embedded(out):
    doc = Doc(out)
    doc.media("figures/plot.png", "a plot")
    doc.media("figures/missing.png", "skipped")
    assert doc.blocks == [("media", "figures/plot.png", "a plot")]
    assert "base64,cG5n" in doc.html("report")


@pytest.mark.parametrize("path", ["{tmp}/secret.png", "../secret.png",
                                  "figures/../../secret.png", "figures/link.png"])
def test_media_outside_the_run_folder_are_refused_by_name(out, path):
    path = path.format(tmp=out.parent)
    with pytest.raises(ValueError, match=f"report media '{path}' is not inside the run folder"):
        Doc(out).media(path, "leak")
