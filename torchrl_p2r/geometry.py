"""Poincaré-ball operations (paper eq. 2-6), on top of geoopt's stereographic math.

This module is the one home of curvature math in torchrl-p2r. Every function takes the
curvature ``c > 0`` of the ball ``B_c = {x : c‖x‖² < 1}`` as an argument (geoopt writes the
sectional curvature as ``k = -c``). Points live on the last dimension.

Public functions:
    check_curvature(c)                  validated float c > 0
    project(x, c)                       pull points back inside the ball (geoopt's margin)
    expmap0(v, c) / logmap0(x, c)       eq. 7 / eq. 5 at the origin
    expmap(x, v, c) / logmap(x, y, c)   eq. 4 / eq. 5
    mobius_add(x, y, c)                 eq. 3
    mobius_matvec(m, x, c)              eq. 8
    expmap0_add(v, b, c)                exp_0(v) ⊕_c b, fused (a Möbius layer's output)
    logmap0_expmap0_add(v, b, c, relu)  log_0(exp_0(v) ⊕_c b), fused (a hidden Möbius layer, its ReLU optional)
    transport0(x, v, c)                 eq. 6: parallel transport of v from T_0 to T_x
    lambda_x(x, c)                      conformal factor 2 / (1 - c‖x‖²)
    dist(x, y, c) / dist0(x, c)         eq. 2 (geodesic distance)
    pairwise_dist(x, c)                 [..., N, d] -> [..., N, N]
    gyromidpoint(x, weights, c)         weighted Möbius gyromidpoint over dim -2

Two printing slips of the paper are not followed: eq. 3 prints ``(1 + c‖x‖²) y`` in the numerator
where the gyrovector sum (Ganea et al., 2018; geoopt) has ``(1 - c‖x‖²) y`` (the printed form
leaves the ball), and eq. 4 prints ``v / √(c‖v‖)`` for ``v / (√c‖v‖)``.

Numerics (float32): geoopt clamps artanh at 1 - 1e-7 and tanh at 15, and its projection keeps
points at norm <= (1 - 4e-3)/√c. ``expmap0`` here also survives tangent vectors whose squared
norm overflows (geoopt's returns 0 for ‖v‖ ≳ 1e19): the norm is taken after scaling by the
largest entry.

The fused pieces (``expmap0_add``, ``logmap0_expmap0_add``, ``gyromidpoint``) run as compiled loops
(numba_geometry.py) on float32/float64 CPU tensors, and as the torch autograd Functions below elsewhere;
the tests hold both to the same values and gradients.
"""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import torch

from torchrl_p2r import numba_geometry as _nk

with warnings.catch_warnings():
    # geoopt 0.5.1 decorates its functions with torch.jit.script, deprecated in recent torch
    warnings.simplefilter("ignore", DeprecationWarning)
    from geoopt.manifolds.stereographic import math as _gm

__all__ = [
    "check_curvature",
    "project",
    "expmap0",
    "logmap0",
    "expmap",
    "logmap",
    "mobius_add",
    "mobius_matvec",
    "expmap0_add",
    "logmap0_expmap0_add",
    "transport0",
    "lambda_x",
    "dist",
    "dist0",
    "pairwise_dist",
    "gyromidpoint",
]


