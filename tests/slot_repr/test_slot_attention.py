import numpy as np
import pytest
import torch

from slot_repr.modules import CNNEncoder, to_model_input
from slot_repr.slot_attention import LearnedSlots, SlotAttention
from slot_repr.slot_autoencoder import SlotAttentionAutoEncoder, SlotAttentionConfig


def _tiny(**kwargs):
    kwargs.setdefault("image_size", (16, 32))
    kwargs.setdefault("decoder_grid", (4, 8))
    return SlotAttentionConfig(num_slots=kwargs.pop("num_slots", 4), channels=8, slot_dim=8,
                               mlp_hidden=16, decoder_channels=8, **kwargs)


@pytest.mark.parametrize("num_slots", [1, 5, 24])
def test_shapes_masks_and_attention_sum_to_one(num_slots):
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(_tiny(num_slots=num_slots))
    out = model(torch.rand(2, 3, 16, 32) * 2 - 1)
    assert out["recon"].shape == (2, 3, 16, 32)
    assert out["masks"].shape == (2, num_slots, 16, 32)
    assert out["slot_rgb"].shape == (2, num_slots, 3, 16, 32)
    assert out["slots"].shape == (2, num_slots, 8)
    assert out["attn"].shape == (2, num_slots, 16 * 32)
    torch.testing.assert_close(out["masks"].sum(1), torch.ones(2, 16, 32))
    torch.testing.assert_close(out["attn"].sum(1), torch.ones(2, 16 * 32))


@pytest.mark.parametrize(("size", "grid", "stride"), [((16, 32), (4, 8), 1), ((32, 16), (4, 2), 2),
                                                      ((24, 24), (3, 3), 1)])
def test_non_square_images_and_decoder_stride(size, grid, stride):
    model = SlotAttentionAutoEncoder(_tiny(image_size=size, decoder_grid=grid,
                                           decoder_stride=stride))
    assert model(torch.zeros(1, 3, *size))["recon"].shape == (1, 3, *size)


@pytest.mark.parametrize("implicit", [False, True])
def test_gradients_reach_the_learned_slot_vectors(implicit):
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(_tiny(implicit=implicit))
    loss, _ = model.loss(torch.rand(2, 3, 16, 32) * 2 - 1)
    loss.backward()
    grad = model.slots_init.slots.grad
    assert grad is not None and grad.abs().sum() > 0
    # Every slot vector gets its own gradient: they are parameters, not samples.
    assert (grad.abs().sum(dim=1) > 0).all()


def test_sampled_slots_learn_their_gaussian_and_are_fixed_in_eval_mode():
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(_tiny(slot_init="sampled"))
    x = torch.rand(2, 3, 16, 32) * 2 - 1
    loss, _ = model.loss(x)
    loss.backward()
    for name in ("mu", "log_sigma"):
        grad = getattr(model.slots_init, name).grad
        assert grad is not None and grad.abs().sum() > 0, name
    assert not torch.equal(model.slots_init(2), model.slots_init(2))  # a draw per call
    model.eval()
    torch.testing.assert_close(model(x)["masks"], model(x)["masks"], rtol=0, atol=0)


def test_learned_slot_noise_anneals_to_the_fixed_vectors_and_resumes():
    torch.manual_seed(0)
    slots = LearnedSlots(3, 8, noise_steps=4)
    mu = slots.slots.detach().clone()
    spreads = []
    for _ in range(6):
        spreads.append(float((slots(2) - mu).abs().max()))
    # sigma 1, 0.75, 0.5, 0.25, then 0: the noise shrinks and stops at noise_steps.
    assert spreads[0] > spreads[3] > 0 and spreads[4] == spreads[5] == 0.0
    state = slots.state_dict()
    assert int(state["calls"]) == 6  # saved with the model: a resumed run goes on from here
    slots.eval()
    fresh = LearnedSlots(3, 8, noise_steps=4)
    fresh.load_state_dict({"slots": mu, "calls": torch.tensor(1)})
    fresh.eval()
    torch.testing.assert_close(fresh(2), mu.expand(2, -1, -1))  # never noise in eval mode
    assert fresh.noise_scale() == 0.75
    assert "calls" not in LearnedSlots(3, 8).state_dict()  # the paper's: names unchanged


