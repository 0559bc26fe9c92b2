"""The position-reading image encoder: CoordConv channels, keypoints, the goal query, and a
tiny policy that learns where the goal is where ConvMaxpool's average pool cannot."""

import numpy as np
import pytest
import torch

from ibc_policy import PolicyConfig, PolicyData, TrainConfig, train
from ibc_policy.config import ImageInput
from ibc_policy.networks import PolicyNetwork
from ibc_policy.spatial import SpatialReadout, add_coordinates, coordinate_grid

H, W = 12, 20


def _blob_map(places: list[tuple[int, int]], channels: int) -> torch.Tensor:
    """``[1, channels, H, W]``: channel i is 1 at place i (row, column), 0 elsewhere."""
    x = torch.zeros(1, channels, H, W)
    for i, (r, c) in enumerate(places):
        x[0, i, r, c] = 1.0
    return x


def _xy(r: int, c: int) -> tuple[float, float]:
    """The (x, y) in [-1, 1] of pixel (row, column)."""
    return -1 + 2 * c / (W - 1), -1 + 2 * r / (H - 1)


def test_coordinate_channels_are_the_pixel_coordinates():
    x = add_coordinates(torch.rand(2, 3, H, W))
    assert x.shape == (2, 5, H, W)
    assert torch.allclose(x[:, 3], torch.linspace(-1, 1, H)[:, None].expand(H, W))
    assert torch.allclose(x[:, 4], torch.linspace(-1, 1, W)[None, :].expand(H, W))
    assert torch.allclose(coordinate_grid(H, W, x)[:, 5, 7], torch.tensor([-1 + 10 / 11,
                                                                          -1 + 14 / 19]))


def test_a_keypoint_on_a_single_bright_blob_gives_its_place():
    readout = SpatialReadout(channels=1, keypoints=1, num_targets=1, heads=0)
    with torch.no_grad():
        readout.keypoints.weight.fill_(60.0)  # a sharp softmax on the blob
        readout.keypoints.bias.zero_()
    out = readout(_blob_map([(9, 4)], 1), torch.zeros(1))
    assert out.shape == (1, 2)
    assert torch.allclose(out[0], torch.tensor(_xy(9, 4)), atol=1e-3)


@pytest.mark.parametrize("target", [0, 1, 2])
def test_the_goal_query_picks_the_blob_of_the_queried_kind(target):
    places = [(2, 3), (8, 15), (5, 9)]  # one blob of each of three kinds, one channel a kind
    readout = SpatialReadout(channels=3, keypoints=0, num_targets=3, heads=2, key_dim=3,
                             value_dim=3)
    with torch.no_grad():  # keys: the kind channels; each target's query: its own kind
        readout.key.weight.zero_()
        readout.key.bias.zero_()
        for head in range(2):
            readout.key.weight[3 * head:3 * head + 3, :3, 0, 0] = torch.eye(3)
        readout.query.weight.copy_(40.0 * torch.eye(3).repeat(1, 2))
    out = readout(_blob_map(places, 3), torch.tensor([target]))
    where = out[0, :4].view(2, 2)
    for head in range(2):
        assert torch.allclose(where[head], torch.tensor(_xy(*places[target])), atol=1e-3)


def test_gradients_reach_the_goal_query():
    readout = SpatialReadout(channels=4, keypoints=2, num_targets=3, heads=2)
    out = readout(torch.rand(2, 4, H, W), torch.tensor([0, 2]))
    out.sum().backward()
    grad = readout.query.weight.grad
    assert grad[0].abs().sum() > 0 and grad[2].abs().sum() > 0
    assert grad[1].abs().sum() == 0  # no observation asked for target 1


def test_the_readout_scale_sharpens_every_softmax_and_learns():
    torch.manual_seed(0)
    plain = SpatialReadout(channels=4, keypoints=2, num_targets=3, heads=2)
    scaled = SpatialReadout(channels=4, keypoints=2, num_targets=3, heads=2, scale=8.0)
    with torch.no_grad():  # logits that grow with brightness, small at this scale
        for conv in (plain.keypoints, plain.key):
            conv.weight.fill_(0.02)
            conv.bias.zero_()
        plain.query.weight.fill_(0.5)
    scaled.load_state_dict(plain.state_dict(), strict=False)  # the same convs and queries
    x = torch.rand(2, 4, H, W) * 5
    x[:, :, 6, 10] += 20.0  # a bright place every map can find
    target = torch.tensor([0, 2])
    bright = torch.tensor(_xy(6, 10))

    def off(out):  # distance of every keypoint's and head's position from the bright place
        where = torch.cat([out[:, :4].view(2, 2, 2), out[:, 4:8].view(2, 2, 2)], dim=1)
        return (where - bright).norm(dim=-1)

    assert (off(scaled(x, target)) < off(plain(x, target))).all()
    scaled(x, target).sum().backward()
    assert scaled.log_scale.shape == (4,) and (scaled.log_scale.grad.abs() > 0).all()
    assert torch.allclose(scaled.log_scale.detach().exp(), torch.full((4,), 8.0))


