"""Poincaré geometry against float64 closed forms (paper eq. 2-8) and float32 edge cases."""

import math

import pytest
import torch

from torchrl_p2r import geometry as g

CURVATURES = [0.5, 1.0, 2.0]


@pytest.fixture(params=["compiled", "torch"])
def path(request, monkeypatch):
    """The fused pieces run as compiled CPU kernels (numba_geometry.py) on CPU tensors and as torch ops elsewhere:
    tests that take this fixture run on both."""
    if request.param == "torch":
        monkeypatch.setattr(g, "_compiled", lambda *tensors: False)
    return request.param


def ball_points(n, d, c, max_radius=0.9, seed=0, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    direction = torch.randn(n, d, generator=gen, dtype=dtype)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    radius = torch.rand(n, 1, generator=gen, dtype=dtype) * max_radius
    return direction * radius / math.sqrt(c)


def mobius_add_eq3(x, y, c):
    xy = (x * y).sum(-1, keepdim=True)
    x2, y2 = (x * x).sum(-1, keepdim=True), (y * y).sum(-1, keepdim=True)
    return ((1 + 2 * c * xy + c * y2) * x + (1 - c * x2) * y) / (1 + 2 * c * xy + c**2 * x2 * y2)


@pytest.mark.parametrize("c", CURVATURES)
def test_expmap0_is_eq7_and_logmap0_inverts_it(c):
    v = torch.randn(50, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.8
    n = v.norm(dim=-1, keepdim=True)
    expected = torch.tanh(math.sqrt(c) * n) * v / (math.sqrt(c) * n)
    x = g.expmap0(v, c)
    torch.testing.assert_close(x, expected, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(g.logmap0(x, c), v, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("c", CURVATURES)
def test_mobius_add_is_eq3(c):
    # the paper's eq. 3 prints "(1 + c‖x‖²) y"; the gyrovector sum (Ganea et al.) has (1 - c‖x‖²) y
    x, y = ball_points(40, 5, c, seed=2), ball_points(40, 5, c, seed=3)
    torch.testing.assert_close(g.mobius_add(x, y, c), mobius_add_eq3(x, y, c), rtol=1e-12, atol=1e-12)
    # left cancellation (-x) ⊕ (x ⊕ y) = y
    torch.testing.assert_close(g.mobius_add(-x, g.mobius_add(x, y, c), c), y, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("c", CURVATURES)
def test_distance_closed_forms(c):
    x = ball_points(30, 4, c, seed=4)
    norm = x.norm(dim=-1)
    expected = 2 / math.sqrt(c) * torch.atanh(math.sqrt(c) * norm)
    torch.testing.assert_close(g.dist(torch.zeros_like(x), x, c), expected, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(g.dist0(x, c), expected, rtol=1e-10, atol=1e-12)
    if c == 1.0:  # eq. 2 as printed (c = 1)
        y = ball_points(30, 4, c, seed=5)
        arg = 1 + 2 * (x - y).pow(2).sum(-1) / ((1 - x.pow(2).sum(-1)) * (1 - y.pow(2).sum(-1)))
        torch.testing.assert_close(g.dist(x, y, c), torch.acosh(arg), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("c", CURVATURES)
def test_distance_is_a_metric(c):
    x, y, z = (ball_points(200, 3, c, max_radius=0.99, seed=s) for s in (6, 7, 8))
    dxy, dyx = g.dist(x, y, c), g.dist(y, x, c)
    torch.testing.assert_close(dxy, dyx, rtol=1e-10, atol=1e-10)
    assert (g.dist(x, x, c) < 1e-7).all()
    assert (dxy > 0).all()
    assert (g.dist(x, z, c) <= dxy + g.dist(y, z, c) + 1e-9).all()
    pair = g.pairwise_dist(x[:10], c)
    torch.testing.assert_close(pair[3, 7], g.dist(x[3], x[7], c))


@pytest.mark.parametrize("c", CURVATURES)
def test_parallel_transport_identity_eq6(c):
    x = ball_points(30, 5, c, max_radius=0.8, seed=9)
    y = torch.randn(30, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(10)) * 0.5
    lam0_over_lamx = 2 / g.lambda_x(x, c, keepdim=True)
    lhs = g.logmap(x, g.mobius_add(x, g.expmap0(y, c), c), c)
    torch.testing.assert_close(lhs, lam0_over_lamx * y, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(g.transport0(x, y, c), lam0_over_lamx * y, rtol=1e-12, atol=1e-12)
    # eq. 9: exp_x(P_{0->x}(log_0 b)) is the Möbius sum x ⊕ b
    b = ball_points(30, 5, c, max_radius=0.7, seed=11)
    torch.testing.assert_close(
        g.expmap(x, g.transport0(x, g.logmap0(b, c), c), c), g.mobius_add(x, b, c), rtol=1e-9, atol=1e-9
    )


@pytest.mark.parametrize("c", CURVATURES)
def test_mobius_matvec_is_eq8(c):
    x = ball_points(25, 6, c, seed=12)
    m = torch.randn(4, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(13))
    mx = x @ m.T
    xn, mxn = x.norm(dim=-1, keepdim=True), mx.norm(dim=-1, keepdim=True)
    expected = torch.tanh(mxn / xn * torch.atanh(math.sqrt(c) * xn)) * mx / (math.sqrt(c) * mxn)
    torch.testing.assert_close(g.mobius_matvec(m, x, c), expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("c", CURVATURES)
def test_fused_expmap0_add_equals_the_composition(c, path):
    v = torch.randn(40, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(16)) * 1.5
    v[0] = 0  # the origin
    for b in (ball_points(1, 5, c, max_radius=0.8, seed=17)[0], ball_points(40, 5, c, max_radius=0.95, seed=18)):
        z = g.mobius_add(g.expmap0(v, c), b, c)
        torch.testing.assert_close(g.expmap0_add(v, b, c), z, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(g.logmap0_expmap0_add(v, b, c), g.logmap0(z, c), rtol=1e-9, atol=1e-10)
    # -b ⊕ b = 0: the cancellation case
    b = ball_points(1, 5, c, max_radius=0.5, seed=19)[0]
    torch.testing.assert_close(g.expmap0_add(g.logmap0(-b, c), b, c), torch.zeros(5, dtype=torch.float64), atol=1e-9, rtol=0)


@pytest.mark.parametrize("c", [0.5, 1.0])
def test_fused_expmap0_add_gradients_equal_the_composition(c, path):
    gen = torch.Generator().manual_seed(22)
    v = (torch.randn(12, 4, dtype=torch.float64, generator=gen) * 1.2).requires_grad_()
    b = ball_points(1, 4, c, max_radius=0.7, seed=23)[0].requires_grad_()
    r = torch.randn(12, 4, dtype=torch.float64, generator=gen)
    for fused, composed in (
        (g.expmap0_add, lambda v, b: g.mobius_add(g.expmap0(v, c), b, c)),
        (g.logmap0_expmap0_add, lambda v, b: g.logmap0(g.mobius_add(g.expmap0(v, c), b, c), c)),
    ):
        got = torch.autograd.grad((fused(v, b, c) * r).sum(), (v, b))
        want = torch.autograd.grad((composed(v, b) * r).sum(), (v, b))
        for x, y in zip(got, want):
            torch.testing.assert_close(x, y, rtol=1e-8, atol=1e-10)
    assert torch.autograd.gradcheck(lambda v, b: g.logmap0_expmap0_add(v, b, c), (v, b))


def logmap0_expmap0_add_relu(v, b, c):
    return g.logmap0_expmap0_add(v, b, c, relu=True)


@pytest.mark.parametrize("c", [0.5, 2.0])
@pytest.mark.parametrize("fused", [g.expmap0_add, g.logmap0_expmap0_add, logmap0_expmap0_add_relu])
def test_fused_expmap0_add_hand_written_backward_passes_gradcheck(c, fused, path):
    """The per-row coefficients have a hand-written backward: float64 gradcheck, with a shared bias and a
    per-row one, small and large tangent vectors (the latter saturate and hit the projection radius)."""
    gen = torch.Generator().manual_seed(24)
    for v_scale in (0.3, 4.0):
        v = (torch.randn(6, 2, 3, dtype=torch.float64, generator=gen) * v_scale).requires_grad_()
        for b in (ball_points(1, 3, c, max_radius=0.9, seed=25)[0], ball_points(12, 3, c, max_radius=0.95, seed=26).reshape(6, 2, 3)):
            assert torch.autograd.gradcheck(lambda v, b: fused(v, b, c), (v, b.clone().requires_grad_()))


@pytest.mark.parametrize("scale", [0.0, 1.0, 1e4, 1e30])
def test_fused_expmap0_add_float32_edge_cases(scale, path):
    v = torch.randn(16, 4, generator=torch.Generator().manual_seed(20)) * scale
    for b in (boundary_points(1, 4, seed=21)[0], torch.zeros(4)):
        z = g.expmap0_add(v, b)
        assert torch.isfinite(z).all() and (z.norm(dim=-1) < 1).all()
        assert_finite_with_grad(lambda t, s: g.expmap0_add(t, s), v, b)
        assert_finite_with_grad(lambda t, s: g.logmap0_expmap0_add(t, s), v, b)


@pytest.mark.parametrize("c", CURVATURES)
def test_gyromidpoint(c, path):
    x = ball_points(12, 3, c, seed=14).reshape(4, 3, 3)
    w = torch.rand(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(15)) + 0.1
    # one point is its own midpoint, whatever its weight
    torch.testing.assert_close(g.gyromidpoint(x[:, :1], w[:, :1] * 7, c), x[:, 0], rtol=1e-9, atol=1e-9)
    # only relative weights matter, and a zero weight removes a point
    torch.testing.assert_close(g.gyromidpoint(x, w, c), g.gyromidpoint(x, 3.5 * w, c), rtol=1e-9, atol=1e-9)
    w0 = w.clone()
    w0[:, 2] = 0
    torch.testing.assert_close(g.gyromidpoint(x, w0, c), g.gyromidpoint(x[:, :2], w[:, :2], c), rtol=1e-9, atol=1e-9)
    # a bool mask weighs its points 0 or 1
    torch.testing.assert_close(g.gyromidpoint(x, w0 > 0, c), g.gyromidpoint(x, (w0 > 0).to(x.dtype), c), rtol=1e-12, atol=1e-12)
    # the midpoint of x and -x is the origin; of two points it lies on their geodesic, halfway
    p = x[:, 0]
    torch.testing.assert_close(g.gyromidpoint(torch.stack([p, -p], 1), None, c), torch.zeros_like(p), atol=1e-9, rtol=0)
    q = x[:, 1]
    m = g.gyromidpoint(torch.stack([p, q], 1), None, c)
    torch.testing.assert_close(g.dist(p, m, c), g.dist(m, q, c), rtol=1e-8, atol=1e-9)
    torch.testing.assert_close(g.dist(p, m, c) * 2, g.dist(p, q, c), rtol=1e-8, atol=1e-9)


def test_gyromidpoint_rejects_mismatched_weights():
    with pytest.raises(ValueError, match=r"weights must have shape \(2, 3\)"):
        g.gyromidpoint(torch.zeros(2, 3, 4), torch.ones(2, 4))


def boundary_points(n, d, seed=0):
    """float32 points at norm 1 - 1e-7 (as close to the unit sphere as float32 allows)."""
    x = torch.randn(n, d, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    return (x / x.norm(dim=-1, keepdim=True) * (1 - 1e-7)).float()


def assert_finite_with_grad(fn, *inputs):
    inputs = [t.clone().requires_grad_() for t in inputs]
    out = fn(*inputs)
    assert torch.isfinite(out).all(), out
    out.sum().backward()
    assert inputs[0].grad is not None
    for t in inputs:
        assert t.grad is None or torch.isfinite(t.grad).all(), t.grad


@pytest.mark.parametrize(
    "name, fn",
    [
        ("dist", lambda x, y: g.dist(x, y)),
        ("dist to itself", lambda x, y: g.dist(x, x)),
        ("pairwise_dist", lambda x, y: g.pairwise_dist(torch.cat([x, y]))),
        ("dist0", lambda x, y: g.dist0(x)),
        ("logmap0", lambda x, y: g.logmap0(x)),
        ("logmap", lambda x, y: g.logmap(x, y)),
        ("mobius_add", lambda x, y: g.mobius_add(x, y)),
        ("mobius_matvec", lambda x, y: g.mobius_matvec(torch.ones(3, 4) / 2, x)),
        ("transport0", lambda x, y: g.transport0(x, y)),
        ("expmap", lambda x, y: g.expmap(x, y)),
        ("gyromidpoint", lambda x, y: g.gyromidpoint(torch.stack([x, y], 1), torch.rand(x.shape[0]).expand(2, -1).T)),
        ("project", lambda x, y: g.project(x)),
        ("lambda_x", lambda x, y: g.lambda_x(x)),
    ],
)
def test_float32_finite_at_the_boundary(name, fn, path):
    assert_finite_with_grad(fn, boundary_points(16, 4, seed=1), boundary_points(16, 4, seed=2))


@pytest.mark.parametrize("scale", [1e3, 1e10, 1e30])
def test_float32_expmap0_of_huge_tangent_vectors(scale):
    v = torch.randn(8, 5, generator=torch.Generator().manual_seed(3)) * scale
    x = g.expmap0(v)
    assert torch.isfinite(x).all()
    assert (x.norm(dim=-1) < 1).all()
    # saturated, but it still points along v
    v64 = v.double()
    torch.testing.assert_close(x / x.norm(dim=-1, keepdim=True), (v64 / v64.norm(dim=-1, keepdim=True)).float())
    assert_finite_with_grad(lambda t: g.dist0(g.expmap0(t)), v)
    assert_finite_with_grad(lambda t: g.expmap0(t), torch.zeros(2, 5))


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf")])
def test_curvature_must_be_positive(bad):
    with pytest.raises(ValueError, match=r"curvature c must be a finite number > 0.*c=" + str(bad)[:3]):
        g.dist0(torch.zeros(2), bad)


def test_curvature_must_be_a_number():
    with pytest.raises(TypeError, match="curvature c must be a positive number, got 'one'"):
        g.check_curvature("one")


def test_curvature_first_used_under_inference_mode_still_backpropagates():
    x = ball_points(4, 3, 0.37, seed=21)
    with torch.inference_mode():
        g.lambda_x(x, 0.37)
    y = x.clone().requires_grad_()
    g.lambda_x(y, 0.37).sum().backward()
    assert torch.isfinite(y.grad).all()


@pytest.mark.parametrize("c", CURVATURES)
def test_gyromidpoint_matches_geoopt(c, path):
    """The written-out midpoint equals geoopt's generic weighted_midpoint followed by its projection."""
    from geoopt.manifolds.stereographic import math as gm

    x = ball_points(30, 4, c, max_radius=0.999, seed=22).reshape(5, 6, 4)
    w = torch.rand(5, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(23))
    k = torch.tensor(-c, dtype=torch.float64)
    for weights in (w, None):
        expected = gm.project(gm.weighted_midpoint(x, weights, k=k, reducedim=[1]), k=k)
        torch.testing.assert_close(g.gyromidpoint(x, weights, c), expected, rtol=1e-9, atol=1e-10)


def test_gyromidpoint_gradient_at_the_origin(path):
    p = ball_points(3, 4, 1.0, seed=24).requires_grad_()
    m = g.gyromidpoint(torch.stack([p, -p], 1))
    assert (m == 0).all()
    m.sum().backward()
    assert torch.isfinite(p.grad).all()


def gyromidpoint_by_autograd(x, weights, c):
    """The closed form of geometry.gyromidpoint as plain torch ops, differentiated by autograd."""
    lam = 2 / (1 - c * (x * x).sum(-1, keepdim=True)).clamp_min(1e-15)
    w_lam, w_sum = (lam, x.shape[-2]) if weights is None else (weights.unsqueeze(-1) * lam, weights.sum(-1, keepdim=True))
    y = (w_lam * x).sum(-2) / (w_lam.sum(-2) - w_sum).clamp_min(1e-10)
    cy2 = c * (y * y).sum(-1, keepdim=True)
    return y * torch.minimum(1 / (1 + (1 - cy2).clamp_min(1e-15).sqrt()), (1 - 1e-5) / cy2.clamp_min(1e-30).sqrt())


@pytest.mark.parametrize("c", [0.5, 2.0])
def test_gyromidpoint_hand_written_backward(c, path):
    """The gyromidpoint's written-out backward: float64 gradcheck with and without weights inside the ball,
    and, where the midpoint lands on the projection radius (too ill-conditioned for finite differences),
    the same gradients as autograd through the closed form."""
    x = ball_points(12, 3, c, max_radius=0.6, seed=27).reshape(4, 3, 3).requires_grad_()
    weights = (torch.rand(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(27)) + 0.1).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: g.gyromidpoint(x, None, c), (x,))
    assert torch.autograd.gradcheck(lambda x, w: g.gyromidpoint(x, w, c), (x, weights))
    # all points within 1e-7 of one point at √c‖x‖ = 0.999997: the midpoint is capped at the radius 1 - 1e-5
    spot = torch.tensor([0.999997, 0.0, 0.0], dtype=torch.float64)
    x = ((ball_points(12, 3, 1.0, seed=28).reshape(4, 3, 3) * 1e-7 + spot) / math.sqrt(c)).requires_grad_()
    r = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(29))
    for w in (weights, None):
        m = g.gyromidpoint(x, w, c)
        assert (math.sqrt(c) * m.norm(dim=-1) > 1 - 1.1e-5).all()  # the cap is what is tested
        got = torch.autograd.grad((m * r).sum(), [x] + ([w] if w is not None else []))
        want = torch.autograd.grad((gyromidpoint_by_autograd(x, w, c) * r).sum(), [x] + ([w] if w is not None else []))
        for a, b in zip(got, want):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


def test_fused_expmap0_add_gradient_when_the_squared_norm_overflows(path):
    """float32 tangent vectors with ‖v‖² = inf take the scaled-norm branch of the written-out backward:
    the same gradients as autograd through expmap0 (which scales too) and mobius_add / logmap0."""
    gen = torch.Generator().manual_seed(30)
    v = (torch.randn(8, 4, generator=gen) * 1e20).requires_grad_()
    b = (torch.randn(4, generator=gen) * 0.3).requires_grad_()
    r = torch.randn(8, 4, generator=gen)
    assert not torch.isfinite((v * v).sum(-1)).any()
    for fused, composed in (
        (g.expmap0_add, lambda v, b: g.mobius_add(g.expmap0(v), b)),
        (g.logmap0_expmap0_add, lambda v, b: g.logmap0(g.mobius_add(g.expmap0(v), b))),
    ):
        got = torch.autograd.grad((fused(v, b) * r).sum(), (v, b))
        want = torch.autograd.grad((composed(v, b) * r).sum(), (v, b))
        for x, y in zip(got, want):
            torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-4 * float(y.abs().max()))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_kernels_equal_the_torch_version(dtype, monkeypatch):
    """On CPU the fused Möbius layer (with and without its ReLU) and the gyromidpoint run as numba kernels:
    values and gradients equal the torch version's (the one other devices run), batch dims and per-row biases
    included, and a NaN input stays NaN (the encoder's bad-input check relies on it)."""
    gen = torch.Generator().manual_seed(31)
    v = torch.randn(4, 7, 6, generator=gen, dtype=dtype) * 1.5
    biases = (ball_points(1, 6, 1.0, max_radius=0.8, seed=32)[0], ball_points(28, 6, 1.0, max_radius=0.9, seed=33).reshape(4, 7, 6))
    x = ball_points(28, 6, 1.0, max_radius=0.95, seed=34).reshape(4, 7, 6).to(dtype)
    w = torch.rand(4, 7, generator=gen, dtype=dtype)
    cases = [(lambda v, b: g.expmap0_add(v, b, 0.7), v, b.to(dtype)) for b in biases]
    cases += [(lambda v, b, relu=relu: g.logmap0_expmap0_add(v, b, 0.7, relu=relu), v, b.to(dtype)) for b in biases for relu in (False, True)]
    cases += [(lambda x, w: g.gyromidpoint(x, w, 1.3), x, w), (lambda x: g.gyromidpoint(x, None, 1.3), x)]

    def run(fn, inputs):
        inputs = [t.clone().requires_grad_() for t in inputs]
        out = fn(*inputs)
        r = torch.randn(out.shape, generator=torch.Generator().manual_seed(35), dtype=dtype)
        return out, out.grad_fn.name(), torch.autograd.grad((out * r).sum(), inputs)

    tol = dict(rtol=1e-4, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-12)
    for fn, *inputs in cases:
        out, node, grads = run(fn, inputs)
        assert "CPU" in node
        with monkeypatch.context() as m:
            m.setattr(g, "_compiled", lambda *tensors: False)
            want, want_node, want_grads = run(fn, inputs)
        assert "CPU" not in want_node
        torch.testing.assert_close(out, want, **tol)
        for got, expected in zip(grads, want_grads):
            torch.testing.assert_close(got, expected, **tol)
    nan = v.clone()
    nan[1, 2, 3] = float("nan")
    assert g.logmap0_expmap0_add(nan, biases[0].to(dtype), relu=True)[1, 2].isnan().all()
    with torch.inference_mode():
        in_inference = g.expmap0_add(v, biases[0].to(dtype))
    torch.testing.assert_close(in_inference, g.expmap0_add(v, biases[0].to(dtype)))