def test_slot_attention_is_a_weighted_mean_over_inputs():
    """The GRU's input is the mean of the values weighted by attention renormalised over inputs,
    the attention a softmax over slots; both computed here by hand from the weights."""
    torch.manual_seed(0)
    sa = SlotAttention(input_dim=6, slot_dim=8, iters=1)
    inputs, init = torch.randn(3, 10, 6), LearnedSlots(4, 8)(3)
    seen = []
    sa.gru.register_forward_hook(lambda module, args, out: seen.append(args[0].detach()))
    slots, attn = sa(inputs, init)
    assert slots.shape == (3, 4, 8) and attn.shape == (3, 4, 10)
    assert not any(m.bias is not None for m in (sa.to_q, sa.to_k, sa.to_v))

    def layer_norm(x):  # fresh LayerNorms: weight 1, bias 0
        return (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, unbiased=False,
                                                                 keepdim=True) + 1e-5)

    with torch.no_grad():
        x = layer_norm(inputs)
        q = layer_norm(init) @ sa.to_q.weight.T * 8 ** -0.5
        k, v = x @ sa.to_k.weight.T, x @ sa.to_v.weight.T
        logits = q @ k.transpose(1, 2)  # [B, K, N]
        expected_attn = logits.exp() / logits.exp().sum(1, keepdim=True)
        w = (expected_attn + 1e-8) / (expected_attn + 1e-8).sum(2, keepdim=True)
        expected_updates = w @ v  # [B, K, D]
    torch.testing.assert_close(attn, expected_attn)
    torch.testing.assert_close(seen[0].reshape(3, 4, 8), expected_updates)


def test_bad_configs_raise():
    with pytest.raises(ValueError, match="num_slots"):
        SlotAttentionConfig(num_slots=0)
    with pytest.raises(ValueError, match="slot_init must be learned or sampled, got 'fixed'"):
        SlotAttentionConfig(slot_init="fixed")
    with pytest.raises(ValueError, match="slot_noise_steps needs slot_init learned.*sampled"):
        SlotAttentionConfig.of(slot_noise_steps=5, slot_init="sampled")
    with pytest.raises(ValueError, match="decoder grid"):
        SlotAttentionAutoEncoder(_tiny(decoder_grid=(3, 8)))
    with pytest.raises(ValueError, match="expected images"):
        SlotAttentionAutoEncoder(_tiny())(torch.zeros(1, 3, 16, 16))
    with pytest.raises(ValueError, match="foreground_weight=9.0 is a removed option.*"
                                         "git checkout 7c57b2c"):
        SlotAttentionConfig.of(foreground_weight=9.0)
    with pytest.raises(ValueError, match="unknown slot config fields \\['num_slot'\\]"):
        SlotAttentionConfig.of(num_slot=3)
    with pytest.raises(ValueError, match="encoder_kernel must be odd.*4"):
        SlotAttentionConfig(encoder_kernel=4)


def test_encoder_kernel_sets_the_receptive_field():
    # A one-pixel impulse reaches layers x (kernel - 1) / 2 pixels to each side.
    image = torch.zeros(1, 3, 32, 32)
    image[..., 16, 16] = 1.0
    for kernel, reach in ((3, 4), (5, 8)):
        model = SlotAttentionAutoEncoder(_tiny(image_size=(32, 32), decoder_grid=(4, 4),
                                               encoder_kernel=kernel))
        with torch.no_grad():
            diff = (model.features(image) - model.features(torch.zeros_like(image))).abs()
        cols = diff.sum(dim=(0, 1, 2)).nonzero().ravel()
        assert (cols.min().item(), cols.max().item()) == (16 - reach, 16 + reach)


def test_only_crop_trained_models_keep_the_median_frame():
    config = SlotAttentionConfig.of(image_size=(8, 16), num_slots=2, channels=8, slot_dim=8,
                                    mlp_hidden=16, decoder_grid=(4, 8), decoder_channels=8,
                                    train_crop=(4, 8))
    model = SlotAttentionAutoEncoder(config)
    frames = np.full((5, 8, 16, 3), 64, np.uint8)
    frames[0, :2, :2] = 255  # one frame of five differs: the median is the plain board
    model.fit_background(frames)
    assert torch.allclose(model.background, to_model_input(torch.from_numpy(frames[1:2]))[0])
    # The paper's whole-frame model keeps no background (its checkpoints are unchanged).
    plain = SlotAttentionAutoEncoder(SlotAttentionConfig(image_size=(8, 16), decoder_grid=(4, 8)))
    assert "background" not in plain.state_dict()


def test_encoder_features_keep_the_input_scale():
    # Slot Attention adds a position embedding of ~unit scale to these features: if they
    # shrank layer by layer (PyTorch's default init), grouping would start from position only.
    torch.manual_seed(0)
    features = CNNEncoder(channels=32, layers=4)(torch.randn(4, 3, 32, 32))
    assert 0.3 < features.pow(2).mean().sqrt().item() < 3.0


def test_slots_attend_by_position_and_appearance():
    model = SlotAttentionAutoEncoder(_tiny(encoder_kernel=3))
    with torch.no_grad():
        attn = model(torch.full((1, 3, 16, 32), 0.5))["attn"].reshape(1, -1, 16, 32)
    # On a plain frame the keys differ by position alone, and the attention follows them.
    interior = attn[0, :, 4:12, 4:28].flatten(1)
    assert not torch.allclose(interior, interior[:, :1].expand_as(interior), atol=1e-6)
    # The values keep the position: a square moved along the board changes the slots.
    left, right = torch.full((2, 3, 16, 32), -0.5), None
    left[0, :, 6:10, 6:10], left[1, :, 6:10, 22:26] = 1.0, 1.0
    with torch.no_grad():
        left, right = model(left)["slots"]
    assert not torch.allclose(left, right, atol=1e-3)