def test_the_readout_norm_finds_a_faint_small_object():
    readouts = {norm: SpatialReadout(channels=1, keypoints=1, num_targets=1, heads=0,
                                     norm=norm) for norm in (False, True)}
    for readout in readouts.values():
        with torch.no_grad():
            readout.keypoints.weight.fill_(1.0)
            readout.keypoints.bias.zero_()
    x = 0.3 * _blob_map([(9, 4)], 1) + 0.05  # a faint one-pixel object on a flat background
    off = {norm: (r(x, torch.zeros(1))[0] - torch.tensor(_xy(9, 4))).norm()
           for norm, r in readouts.items()}
    assert off[True] < 0.05 and off[False] > 0.3


def test_a_readout_scale_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="readout_scale must be > 0.*got 0.0"):
        _config("spatial", readout_scale=0.0)


def _config(encoder: str, **kwargs) -> PolicyConfig:
    return PolicyConfig(kind="mse", images=(ImageInput("rgb", 3),), image_size=(16, 32),
                        num_targets=3, history=1, head_width=64, image_encoder=encoder,
                        encoder_channels=(8, 16), spatial_channels=(8, 16),
                        spatial_strides=(1, 2), spatial_keypoints=4, goal_heads=2, **kwargs)


def test_goal_film_on_the_spatial_stack_starts_plain_and_makes_a_target_dependent_map():
    from ibc_policy.spatial import SpatialEncoder
    torch.manual_seed(0)
    args = (3, (4, 8), (1, 2), 2, 2, 1)
    plain, film = SpatialEncoder(*args), SpatialEncoder(*args, film=True)
    film.load_state_dict(plain.state_dict(), strict=False)  # all but the FiLM tables
    assert len(film.films) == 2
    x, target = torch.rand(2, 3, 8, 16), torch.tensor([0, 1])
    torch.testing.assert_close(film(x, target), plain(x, target))  # identity at the start
    with torch.no_grad():
        film.films[-1].weight[1, 8] = 5.0  # target 1 shifts channel 0 of the last conv up
    same, goals = torch.cat([x[:1], x[:1]]), torch.tensor([0, 1])
    out = film(same, goals)
    assert not torch.allclose(out[0], out[1])  # one frame, two goals: two readings
    torch.testing.assert_close(out[0], plain(x[:1], goals[:1])[0])
    PolicyConfig.from_dict(_config("spatial", goal_film=True).to_dict())  # a valid setting


def test_the_encoder_is_deterministic_under_a_seed():
    images, target = torch.rand(2, 3, 16, 32), torch.tensor([0, 1])
    embeddings = []
    for _ in range(2):
        torch.manual_seed(3)
        network = PolicyNetwork(_config("spatial"))
        embeddings.append(network.encoder(images, None, None, target))
    assert embeddings[0].shape == (2, network.encoder.out_dim)
    assert torch.equal(*embeddings)


def _marked_cells(n: int, seed: int) -> PolicyData:
    """Three coloured 3x3 squares at random places; the action is the target square's place
    (the "go to the marked cell" task), scaled into the action box."""
    rng = np.random.default_rng(seed)
    rgb = np.zeros((n, 16, 32, 3), np.uint8)
    actions = np.zeros((n, 2), np.float32)
    target = rng.integers(0, 3, n)
    for i in range(n):
        cells = rng.choice(4 * 9, 3, replace=False)  # distinct cells of a 4x9 grid
        for colour, cell in enumerate(cells):
            r, c = 1 + 4 * (cell // 9), 1 + 3 * (cell % 9) + (cell // 9) % 2
            rgb[i, r:r + 3, c:c + 3, colour] = 255
            if colour == target[i]:
                actions[i] = 0.1 * np.array([(c + 1) / 15.5 - 1, (r + 1) / 7.5 - 1])
    return PolicyData({"rgb": rgb, "target": target}, actions, np.arange(n))


def _heldout_error(policy, data: PolicyData) -> float:
    with torch.no_grad():
        actions, _ = policy.predict({k: v for k, v in data.observations.items()})
    return float(np.abs(actions - data.actions).mean() / 0.1)


def test_a_tiny_policy_learns_where_the_marked_cell_is_and_convmaxpool_does_not(tmp_path):
    torch.set_num_threads(1)
    data, heldout = _marked_cells(256, 0), _marked_cells(128, 1)
    chance = float(np.abs(heldout.actions - data.actions.mean(0)).mean() / 0.1)
    errors = {}
    for encoder in ("spatial", "convmaxpool"):
        policy = train(_config(encoder), TrainConfig(steps=150, batch_size=32, lr=3e-3,
                                                     device="cpu", log_every=100,
                                                     checkpoint_every=150),
                       data, tmp_path / encoder)
        errors[encoder] = _heldout_error(policy.eval(), heldout)
    assert errors["spatial"] < 0.2 * chance, (errors, chance)
    assert errors["convmaxpool"] > 0.5 * chance, (errors, chance)
