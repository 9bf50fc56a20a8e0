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
    transport0(x, v, c)                 eq. 6: parallel transport of v from T_0 to T_x
    lambda_x(x, c)                      conformal factor 2 / (1 - c‖x‖²)
    dist(x, y, c) / dist0(x, c)         eq. 2 (geodesic distance)
    pairwise_dist(x, c)                 [..., N, d] -> [..., N, N]
    gyromidpoint(x, weights, c)         weighted Möbius gyromidpoint over dim -2

Numerics (float32): geoopt clamps artanh at 1 - 1e-7 and tanh at 15, and its projection keeps
points at norm <= (1 - 4e-3)/√c. ``expmap0`` here also survives tangent vectors whose squared
norm overflows (geoopt's returns 0 for ‖v‖ ≳ 1e19): the norm is taken after scaling by the
largest entry.
"""

from __future__ import annotations

import math
import warnings

import torch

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
    return torch.tensor(-check_curvature(c), dtype=like.dtype, device=like.device)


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


def gyromidpoint(x: torch.Tensor, weights: torch.Tensor | None = None, c=1.0) -> torch.Tensor:
    """Weighted Möbius gyromidpoint of the points ``x`` [..., n, d] over dim -2 -> [..., d].

    ``m = ½ ⊗ (Σ_i w_i λ_i x_i / Σ_i w_i (λ_i - 1))``; only the relative weights matter, a
    zero weight removes a point. ``weights`` has shape [..., n] and must be >= 0 with a positive
    sum for every midpoint (an all-zero set has no midpoint).
    """
    if weights is not None and weights.shape != x.shape[:-1]:
        raise ValueError(
            f"gyromidpoint weights must have shape {tuple(x.shape[:-1])} (the points' shape without "
            f"the last dim), got {tuple(weights.shape)}"
        )
    k = _k(c, x)
    mid = _gm.weighted_midpoint(x, weights, k=k, reducedim=[x.dim() - 2], dim=-1, keepdim=False)
    return project(mid, c)
