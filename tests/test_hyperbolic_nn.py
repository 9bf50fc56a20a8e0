"""MobiusLinear (eq. 8-9) and HyperbolicMLP (eq. 10) against the equations written out in float64."""

import math
import warnings
from functools import partial

import pytest
import torch

from torchrl_p2r import geometry as g
from torchrl_p2r.nn import HyperbolicMLP, MobiusLinear
from torchrl_p2r.nn.hyperbolic import _ReluMLPCPU
from torchrl_p2r.optim import riemannian_optimizer

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import geoopt


def random_bias_(layer, radius, seed):
    with torch.no_grad():
        b = torch.randn(layer.out_features, generator=torch.Generator().manual_seed(seed), dtype=layer.bias.dtype)
        layer.bias.copy_(b / b.norm() * radius / math.sqrt(layer.c))


def eq8_eq9(layer, x):
    """(M ⊗ x) ⊕ b, the bias applied as exp_y(P_{0->y}(log_0 b)) (eq. 9)."""
    y = g.mobius_matvec(layer.weight, x, layer.c)
    return g.expmap(y, g.transport0(y, g.logmap0(layer.bias, layer.c), layer.c), layer.c)


@pytest.mark.parametrize("c", [0.7, 1.0, 1.5])
def test_mobius_linear_is_eq8_with_eq9_bias(c):
    layer = MobiusLinear(5, 3, c=c).double()
    random_bias_(layer, 0.6, seed=0)
    x = g.expmap0(torch.randn(20, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(1)), c)
    torch.testing.assert_close(layer(x), eq8_eq9(layer, x), rtol=1e-9, atol=1e-9)
    u = g.logmap0(x, c)
    torch.testing.assert_close(layer.forward_tangent(u), layer(x), rtol=1e-9, atol=1e-9)


def test_mobius_linear_parameters():
    layer = MobiusLinear(4, 2, c=2.0)
    assert isinstance(layer.bias, geoopt.ManifoldParameter)
    assert isinstance(layer.bias.manifold, geoopt.PoincareBall)
    assert math.isclose(float(layer.bias.manifold.c), 2.0, rel_tol=1e-6)
    assert layer.weight.shape == (2, 4)
    assert MobiusLinear(4, 2, bias=False).bias is None
    with pytest.raises(ValueError, match="out_features must be a positive int, got 0"):
        MobiusLinear(4, 0)
    with pytest.raises(ValueError, match="curvature c must be a finite number > 0"):
        MobiusLinear(4, 2, c=-1.0)


@pytest.mark.parametrize("c", [0.5, 1.0])
@pytest.mark.parametrize("activation", [torch.nn.Tanh, torch.nn.ReLU, partial(torch.nn.LeakyReLU, 0.1)])
def test_hyperbolic_mlp_is_eq10(c, activation):
    torch.manual_seed(0)
    mlp = HyperbolicMLP(6, [8, 7], 3, c=c, activation_class=activation).double()
    for i, layer in enumerate(mlp.layers):
        random_bias_(layer, 0.5, seed=10 + i)
    x = g.expmap0(torch.randn(15, 6, dtype=torch.float64) * 0.7, c)
    h = x
    for i, layer in enumerate(mlp.layers):
        h = eq8_eq9(layer, h)
        if i < len(mlp.layers) - 1:  # φ^⊗(h) = exp_0(φ(log_0 h)) between layers
            h = g.expmap0(activation()(g.logmap0(h, c)), c)
    torch.testing.assert_close(mlp(x), h, rtol=1e-8, atol=1e-9)
    torch.testing.assert_close(mlp.forward_tangent(g.logmap0(x, c)), h, rtol=1e-8, atol=1e-9)


def test_hyperbolic_mlp_output_stays_in_ball_and_trains():
    torch.manual_seed(0)
    mlp = HyperbolicMLP(4, [16], 2)
    for scale in (0.0, 1.0, 1e6, 1e30):
        out = mlp.forward_tangent(torch.randn(32, 4) * scale)
        assert torch.isfinite(out).all() and (out.norm(dim=-1) < 1).all()
    # a Riemannian step with a huge learning rate keeps every Möbius bias inside the ball
    opt = riemannian_optimizer(mlp, lr=10.0)
    for _ in range(5):
        opt.zero_grad()
        g.dist0(mlp.forward_tangent(torch.randn(32, 4))).sum().neg().backward()
        opt.step()
    for layer in mlp.layers:
        assert torch.isfinite(layer.bias).all() and layer.bias.norm() < 1