def check_curvature(c) -> float:
    """Return ``c`` as a float after checking that it is a finite number > 0."""
    if isinstance(c, torch.Tensor):
        if c.numel() != 1:
            raise ValueError(f"curvature c must be a scalar, got a tensor of shape {tuple(c.shape)}")
        c = c.item()
    try:
        value = float(c)
    except (TypeError, ValueError):
        raise TypeError(f"curvature c must be a positive number, got {c!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"curvature c must be a finite number > 0 (the ball is c‖x‖² < 1), got c={c!r}")
    return value


def _k(c, like: torch.Tensor) -> torch.Tensor:
    """geoopt's sectional curvature k = -c as a tensor matching ``like``."""
    return _scalar(-check_curvature(c), like)


def _scalar(value: float, like: torch.Tensor) -> torch.Tensor:
    """``value`` as a 0-dim tensor of ``like``'s dtype and device, built once (cached).

    A Python number in ``tensor * 2.0`` is wrapped into a double tensor and cast on every call (and
    again in the backward pass): on the small per-row tensors of the hot path that doubles the cost
    of each op, so the fused functions below multiply by these cached tensors instead.
    """
    return _scalar_tensor(value, like.dtype, like.device)


@functools.lru_cache(maxsize=256)
def _scalar_tensor(value: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    with torch.inference_mode(False):  # a tensor first made under inference mode could not be saved for backward
        return torch.tensor(value, dtype=dtype, device=device)


def project(x: torch.Tensor, c=1.0) -> torch.Tensor:
    """Rescale points whose norm exceeds ``(1 - eps)/√c`` onto that radius (geoopt's eps)."""
    return _gm.project(x, k=_k(c, x))


def lambda_x(x: torch.Tensor, c=1.0, keepdim: bool = False) -> torch.Tensor:
    """Conformal factor ``λ_x = 2 / (1 - c‖x‖²)``."""
    return _gm.lambda_x(x, k=_k(c, x), keepdim=keepdim)


def _norm_and_direction(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """‖v‖ (keepdim) and v/‖v‖, computed after scaling by max|v| so huge vectors do not overflow."""
    scale = v.detach().abs().amax(dim=-1, keepdim=True)
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    scaled = v / scale
    scaled_norm = scaled.norm(dim=-1, keepdim=True).clamp_min(1e-15)
    return scale * scaled_norm, scaled / scaled_norm


def expmap0(v: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 7: ``exp_0(v) = tanh(√c‖v‖) v / (√c‖v‖)``, projected into the ball.

    Finite for any finite ``v``, including vectors whose squared norm overflows.
    """
    sqrt_c = math.sqrt(check_curvature(c))
    norm, direction = _norm_and_direction(v)
    return project(_gm.tanh(sqrt_c * norm) / sqrt_c * direction, c)


def logmap0(x: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 5 at the origin: ``log_0(x) = artanh(√c‖x‖) x / (√c‖x‖)``."""
    return _gm.logmap0(x, k=_k(c, x))


def expmap(x: torch.Tensor, v: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 4: ``exp_x(v) = x ⊕ tanh(√c λ_x ‖v‖ / 2) v / (√c‖v‖)``, projected into the ball."""
    return project(_gm.expmap(x, v, k=_k(c, x)), c)


def logmap(x: torch.Tensor, y: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 5: ``log_x(y) = 2/(√c λ_x) artanh(√c‖-x ⊕ y‖) (-x ⊕ y)/‖-x ⊕ y‖``."""
    return _gm.logmap(x, y, k=_k(c, x))


def mobius_add(x: torch.Tensor, y: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 3: Möbius addition ``x ⊕_c y`` (broadcasts), projected into the ball."""
    return project(_gm.mobius_add(x, y, k=_k(c, x)), c)


def mobius_matvec(m: torch.Tensor, x: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 8: ``M ⊗_c x = tanh(‖Mx‖/‖x‖ artanh(√c‖x‖)) Mx / (√c‖Mx‖)`` for ``m`` of shape [out, in]."""
    return project(_gm.mobius_matvec(m, x, k=_k(c, x)), c)


def _max_radius_fraction(dtype: torch.dtype) -> float:
    """geoopt's projection margin: points are kept at √c‖x‖ <= 1 - eps."""
    return 1 - (4e-3 if dtype == torch.float32 else 1e-5)


class _MobiusLayer(torch.autograd.Function):
    """``project(exp_0(v) ⊕_c b)`` (or its ``log_0``) as ``α v + β b``, with per-row α, β from ‖v‖², ⟨v,b⟩, ‖b‖².

    With ``y = exp_0(v) = a v`` (a = tanh(√c‖v‖)/(√c‖v‖), ‖y‖ capped at geoopt's projection radius),
    eq. 3 gives ``y ⊕ b = ((1 + 2c⟨y,b⟩ + c‖b‖²) y + (1 - c‖y‖²) b) / D`` with
    ``D = 1 + 2c⟨y,b⟩ + c²‖y‖²‖b‖²``, and ``‖y ⊕ b‖² = (‖y‖² + 2⟨y,b⟩ + ‖b‖²) / D``: every inner
    product is a multiple of ‖v‖² or ⟨v,b⟩, so nothing else is reduced over v. The per-row math runs on
    [..., 1] tensors, where an op costs its dispatch, not its arithmetic: as a plain autograd graph a layer
    was ~45 nodes, so the forward runs unrecorded and the backward is the chain rule of the forward
    written out step by step in reverse (gradcheck'd in the tests). Clamps pass the gradient where
    autograd's do (clamp_min: x >= min, clamp_max: x <= max). Constants are cached 0-dim tensors (see
    :func:`_scalar`) and masks are applied with ``where``, so no op casts. When ‖v‖² overflows, √c‖v‖ is
    measured after scaling (as in :func:`expmap0`).
    """

    @staticmethod
    def forward(ctx, v, b, c: float, max_frac: float, to_tangent: bool):
        one, max_frac_t, c_t = _scalar(1.0, v), _scalar(max_frac, v), _scalar(c, v)
        c_v2 = (v * v).sum(-1, keepdim=True).mul_(c_t)
        # amax of numbers >= 0 is finite exactly when all are (a NaN propagates): one reduction, not isfinite + all
        direction = None
        if c_v2.numel() and not math.isfinite(c_v2.amax().item()):  # ‖v‖² overflowed: the norm after scaling
            norm, direction = _norm_and_direction(v)
            sqrt_c_v = (norm * math.sqrt(c)).clamp_min_(1e-15)
        else:
            sqrt_c_v = c_v2.clamp_min(1e-30).sqrt_()  # clamped before the root: no 0 * inf gradient at v = 0
        vb = (v @ b).unsqueeze(-1) if b.dim() == 1 else (v * b).sum(-1, keepdim=True)
        cb2 = (b * b).sum(-1, keepdim=True).mul_(c_t)
        t = torch.tanh(sqrt_c_v)
        y = t.clamp_max(max_frac)  # √c‖y‖
        a = y / sqrt_c_v
        cy2, cyb2 = y * y, (a * vb).mul_(_scalar(2 * c, vb))  # c‖y‖², 2c⟨y,b⟩
        one_cyb2 = cyb2 + one
        den = torch.addcmul(one_cyb2, cy2, cb2)
        inv_den = den.clamp_min(1e-15).reciprocal_()
        z2 = (cy2 + cyb2).add_(cb2)
        z_frac = z2.clamp_min(0).mul_(inv_den).sqrt_()  # √c‖z‖ before the projection
        z_cap = z_frac.clamp_min(max_frac)
        shrink = max_frac_t / z_cap  # the projection: min(1, max_frac / z_frac)
        coef_v_pre = one_cyb2 + cb2
        coef_v, coef_b = coef_v_pre * a, one - cy2
        scale = shrink * inv_den
        if to_tangent:  # log_0: times artanh(√c‖z‖)/(√c‖z‖), with √c‖z‖ <= the projection radius < 1
            zs = z_frac * shrink
            zs_c = zs.clamp_min(1e-15)
            log_factor = torch.atanh(zs_c).div_(zs_c)
            out_scale = scale * log_factor
        else:
            zs = zs_c = log_factor = None
            out_scale = scale
        alpha, beta = coef_v * out_scale, coef_b * out_scale
        ctx.save_for_backward(
            v, b, alpha, beta, direction, c_v2, sqrt_c_v, vb, cb2, t, y, a, cy2, den, inv_den, z2, z_frac, z_cap, shrink,
            coef_v_pre, coef_v, coef_b, scale, zs, zs_c, log_factor, out_scale,
        )
        ctx.constants = (c, max_frac)
        return torch.addcmul(beta * b, alpha, v)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out):
        (v, b, alpha, beta, direction, c_v2, sqrt_c_v, vb, cb2, t, y, a, cy2, den, inv_den, z2, z_frac, z_cap, shrink,
         coef_v_pre, coef_v, coef_b, scale, zs, zs_c, log_factor, out_scale) = ctx.saved_tensors
        c, max_frac = ctx.constants
        g_alpha = (g_out * v).sum(-1, keepdim=True)
        g_beta = (g_out @ b).unsqueeze(-1) if b.dim() == 1 else (g_out * b).sum(-1, keepdim=True)
        # comparing with a Python number would wrap and cast it on every call
        one, zero, two, tiny, max_frac_t = (_scalar(value, vb) for value in (1.0, 0.0, 2.0, 1e-15, max_frac))
        c_t, two_c = _scalar(c, vb), _scalar(2 * c, vb)
        g_coef_v, g_coef_b = g_alpha * out_scale, g_beta * out_scale
        g_out_scale = torch.addcmul(g_alpha * coef_v, g_beta, coef_b)
        if zs is not None:
            g_scale = g_out_scale * log_factor
            # d/dx (artanh(x)/x) = (1/(1 - x²) - artanh(x)/x) / x
            d_log_factor = torch.addcmul(one, zs_c, zs_c, value=-1).reciprocal_().sub_(log_factor).div_(zs_c)
            g_zs = torch.where(zs >= tiny, (g_out_scale * scale).mul_(d_log_factor), zero)
            g_z_frac, g_shrink = g_zs * shrink, torch.addcmul(g_zs * z_frac, g_scale, inv_den)
        else:
            g_scale = g_out_scale
            g_z_frac, g_shrink = None, g_scale * inv_den
        g_inv_den = g_scale * shrink
        # shrink = max_frac / z_cap, z_cap = max(z_frac, max_frac)
        g_cap = torch.where(z_frac >= max_frac_t, (g_shrink * shrink).div_(z_cap).neg_(), zero)
        g_z_frac = g_cap if g_z_frac is None else g_z_frac.add_(g_cap)
        # z_frac = sqrt(max(z2, 0) * inv_den)
        g_zz = g_z_frac.div_(z_frac).div_(two)
        g_z2 = torch.where(z2 >= zero, g_zz * inv_den, zero)
        g_inv_den.addcmul_(g_zz, z2.clamp_min(0))
        g_den = torch.where(den >= tiny, (g_inv_den * inv_den).mul_(inv_den).neg_(), zero)
        # den = one_cyb2 + cy2 cb2, z2 = cy2 + cyb2 + cb2, coef_v = (one_cyb2 + cb2) a, coef_b = 1 - cy2
        g_coef_v_pre = g_coef_v * a
        g_a = g_coef_v.mul_(coef_v_pre)
        g_cyb2 = (g_coef_v_pre + g_den).add_(g_z2)
        g_cy2 = torch.addcmul(g_z2, g_den, cb2).sub_(g_coef_b)
        g_cb2 = torch.addcmul(g_coef_v_pre, g_den, cy2).add_(g_z2)
        # cyb2 = 2c a vb, cy2 = y², a = y / sqrt_c_v, y = min(tanh(sqrt_c_v), max_frac)
        g_a.addcmul_(g_cyb2, vb, value=2 * c)
        g_vb = (g_cyb2 * a).mul_(two_c)
        g_y = (g_cy2 * y).mul_(two).addcdiv_(g_a, sqrt_c_v)
        g_t = torch.where(t <= max_frac_t, torch.addcmul(one, t, t, value=-1).mul_(g_y), zero)
        g_sqrt_c_v = (g_a * a).div_(sqrt_c_v).neg_().add_(g_t)
        # out = α v + β b; vb = ⟨v, b⟩, cb2 = c‖b‖²
        g_v = g_b = None
        if ctx.needs_input_grad[0]:
            if direction is not None:  # sqrt_c_v = max(√c‖v‖, 1e-15), d‖v‖/dv = v/‖v‖
                g_norm = torch.where(sqrt_c_v >= tiny, g_sqrt_c_v.mul_(_scalar(math.sqrt(c), v)), zero)
                g_v = torch.addcmul(g_out * alpha, g_norm, direction)
            else:  # sqrt_c_v = √(max(c‖v‖², 1e-30))
                g_c_v2 = torch.where(c_v2 >= _scalar(1e-30, v), g_sqrt_c_v.div_(sqrt_c_v).mul_(c_t), zero)
                g_v = torch.addcmul(g_out * alpha, g_c_v2, v)
            g_v.addcmul_(g_vb, b)
        if ctx.needs_input_grad[1]:
            g_b = torch.addcmul(g_out * beta, g_vb, v).addcmul_(g_cb2.mul_(two_c), b).sum_to_size(b.shape)
        return g_v, g_b, None, None, None


def _compiled(x: torch.Tensor, other: torch.Tensor | None = None) -> bool:
    """Whether the compiled CPU kernels of numba_geometry.py take ``x`` (and ``other``): non-empty float32/float64
    CPU tensors of one dtype."""
    return (
        x.dtype in _COMPILED_DTYPES and x.is_cpu and x.numel() > 0
        and (other is None or (other.is_cpu and other.dtype == x.dtype))
    )


_COMPILED_DTYPES = (torch.float32, torch.float64)


class _MobiusLayerCPU(torch.autograd.Function):
    """:class:`_MobiusLayer` (optionally followed by ReLU) as one pass of a compiled loop over rows, forward and
    backward (numba_geometry.layer_forward / layer_backward): on CPU, the ~100 small-tensor ops of the torch
    version cost far more than their arithmetic."""

    @staticmethod
    def forward(ctx, v, b, c: float, max_frac: float, to_tangent: bool, relu: bool, grad_enabled: bool):
        d = v.shape[-1]
        v2 = v.detach().reshape(-1, d).contiguous()
        b2 = b.detach().reshape(1, d) if b.dim() == 1 else b.detach().reshape(-1, d).contiguous()
        # needs_input_grad is set under no_grad too: skip the backward's coefficients there
        need_grad = grad_enabled and (ctx.needs_input_grad[0] or ctx.needs_input_grad[1])
        out = torch.empty(v.shape, dtype=v.dtype)
        coef = np.empty((_nk.N_COEF if need_grad else 2, v2.shape[0]))
        _nk.layer_forward(v2.numpy(), b2.numpy(), c, max_frac, to_tangent, relu, 0.0, need_grad, out.view(-1, d).numpy(), coef)
        if need_grad:
            ctx.save_for_backward(v2, b2, out if relu else None)
            ctx.coef, ctx.c, ctx.relu, ctx.b_shape = coef, c, relu, b.shape
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out):
        v2, b2, out = ctx.saved_tensors
        need_v, need_b = ctx.needs_input_grad[:2]
        g2 = g_out.reshape(v2.shape).contiguous()
        g_v = torch.empty_like(v2) if need_v else v2.new_empty(0, 0)
        g_b = torch.empty_like(b2) if need_b else b2.new_empty(0, 0)
        _nk.layer_backward(
            g2.numpy(), v2.numpy(), b2.numpy(), (v2 if out is None else out.view(v2.shape)).numpy(), ctx.coef,
            ctx.c, ctx.relu, 0.0, need_v, need_b, g_v.numpy(), g_b.numpy(),
        )
        return (
            g_v.view(g_out.shape) if need_v else None,
            g_b.view(ctx.b_shape) if need_b else None,
            None, None, None, None, None,
        )


def _mobius_layer(v: torch.Tensor, b: torch.Tensor, c, to_tangent: bool, relu: bool) -> torch.Tensor:
    c, max_frac = check_curvature(c), _max_radius_fraction(v.dtype)
    if _compiled(v, b) and (b.dim() == 1 or b.shape == v.shape):
        return _MobiusLayerCPU.apply(v, b, c, max_frac, to_tangent, relu, torch.is_grad_enabled())
    out = _MobiusLayer.apply(v, b, c, max_frac, to_tangent)
    return torch.relu(out) if relu else out


def expmap0_add(v: torch.Tensor, b: torch.Tensor, c=1.0) -> torch.Tensor:
    """``exp_0(v) ⊕_c b``, projected into the ball: equal to ``mobius_add(expmap0(v), b)``, in fewer passes."""
    return _mobius_layer(v, b, c, False, False)


def logmap0_expmap0_add(v: torch.Tensor, b: torch.Tensor, c=1.0, relu: bool = False) -> torch.Tensor:
    """``log_0(exp_0(v) ⊕_c b)``: equal to ``logmap0(expmap0_add(v, b))``, without a pass to re-measure the norm.

    ``relu=True`` returns ``relu(log_0(exp_0(v) ⊕_c b))`` (a hidden layer's output and its ReLU in one pass).
    """
    return _mobius_layer(v, b, c, True, relu)


def transport0(x: torch.Tensor, v: torch.Tensor, c=1.0) -> torch.Tensor:
    """Eq. 6: parallel transport of ``v ∈ T_0`` to ``T_x``, ``(λ_0/λ_x) v = (1 - c‖x‖²) v``."""
    return _gm.parallel_transport0(x, v, k=_k(c, x))


def dist(x: torch.Tensor, y: torch.Tensor, c=1.0, keepdim: bool = False) -> torch.Tensor:
    """Eq. 2: geodesic distance ``2/√c artanh(√c‖-x ⊕ y‖)`` (broadcasts over leading dims)."""
    return _gm.dist(x, y, k=_k(c, x), keepdim=keepdim)


def dist0(x: torch.Tensor, c=1.0, keepdim: bool = False) -> torch.Tensor:
    """Distance to the origin, ``2/√c artanh(√c‖x‖)``."""
    return _gm.dist0(x, k=_k(c, x), keepdim=keepdim)


def pairwise_dist(x: torch.Tensor, c=1.0) -> torch.Tensor:
    """All geodesic distances between the points of ``x`` [..., N, d]: a [..., N, N] tensor."""
    return dist(x.unsqueeze(-2), x.unsqueeze(-3), c)


class _Gyromidpoint(torch.autograd.Function):
    """:func:`gyromidpoint`'s maths on [..., n, 1] / [..., 1] tensors, as one node with a written-out backward
    (as a plain graph it was ~27 nodes; see :class:`_MobiusLayer` for why that count is the cost).
    ``minimum(half, cap)`` passes the gradient to ``half`` where ``half <= cap``, else to ``cap``."""

    @staticmethod
    def forward(ctx, x, weights, c: float, max_frac: float):
        one, c_t, max_frac_t = _scalar(1.0, x), _scalar(c, x), _scalar(max_frac, x)
        lam_den = one - (x * x).sum(-1, keepdim=True).mul_(c_t)
        lam = lam_den.clamp_min(1e-15).reciprocal_().mul_(_scalar(2.0, x))  # λ_i
        if weights is None:
            w_lam, w_sum = lam, _scalar(float(x.shape[-2]), x)
        else:
            w_lam, w_sum = weights.unsqueeze(-1) * lam, weights.sum(-1, keepdim=True)
        mid_den = w_lam.sum(-2) - w_sum
        mid_den_c = mid_den.clamp_min(1e-10)
        y = (w_lam * x).sum(-2).div_(mid_den_c)  # 2 ⊗ m
        cy2 = (y * y).sum(-1, keepdim=True).mul_(c_t)
        root_arg = one - cy2
        root = root_arg.clamp_min(1e-15).sqrt_()
        half = (root + one).reciprocal_()
        cy2_c = cy2.clamp_min(1e-30)
        cap = cy2_c.rsqrt().mul_(max_frac_t)  # geoopt's projection of y·half
        take_half = half <= cap
        factor = torch.where(take_half, half, cap)
        ctx.save_for_backward(x, weights, lam_den, lam, w_lam, mid_den, mid_den_c, y, cy2, root_arg, root, half, cy2_c, cap, take_half, factor)
        ctx.c = c
        return y * factor

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out):
        x, weights, lam_den, lam, w_lam, mid_den, mid_den_c, y, cy2, root_arg, root, half, cy2_c, cap, take_half, factor = ctx.saved_tensors
        zero, tiny, two_c = _scalar(0.0, x), _scalar(1e-15, x), _scalar(2 * ctx.c, x)
        g_factor = (g_out * y).sum(-1, keepdim=True)
        g_y = g_out * factor
        g_half = torch.where(take_half, g_factor, zero)
        g_cap = torch.where(take_half, zero, g_factor)
        # half = 1/(1 + root), root = √max(1 - cy2, 1e-15), cap = max_frac / √max(cy2, 1e-30)
        g_root = (g_half * half).mul_(half).neg_()
        g_cy2 = torch.where(root_arg >= tiny, g_root.div_(root).mul_(_scalar(-0.5, x)), zero)
        g_cy2_c = (g_cap * cap).div_(cy2_c).mul_(_scalar(-0.5, x))
        g_cy2.add_(torch.where(cy2 >= _scalar(1e-30, x), g_cy2_c, zero))
        # cy2 = c‖y‖², y = num / max(mid_den, 1e-10)
        g_y.addcmul_(g_cy2.mul_(two_c), y)
        g_num = g_y.div_(mid_den_c)
        g_mid_den = torch.where(mid_den >= _scalar(1e-10, x), (g_num * y).sum(-1, keepdim=True).neg_(), zero)
        # num = Σ_i w_lam_i x_i, mid_den = Σ_i w_lam_i - w_sum
        g_num = g_num.unsqueeze(-2)
        g_x = g_num * w_lam
        g_w_lam = (g_num * x).sum(-1, keepdim=True).add_(g_mid_den.unsqueeze(-2))
        g_weights = None
        if weights is None:
            g_lam = g_w_lam
        else:
            g_lam = g_w_lam * weights.unsqueeze(-1)
            if ctx.needs_input_grad[1]:
                g_weights = (g_w_lam * lam).squeeze(-1).sub_(g_mid_den)
        # λ = 2 / max(1 - c‖x‖², 1e-15)
        g_lam_den = torch.where(lam_den >= tiny, (g_lam * lam).mul_(lam).mul_(_scalar(-0.5, x)), zero)
        g_x.addcmul_(g_lam_den.mul_(two_c).neg_(), x)
        return g_x, g_weights, None, None


class _GyromidpointCPU(torch.autograd.Function):
    """:class:`_Gyromidpoint` as one pass of a compiled loop over the point sets, forward and backward
    (numba_geometry.midpoint_forward / midpoint_backward; the backward recomputes the forward's terms)."""

    @staticmethod
    def forward(ctx, x, weights, c: float, max_frac: float):
        *batch, n, d = x.shape
        x3 = x.detach().contiguous().numpy().reshape(-1, n, d)
        if weights is None:
            w2 = np.ones(x3.shape[:2], dtype=x3.dtype)
        else:  # bool weights (0/1) are read as bytes
            w = weights.detach().view(torch.uint8) if weights.dtype == torch.bool else weights.detach().to(x.dtype)
            w2 = w.contiguous().numpy().reshape(x3.shape[:2])
        out = np.empty((x3.shape[0], d), dtype=x3.dtype)
        _nk.midpoint_forward(x3, w2, c, max_frac, out)
        ctx.save_for_backward(x, weights)  # for autograd's in-place checks; the kernel reads the arrays on ctx
        ctx.arrays, ctx.constants = (x3, w2), (c, max_frac, x.shape, None if weights is None else weights.shape)
        return torch.from_numpy(out).view(*batch, d)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out):
        ctx.saved_tensors  # raises if x or weights were modified in place since the forward pass
        (x3, w2), (c, max_frac, x_shape, w_shape) = ctx.arrays, ctx.constants
        need_w = w_shape is not None and ctx.needs_input_grad[1]
        g_x = np.empty_like(x3)
        g_w = np.empty(w2.shape if need_w else (0, 0), dtype=x3.dtype)
        g2 = g_out.contiguous().numpy().reshape(x3.shape[0], x3.shape[2])
        _nk.midpoint_backward(g2, x3, w2, c, max_frac, need_w, g_x, g_w)
        return torch.from_numpy(g_x).view(x_shape), torch.from_numpy(g_w).view(w_shape) if need_w else None, None, None


def gyromidpoint(x: torch.Tensor, weights: torch.Tensor | None = None, c=1.0) -> torch.Tensor:
    """Weighted Möbius gyromidpoint of the points ``x`` [..., n, d] over dim -2 -> [..., d].

    ``m = ½ ⊗ (Σ_i w_i λ_i x_i / Σ_i w_i (λ_i - 1))``; only the relative weights matter, a
    zero weight removes a point. ``weights`` has shape [..., n] and must be >= 0 with a positive
    sum for every midpoint (an all-zero set has no midpoint); a bool mask weighs its points 0 or 1.
    """
    if weights is not None and weights.shape != x.shape[:-1]:
        raise ValueError(
            f"gyromidpoint weights must have shape {tuple(x.shape[:-1])} (the points' shape without "
            f"the last dim), got {tuple(weights.shape)}"
        )
    # Written out rather than geoopt's generic weighted_midpoint (tan_k/artan_k for any curvature sign,
    # an antipode check, ~4x the ops): the Möbius half ½ ⊗ y = tanh(½ artanh(√c‖y‖)) y/(√c‖y‖) is
    # exactly y / (1 + √(1 - c‖y‖²)), and the projection onto geoopt's radius folds into that scale.
    c, max_frac = check_curvature(c), _max_radius_fraction(x.dtype)
    if _compiled(x) and (weights is None or weights.is_cpu):
        return _GyromidpointCPU.apply(x, weights, c, max_frac)
    return _Gyromidpoint.apply(x, weights, c, max_frac)
