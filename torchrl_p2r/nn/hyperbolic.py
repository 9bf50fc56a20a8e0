"""Möbius linear layer and hyperbolic MLP.

``MobiusLinear``: ``y = (M ⊗_c x) ⊕_c b`` — eq. 8 for the weight, eq. 9 for the bias, which is a
point of the ball stored as a geoopt ``ManifoldParameter`` (Riemannian optimisers keep it inside).
Eq. 9's ``exp_x(P_{0→x}(log_0 b))`` equals the Möbius sum ``x ⊕_c b``, which is what is computed.

``HyperbolicMLP``: eq. 10, layers of MobiusLinear with a pointwise non-linearity φ applied through
the origin, ``φ^⊗(x) = exp_0(φ(log_0 x))``, between layers (not after the last, so the output can
reach every direction of the ball).

Both layers also take their input as a tangent vector at the origin (``forward_tangent(u)`` with
``u = log_0 x``): since ``M ⊗_c x = exp_0(M log_0 x)`` exactly, a layer is one matmul and the fused
``exp_0(·) ⊕ b`` of geometry.py, and between layers the fused ``log_0(exp_0(·) ⊕ b)``: no exp/log
round trip. ``forward(x)`` is ``forward_tangent(log_0 x)``. ``forward_tangent(u, scale=s)`` takes
the tangent vector ``s·u`` (the scale multiplies the weight, which is cheaper than scaling u).

With ReLU or LeakyReLU on CPU tensors the whole ``forward_tangent`` is one autograd node (:class:`_ReluMLPCPU`:
matmuls and the compiled Möbius passes of numba_geometry.py), with the layer-by-layer graph's values and gradients.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from torchrl_p2r import geometry
from torchrl_p2r import numba_geometry as _nk

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import geoopt


class MobiusLinear(nn.Module):
    """``y = (M ⊗_c x) ⊕_c b`` from ``B_c^in`` to ``B_c^out``.

    Args:
        in_features, out_features: sizes of the input and output points.
        c: curvature of the ball, > 0.
        bias: learn a Möbius bias ``b ∈ B_c^out`` (starts at the origin).
    """

    def __init__(self, in_features: int, out_features: int, *, c: float = 1.0, bias: bool = True):
        super().__init__()
        for name, value in (("in_features", in_features), ("out_features", out_features)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"MobiusLinear {name} must be a positive int, got {value!r}")
        self.in_features, self.out_features = in_features, out_features
        self.c = geometry.check_curvature(c)
        self.weight = nn.Parameter(torch.empty(out_features, in_features))
        nn.init.xavier_uniform_(self.weight)
        self.ball = geoopt.PoincareBall(c=self.c)
        if bias:
            self.bias = geoopt.ManifoldParameter(torch.zeros(out_features), manifold=self.ball)
        else:
            self.register_parameter("bias", None)

    def _matmul(self, u: torch.Tensor, scale: torch.Tensor | float | None) -> torch.Tensor:
        weight = self.weight if scale is None else self.weight * scale
        return u @ weight.T

    def _bias(self, like: torch.Tensor) -> torch.Tensor:
        return self.bias if self.bias is not None else like.new_zeros(self.out_features)

    def forward_tangent(self, u: torch.Tensor, scale: torch.Tensor | float | None = None) -> torch.Tensor:
        """The layer applied to the point ``exp_0(s·u)``, given the tangent vector ``u`` at 0 and ``s = scale``."""
        v = self._matmul(u, scale)
        return geometry.expmap0_add(v, self._bias(v), self.c)

    def forward_tangent_to_tangent(
        self, u: torch.Tensor, scale: torch.Tensor | float | None = None, relu: bool = False
    ) -> torch.Tensor:
        """``log_0`` of :meth:`forward_tangent`: the output as a tangent vector at 0 (ReLU'd when ``relu``)."""
        v = self._matmul(u, scale)
        return geometry.logmap0_expmap0_add(v, self._bias(v), self.c, relu=relu)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_tangent(geometry.logmap0(x, self.c))

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, c={self.c}, bias={self.bias is not None}"


class _ReluMLPCPU(torch.autograd.Function):
    """:meth:`HyperbolicMLP.forward_tangent` with a (leaky) ReLU between layers, on CPU tensors, as one autograd
    node: per layer a matmul and numba_geometry's compiled Möbius-layer pass (its ReLU included), forward and
    backward. On small batches the layer-by-layer graph (matmul, transpose, scale and Möbius nodes) costs more in
    autograd bookkeeping than in arithmetic. Inputs: ``u``, ``scale`` (tensor, number or None), the curvature, the
    ball's radius fraction, the ReLU's negative slope (0: ReLU), whether grad is enabled, then weight, bias of each
    layer; the gradients are the layer-by-layer ones (tested)."""

    @staticmethod
    def forward(ctx, u, scale, c: float, max_frac: float, slope: float, grad_enabled: bool, *params):
        weights, biases = params[0::2], params[1::2]
        need_grad = grad_enabled and any(ctx.needs_input_grad)  # needs_input_grad is set under no_grad too
        s = None if scale is None else float(scale)
        x = u.detach().reshape(-1, u.shape[-1])
        layers = []  # per layer: input (tensor), then v, bias, output and coefficients as numpy arrays
        for i, (w, b) in enumerate(zip(weights, biases)):
            hidden = i < len(weights) - 1
            v = torch.mm(x, w.detach().t())
            if i == 0 and s is not None:
                v.mul_(s)
            v_np, b_np = v.numpy(), b.detach().numpy().reshape(1, -1)
            out_np = np.empty_like(v_np)
            coef = np.empty((_nk.N_COEF if need_grad else 2, v_np.shape[0]))
            _nk.layer_forward(v_np, b_np, c, max_frac, hidden, hidden, slope, need_grad, out_np, coef)
            layers.append((x, v_np, b_np, out_np, coef))
            x = torch.from_numpy(out_np)
        if need_grad:
            ctx.save_for_backward(u, *params)  # for autograd's in-place checks; the pass's own arrays are on ctx
            ctx.layers, ctx.s, ctx.c, ctx.slope = layers, s, c, slope
        return x.view(*u.shape[:-1], x.shape[-1])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out):
        _, *params = ctx.saved_tensors
        weights = params[0::2]
        need_u, need_s, *need_params = ctx.needs_input_grad[:2] + ctx.needs_input_grad[6:]
        grads = [None] * len(params)
        g_s = None
        g = g_out.reshape(-1, g_out.shape[-1]).contiguous()
        for i in reversed(range(len(weights))):
            x, v_np, b_np, out_np, coef = ctx.layers[i]
            hidden = i < len(weights) - 1
            need_w, need_b = need_params[2 * i], need_params[2 * i + 1]
            g_v_np = np.empty_like(v_np)
            g_b_np = np.empty_like(b_np) if need_b else b_np[:0]
            _nk.layer_backward(g.numpy(), v_np, b_np, out_np, coef, ctx.c, hidden, ctx.slope, True, need_b, g_v_np,
                               g_b_np)
            g_v = torch.from_numpy(g_v_np)
            if need_b:
                grads[2 * i + 1] = torch.from_numpy(g_b_np).view(-1)
            scaled = i == 0 and ctx.s is not None  # v = s x Wᵀ
            if need_w or (scaled and need_s):
                g_w = g_v.t().mm(x)
                if scaled and need_s:
                    g_s = (g_w * weights[i].detach()).sum()
                if need_w:
                    grads[2 * i] = g_w.mul_(ctx.s) if scaled else g_w
            if i or need_u:
                g = g_v.mm(weights[i].detach())
                if scaled:
                    g.mul_(ctx.s)
        g_u = g.view(g_out.shape[:-1] + (g.shape[-1],)) if need_u else None
        return (g_u, g_s, None, None, None, None, *grads)