@pytest.mark.parametrize("slope", [0.0, 0.1])  # ReLU, LeakyReLU(0.1)
@pytest.mark.parametrize("scale", [None, 0.7, "learned"])
def test_relu_mlp_as_one_compiled_node_equals_layer_by_layer(scale, slope, monkeypatch):
    """On CPU a (leaky) ReLU HyperbolicMLP runs as one autograd node (matmuls and compiled Möbius passes): values
    and gradients (input, input scale, every weight and bias) equal the layer-by-layer graph's, in float64 and
    float32, and the float64 gradients pass gradcheck."""
    activation = partial(torch.nn.LeakyReLU, slope) if slope else torch.nn.ReLU
    for dtype, tol in ((torch.float64, dict(rtol=1e-10, atol=1e-12)), (torch.float32, dict(rtol=1e-4, atol=1e-5))):
        torch.manual_seed(1)
        mlp = HyperbolicMLP(5, [6, 4], 3, c=0.8, activation_class=activation).to(dtype)
        for i, layer in enumerate(mlp.layers):
            random_bias_(layer, 0.5, seed=20 + i)
        u = (torch.randn(3, 7, 5, dtype=dtype) * 1.5).requires_grad_()
        s = torch.tensor(0.6, dtype=dtype, requires_grad=True) if scale == "learned" else scale
        weights_and_biases = [t for layer in mlp.layers for t in (layer.weight, layer.bias)]
        inputs = [u, *weights_and_biases] + ([s] if scale == "learned" else [])

        def run():
            out = mlp.forward_tangent(u, s)
            r = torch.randn(out.shape, dtype=dtype, generator=torch.Generator().manual_seed(2))
            return out, out.grad_fn.name(), torch.autograd.grad((out * r).sum(), inputs)

        out, node, grads = run()
        assert node == "_ReluMLPCPUBackward"
        with torch.no_grad():  # no backward coefficients computed, same values
            torch.testing.assert_close(mlp.forward_tangent(u, s), out, rtol=0, atol=0)
        with monkeypatch.context() as m:
            m.setattr(HyperbolicMLP, "_runs_compiled", lambda self, u: False)
            want, want_node, want_grads = run()
        assert want_node != node
        torch.testing.assert_close(out, want, **tol)
        for got, expected in zip(grads, want_grads):
            torch.testing.assert_close(got, expected, **tol)
    params = [t.detach().double().requires_grad_() for t in weights_and_biases]
    s = torch.tensor(0.6, dtype=torch.float64, requires_grad=True) if scale == "learned" else scale
    u = (torch.randn(2, 3, 5, dtype=torch.float64) * 1.5).requires_grad_()
    max_frac = g._max_radius_fraction(torch.float64)
    assert torch.autograd.gradcheck(lambda u, s, *params: _ReluMLPCPU.apply(u, s, 0.8, max_frac, slope, True, *params), (u, s, *params))


def test_relu_mlp_compiled_node_with_frozen_weights(monkeypatch):
    """Frozen weights (only the input scale and the biases learn): the compiled node returns just those gradients."""
    torch.manual_seed(3)
    mlp = HyperbolicMLP(4, [5], 3, c=1.2).double()
    for i, layer in enumerate(mlp.layers):
        random_bias_(layer, 0.4, seed=40 + i)
        layer.weight.requires_grad_(False)
    u = torch.randn(6, 4, dtype=torch.float64) * 2
    s = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    inputs = [s, *(layer.bias for layer in mlp.layers)]
    got = torch.autograd.grad(mlp.forward_tangent(u, s).sum(), inputs)
    monkeypatch.setattr(HyperbolicMLP, "_runs_compiled", lambda self, u: False)
    want = torch.autograd.grad(mlp.forward_tangent(u, s).sum(), inputs)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
