"""P2REncoder: the ball, masking, windows, eq. 10 at T = W, keys and bad input."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_p2r import P2REncoder
from torchrl_p2r import geometry as g

F, W = 5, 4


def make_encoder(**kw):
    torch.manual_seed(0)
    enc = P2REncoder(F, W, hidden=(16, 12), embedding_dim=3, **kw)
    with torch.no_grad():  # move the Möbius biases off the origin so they matter
        for layer in enc.module.mlp.layers:
            layer.bias.copy_(g.expmap0(torch.randn(layer.out_features) * 0.3))
    return enc


def trajectories(*shape, seed=0, dtype=torch.float32):
    return torch.randn(*shape, F, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def full_mask(x):
    return torch.ones(x.shape[:-1], dtype=torch.bool)


@pytest.mark.parametrize("scale", [0.0, 1.0, 1e3, 1e30])
def test_output_inside_the_ball(scale):
    enc = make_encoder()
    x = trajectories(7, 9) * scale
    mask = full_mask(x)
    mask[0, 3:] = False
    z = enc.embed(x, mask)
    assert z.shape == (7, 3)
    assert torch.isfinite(z).all()
    assert (z.norm(dim=-1) < 1).all()


def test_any_batch_shape_and_tensordict_face():
    enc = make_encoder()
    x = trajectories(2, 3, 8)
    td = TensorDict({"trajectory": x, "trajectory_mask": full_mask(x)}, batch_size=[2, 3])
    out = enc(td)["embedding"]
    assert out.shape == (2, 3, 3)
    torch.testing.assert_close(out.reshape(6, 3), enc.embed(x.reshape(6, 8, F), full_mask(x).reshape(6, 8)))
    torch.testing.assert_close(enc.embed(x[0, 0], full_mask(x[0, 0])), out[0, 0])  # unbatched [T, F]


def test_padding_never_changes_the_result():
    enc = make_encoder()
    x = trajectories(6, 10)
    z = enc.embed(x, full_mask(x))
    # padded steps appended, with arbitrary content
    padded = torch.cat([x, trajectories(6, 7, seed=1) * 100], dim=1)
    mask = full_mask(padded)
    mask[:, 10:] = False
    torch.testing.assert_close(enc.embed(padded, mask), z)
    # masked steps in the middle: their content does not matter
    holes = full_mask(x)
    holes[:, [2, 5]] = False
    garbage = x.clone()
    garbage[:, [2, 5]] = 1e6
    torch.testing.assert_close(enc.embed(garbage, holes), enc.embed(x, holes))


def test_masked_steps_zero_skips_the_copy_and_gives_the_same_embedding():
    """The buffer's rows are zero at masked steps already; the encoder told so gives the same numbers, bit for bit,
    and it really skips the zeroing (non-zero masked content then reaches the output: the flag is a promise)."""
    enc = make_encoder()
    x = trajectories(6, 10)
    holes = full_mask(x)
    holes[:, [2, 5]] = False
    zeroed = x.masked_fill(~holes.unsqueeze(-1), 0)
    assert torch.equal(enc.embed(zeroed, holes, masked_steps_zero=True), enc.embed(zeroed, holes))
    assert torch.equal(enc.embed(x, holes), enc.embed(zeroed, holes))
    assert not torch.allclose(enc.embed(x, holes, masked_steps_zero=True), enc.embed(x, holes))


def test_shuffled_windows_with_padded_windows():
    enc = make_encoder()
    x = trajectories(5, 4 * W)
    mask = full_mask(x)
    mask[:, 3 * W :] = False  # the last window is padding
    mask[1, 2 * W + 1 :] = False  # a partly valid window
    z = enc.embed(x, mask)
    perm = torch.tensor([3, 1, 0, 2])
    xs = x.reshape(5, 4, W, F)[:, perm].reshape(5, 4 * W, F)
    ms = mask.reshape(5, 4, W)[:, perm].reshape(5, 4 * W)
    torch.testing.assert_close(enc.embed(xs, ms), z)


def test_trajectory_length_not_a_multiple_of_the_window():
    enc = make_encoder()
    x = trajectories(3, 10)  # W = 4: padded with 2 masked steps to 12
    explicit = torch.cat([x, torch.zeros(3, 2, F)], dim=1)
    mask = full_mask(explicit)
    mask[:, 10:] = False
    torch.testing.assert_close(enc.embed(x, full_mask(x)), enc.embed(explicit, mask))


def test_single_window_is_eq10_on_the_flattened_trajectory():
    enc = make_encoder(input_scale=0.3).double()
    c = enc.c
    x = trajectories(8, W, dtype=torch.float64)
    s = enc.module.input_scale.detach()  # 0.3 as stored (float32 log, cast to float64)
    h = g.expmap0(s * x.reshape(8, W * F), c)  # eq. 7
    layers = enc.module.mlp.layers
    for i, layer in enumerate(layers):
        y = g.mobius_matvec(layer.weight, h, c)  # eq. 8
        h = g.expmap(y, g.transport0(y, g.logmap0(layer.bias, c), c), c)  # eq. 9
        if i < len(layers) - 1:
            h = g.expmap0(torch.nn.functional.leaky_relu(g.logmap0(h, c), 0.1), c)  # φ (the default) through 0
    torch.testing.assert_close(enc.embed(x, full_mask(x)), h, rtol=1e-8, atol=1e-9)


def test_input_scale_learned_or_fixed():
    learned = make_encoder()
    assert any(p is learned.module.log_input_scale for p in learned.parameters())
    assert float(learned.module.input_scale.detach()) == pytest.approx(1 / (W * F) ** 0.5)
    fixed = make_encoder(input_scale=0.25, learn_input_scale=False)
    assert all(p is not fixed.module.log_input_scale for p in fixed.parameters())
    assert float(fixed.module.input_scale) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="input_scale must be a finite number > 0, got -1"):
        make_encoder(input_scale=-1.0)


def test_configurable_keys():
    enc = P2REncoder(F, W, in_keys=[("agents", "traj"), ("agents", "traj_mask")], out_keys=[("agents", "z")])
    x = trajectories(4, 8)
    td = TensorDict({"agents": {"traj": x, "traj_mask": full_mask(x)}}, batch_size=[4])
    assert enc(td)["agents", "z"].shape == (4, 8)


def test_bad_input_errors():
    enc = make_encoder()
    x = trajectories(3, 8)
    m = full_mask(x)
    with pytest.raises(ValueError, match=r"trajectory must have shape \[\*B, T, F\] \(rank >= 2\), got \(5,\)"):
        enc.embed(torch.zeros(5), torch.ones(1, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"trajectory has 6 features .* feature_dim=5"):
        enc.embed(torch.zeros(3, 8, 6), m)
    with pytest.raises(ValueError, match=r"trajectory_mask must have shape \(3, 8\) .* got \(3, 7\)"):
        enc.embed(x, m[:, :7])
    with pytest.raises(TypeError, match="trajectory_mask must be a bool tensor .* got dtype torch.float32"):
        enc.embed(x, m.float())
    empty = m.clone()
    empty[1] = False
    with pytest.raises(ValueError, match=r"at least one valid step; trajectory at batch index \[1\]"):
        enc.embed(x, empty)
    nan = x.clone()
    nan[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or infinite values in valid"):
        enc.embed(nan, m)
    with pytest.raises(ValueError, match="window must be a positive int, got 0"):
        P2REncoder(F, 0)
    with pytest.raises(ValueError, match="curvature c must be a finite number > 0 .* got c=0"):
        P2REncoder(F, W, c=0)


def test_a_state_dict_saved_with_another_curvature_is_refused(tmp_path):
    """Before: loading succeeded, then the forward pass used the new encoder's c and geoopt's ball (the Riemannian
    optimiser's, on the Möbius biases) the saved one."""
    saved = make_encoder(c=1.0)
    torch.save(saved.state_dict(), tmp_path / "enc.pt")
    state = torch.load(tmp_path / "enc.pt", weights_only=True)
    assert float(state["module.curvature"]) == 1.0
    other = make_encoder(c=2.0)
    with pytest.raises(ValueError, match=r"curvature c=2 but the state dict was saved with c=1 .*c=1 to load it"):
        other.load_state_dict(state)
    with pytest.raises(ValueError, match=r"curvature c=2 but .* saved with c=1"):
        other.load_state_dict(state, strict=False)
    assert all(layer.ball.c.item() == pytest.approx(2.0) for layer in other.module.mlp.layers)  # nothing loaded
    same = P2REncoder(F, W, hidden=(16, 12), embedding_dim=3, c=1.0)
    same.load_state_dict(state)
    x = trajectories(2, 8)
    assert torch.equal(same.embed(x, full_mask(x)), saved.embed(x, full_mask(x)))


def test_state_dicts_saved_before_the_curvature_buffer_still_load():
    saved = make_encoder(c=0.5)
    old = {k: v for k, v in saved.state_dict().items() if k != "module.curvature"}
    fresh = P2REncoder(F, W, hidden=(16, 12), embedding_dim=3, c=0.5)
    assert fresh.load_state_dict(old) is not None  # strict: no missing key
    x = trajectories(2, 8)
    assert torch.equal(fresh.embed(x, full_mask(x)), saved.embed(x, full_mask(x)))
    with pytest.raises(ValueError, match=r"curvature c=1 but .* saved with c=0.5 \(module.mlp.layers.0.ball.isp_c\)"):
        P2REncoder(F, W, hidden=(16, 12), embedding_dim=3, c=1.0).load_state_dict(old)


def test_a_batch_of_another_dtype_names_both_dtypes():
    enc = make_encoder().double()
    x = trajectories(2, 8)
    with pytest.raises(TypeError, match="trajectory has dtype torch.float32 but this encoder's parameters are torch.float64"):
        enc.embed(x, full_mask(x))
    assert enc.embed(x.double(), full_mask(x)).dtype == torch.float64
