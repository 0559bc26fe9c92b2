import numpy as np
import pytest

from push_env.env import BlockPushEnv
from push_env.geometry import BOARD_X, BOARD_Y
from push_env.scene import REFERENCE_FOCAL, Camera, focal_length
from push_env.shapes import BLOCK_HEIGHT


def _project(camera: Camera, xyz: np.ndarray) -> np.ndarray:
    """Pixel (row, col) of a world point."""
    return camera.project(xyz[None])[0] * (camera.height, camera.width)


@pytest.mark.parametrize("size", [(180, 320), (160, 320), (256, 256), (64, 128), (90, 100)])
def test_every_image_size_sees_the_whole_board(size):
    camera = Camera.for_size(size)
    for x in BOARD_X:
        for y in BOARD_Y:
            row, col = _project(camera, np.array([x, y, 0.0]))
            assert 0 <= row < size[0] and 0 <= col < size[1], (x, y, row, col)


def test_focal_length_scales_with_size():
    assert focal_length((180, 320)) == pytest.approx(REFERENCE_FOCAL)
    assert focal_length((90, 160)) == pytest.approx(REFERENCE_FOCAL / 2)
    assert focal_length((160, 320)) == pytest.approx(REFERENCE_FOCAL * 160 / 180)


def test_board_centre_projects_to_the_same_relative_place():
    a, b = Camera.for_size((180, 320)), Camera.for_size((90, 160))
    centre = np.array([0.375, 0.0, 0.0])
    np.testing.assert_allclose(_project(a, centre) / 2, _project(b, centre), atol=0.5)


def test_projection_lands_on_each_rendered_block():
    env = BlockPushEnv(num_blocks=8, image_size=(64, 128))
    try:
        env.reset(seed=3)
        _, ids = env.scene.render(env.camera, segmentation=True)
        xy, _ = env.scene.block_poses()
        where = env.camera.project(np.c_[xy, np.full(len(xy), BLOCK_HEIGHT / 2)])
        for name, yx in zip(env.block_names, where, strict=True):
            rows, cols = np.nonzero(ids == env.segmentation_ids[name])
            centroid = np.array([rows.mean() + 0.5, cols.mean() + 0.5])  # pixel centres
            # the frame shows a block's top more than its sides: within 1.5 px of its centre
            assert np.abs(centroid - yx * (64, 128)).max() < 1.5, name
    finally:
        env.close()


@pytest.mark.parametrize("height", [0.0, BLOCK_HEIGHT / 2])
def test_board_from_image_inverts_the_projection(height):
    camera = Camera.for_size((64, 128))
    rng = np.random.default_rng(0)
    xy = np.c_[rng.uniform(*BOARD_X, 50), rng.uniform(*BOARD_Y, 50)]
    yx = camera.project(np.c_[xy, np.full(50, height)])
    board = np.c_[yx, np.ones(50)] @ camera.board_from_image(height).T
    np.testing.assert_allclose(board[:, :2] / board[:, 2:], xy, atol=1e-9)