class HyperbolicMLP(nn.Module):
    """Eq. 10: ``MobiusLinear -> φ^⊗ -> ... -> MobiusLinear`` on the ball ``B_c``.

    Args:
        in_features: size of the input points.
        hidden: widths of the hidden layers (may be empty: one MobiusLinear).
        out_features: size of the output points.
        c: curvature, > 0.
        activation_class: the pointwise non-linearity φ (an ``nn.Module`` class, or a callable returning a module,
            e.g. ``functools.partial(nn.LeakyReLU, 0.1)``), default ReLU.
    """

    def __init__(
        self,
        in_features: int,
        hidden: Sequence[int],
        out_features: int,
        *,
        c: float = 1.0,
        activation_class: type[nn.Module] = nn.ReLU,
    ):
        super().__init__()
        self.c = geometry.check_curvature(c)
        widths = [in_features, *hidden, out_features]
        self.layers = nn.ModuleList(MobiusLinear(a, b, c=self.c) for a, b in zip(widths[:-1], widths[1:]))
        self.activation = activation_class()

    def forward_tangent(self, u: torch.Tensor, scale: torch.Tensor | float | None = None) -> torch.Tensor:
        """The network applied to the point ``exp_0(s·u)``, given ``u`` in the tangent space at 0 and ``s = scale``."""
        if self._runs_compiled(u):
            params = [t for layer in self.layers for t in (layer.weight, layer.bias)]
            max_frac = geometry._max_radius_fraction(u.dtype)
            slope = float(getattr(self.activation, "negative_slope", 0.0))
            return _ReluMLPCPU.apply(u, scale, self.c, max_frac, slope, torch.is_grad_enabled(), *params)
        *hidden, last = self.layers
        fuse_relu = type(self.activation) is nn.ReLU  # applied inside the layer's fused pass
        for layer in hidden:
            if fuse_relu:
                u = layer.forward_tangent_to_tangent(u, scale, relu=True)
            else:
                u = self.activation(layer.forward_tangent_to_tangent(u, scale))
            scale = None
        return last.forward_tangent(u, scale)

    def _runs_compiled(self, u: torch.Tensor) -> bool:
        """(Leaky) ReLU, CPU tensors of one float dtype, every layer with its bias: one compiled node
        (:class:`_ReluMLPCPU`)."""
        if type(self.activation) not in (nn.ReLU, nn.LeakyReLU) or not geometry._compiled(u):
            return False
        return all(
            layer.bias is not None and t.is_cpu and t.dtype == u.dtype for layer in self.layers for t in (layer.weight, layer.bias)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_tangent(geometry.logmap0(x, self.c))
