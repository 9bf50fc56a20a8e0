"""P2REncoder: a trajectory -> a point of the Poincaré ball (paper eq. 7-10).

Public API (stable):

    encoder = P2REncoder(feature_dim=F, window=W, hidden=(64, 64), embedding_dim=8, c=1.0,
                         input_scale=None, learn_input_scale=True, activation_class=LEAKY_RELU,
                         in_keys=("trajectory", "trajectory_mask"), out_keys=("embedding",))
    td = encoder(TensorDict({"trajectory": x, "trajectory_mask": m}, batch_size=B))
    td["embedding"]            # [*B, d], inside the ball c‖z‖² < 1
    encoder.embed(x, m)        # the same on plain tensors
    encoder.c, encoder.embedding_dim, encoder.window, encoder.feature_dim

How a trajectory ``x`` [*B, T, F] with mask ``m`` [*B, T] (True = valid step) is encoded:

1. Masked steps are zeroed, so their content never matters. When T is not a multiple of W, the
   trajectory is padded at the end with masked steps up to the next multiple.
2. It is cut into ``n = T/W`` windows of W consecutive steps, each flattened to W·F numbers.
   A window is valid when at least one of its steps is valid.
3. Each window ``w`` goes into the ball as ``exp_0(s·w)`` (eq. 7), ``s`` the input scale (learned
   in log space, or fixed), which keeps the map away from saturation; by default
   ``s = 1/√(W·F)``, so a window of unit-variance features has a tangent norm near 1.
4. The HyperbolicMLP (eq. 8-10) maps each window's point to a point of ``B_c^d``.
5. The embedding is the Möbius gyromidpoint of the valid windows' points, each weighted 1.
   With T = W there is one window and the output is exactly eq. 10 on the flattened trajectory.

Every trajectory needs at least one valid step (an empty one has no embedding: error). The trajectory's dtype
must be the encoder's (float32 by default; ``encoder.double()`` for float64).

The curvature is part of the state dict (buffer ``module.curvature``): loading a state dict saved with another c
is refused, naming both values, since the forward pass and geoopt's ball (which the Riemannian optimiser uses on
the Möbius biases) must agree on it. State dicts saved before the buffer existed still load (their c is read from
the balls' stored ``isp_c`` and checked the same way).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import partial

import torch
import torch.nn.functional as F
from tensordict.utils import NestedKey
from torch import nn

from torchrl_p2r import geometry
from torchrl_p2r.encoders.trajectory import TrajectoryEncoder, zero_masked_steps
from torchrl_p2r.nn import HyperbolicMLP

# eq. 10's φ, which the paper leaves open (see P2REncoder's activation_class)
LEAKY_RELU = partial(nn.LeakyReLU, 0.1)


class P2RTrajectoryNet(nn.Module):
    """The tensor-level P2R encoder: ``(trajectory [*B,T,F], mask [*B,T]) -> [*B,d]``."""

    def __init__(
        self,
        feature_dim: int,
        window: int,
        hidden: Sequence[int],
        embedding_dim: int,
        *,
        c: float = 1.0,
        input_scale: float | None = None,
        learn_input_scale: bool = True,
        activation_class: Callable[[], nn.Module] = LEAKY_RELU,
    ):
        super().__init__()
        for name, value in (("feature_dim", feature_dim), ("window", window), ("embedding_dim", embedding_dim)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"P2REncoder {name} must be a positive int, got {value!r}")
        self.feature_dim, self.window, self.embedding_dim = feature_dim, window, embedding_dim
        self.c = geometry.check_curvature(c)
        if input_scale is None:
            input_scale = 1.0 / math.sqrt(window * feature_dim)
        if not (isinstance(input_scale, (int, float)) and math.isfinite(input_scale) and input_scale > 0):
            raise ValueError(f"P2REncoder input_scale must be a finite number > 0, got {input_scale!r}")
        log_scale = torch.tensor(math.log(input_scale))
        if learn_input_scale:
            self.log_input_scale = nn.Parameter(log_scale)
        else:
            self.register_buffer("log_input_scale", log_scale)
        self.mlp = HyperbolicMLP(window * feature_dim, hidden, embedding_dim, c=self.c, activation_class=activation_class)
        # saved so that a state dict says which ball its Möbius biases live on; checked on load
        self.register_buffer("curvature", torch.tensor(self.c, dtype=torch.float64))

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        key = prefix + "curvature"
        if key in state_dict:
            saved, where = float(state_dict[key]), key
        else:
            # saved before the buffer existed: geoopt's balls store c as isp_c = softplus⁻¹(c)
            isp = [k for k in state_dict if k.startswith(prefix) and k.endswith(".ball.isp_c")]
            saved = float(F.softplus(state_dict[isp[0]].double())) if isp else self.c
            where = isp[0] if isp else "(none saved)"
            state_dict[key] = torch.tensor(saved, dtype=torch.float64)
        # float32 state dicts hold c to ~1e-7; any real mismatch is far larger
        if not math.isclose(saved, self.c, rel_tol=1e-5):
            raise ValueError(
                f"this P2R encoder has curvature c={self.c:g} but the state dict was saved with c={saved:g} "
                f"({where}); build the encoder with c={saved:g} to load it"
            )
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    @property
    def input_scale(self) -> torch.Tensor:
        return self.log_input_scale.exp()

    def _check(self, trajectory: torch.Tensor, mask: torch.Tensor) -> None:
        if not isinstance(trajectory, torch.Tensor) or trajectory.dim() < 2:
            shape = tuple(trajectory.shape) if isinstance(trajectory, torch.Tensor) else type(trajectory).__name__
            raise ValueError(f"trajectory must have shape [*B, T, F] (rank >= 2), got {shape}")
        if trajectory.shape[-1] != self.feature_dim:
            raise ValueError(
                f"trajectory has {trajectory.shape[-1]} features (shape {tuple(trajectory.shape)}); "
                f"this encoder was built for feature_dim={self.feature_dim}"
            )
        if not trajectory.is_floating_point():
            raise TypeError(f"trajectory must be a floating-point tensor, got dtype {trajectory.dtype}")
        dtype = self.mlp.layers[0].weight.dtype
        if trajectory.dtype != dtype:
            raise TypeError(
                f"trajectory has dtype {trajectory.dtype} but this encoder's parameters are {dtype}; convert the "
                f"trajectory (trajectory.to({dtype})) or the encoder (encoder.to({trajectory.dtype}))"
            )
        if not isinstance(mask, torch.Tensor) or mask.shape != trajectory.shape[:-1]:
            shape = tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise ValueError(
                f"trajectory_mask must have shape {tuple(trajectory.shape[:-1])} (the trajectory's [*B, T]), got {shape}"
            )
        if mask.dtype != torch.bool:
            raise TypeError(f"trajectory_mask must be a bool tensor (True = valid step), got dtype {mask.dtype}")
        if trajectory.shape[-2] == 0:
            raise ValueError(f"trajectory has no steps (shape {tuple(trajectory.shape)})")
        has_step = mask.any(dim=-1)
        if not has_step.all():
            empty = ~has_step
            first = [int(i) for i in empty.nonzero()[0]]
            raise ValueError(
                f"every trajectory needs at least one valid step; trajectory at batch index {first} "
                f"is fully masked ({int(empty.sum())} such trajectories)"
            )

    def windows(self, trajectory: torch.Tensor, mask: torch.Tensor, masked_steps_zero: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Zero masked steps, pad T to a multiple of W, cut: ([*B, n, W·F], window_valid [*B, n])."""
        *batch, T, F_ = trajectory.shape
        trajectory = zero_masked_steps(trajectory, mask, masked_steps_zero)
        pad = -T % self.window
        if pad:
            trajectory = F.pad(trajectory, (0, 0, 0, pad))
            mask = F.pad(mask, (0, pad), value=False)
        n = (T + pad) // self.window
        flat = trajectory.reshape(*batch, n, self.window * F_)
        valid = mask.reshape(*batch, n, self.window).any(dim=-1)
        return flat, valid

    def forward(self, trajectory: torch.Tensor, trajectory_mask: torch.Tensor, masked_steps_zero: bool = False
                ) -> torch.Tensor:
        self._check(trajectory, trajectory_mask)
        flat, valid = self.windows(trajectory, trajectory_mask, masked_steps_zero)
        # exp_0(s·w) followed by the first Möbius matvec is exp_0(M s w): the MLP takes the tangent vector
        points = self.mlp.forward_tangent(flat, scale=self.input_scale)
        embedding = geometry.gyromidpoint(points, valid, self.c)
        # a NaN or inf in a valid step always reaches the output; checking there is cheaper than the input, and
        # the embedding's sum (of numbers inside the ball) is finite exactly when all of them are
        if not math.isfinite(embedding.sum().item()):
            bad = ~torch.isfinite(flat).flatten(-2).all(-1)
            where = [int(i) for i in bad.nonzero()[0]] if bad.any() else "none found (a numerical failure)"
            raise ValueError(f"trajectory has NaN or infinite values in valid (unmasked) steps, at batch index {where}")
        return embedding


class P2REncoder(TrajectoryEncoder):
    """TensorDict face of :class:`P2RTrajectoryNet`: reads a trajectory and its mask, writes the embedding.

    Args:
        feature_dim: F, features per step (observation ⊕ one-hot action).
        window: W, steps per window.
        hidden: widths of the hyperbolic MLP's hidden layers.
        embedding_dim: d, size of the embedding.
        c: curvature of the ball, > 0.
        input_scale: s in ``exp_0(s·w)``; default ``1/√(W·F)``.
        learn_input_scale: learn s (in log space) or keep it fixed.
        activation_class: the pointwise non-linearity φ of eq. 10 (a module class, or a callable returning a
            module), default ``LeakyReLU(0.1)``: with ReLU, training could switch every unit of the first hidden
            layer off on every input while the policies are still alike, and nothing brings them back.
        in_keys: (trajectory key, mask key). out_keys: (embedding key,).
    """

    def __init__(
        self,
        feature_dim: int,
        window: int,
        hidden: Sequence[int] = (64, 64),
        embedding_dim: int = 8,
        *,
        c: float = 1.0,
        input_scale: float | None = None,
        learn_input_scale: bool = True,
        activation_class: Callable[[], nn.Module] = LEAKY_RELU,
        in_keys: Sequence[NestedKey] = ("trajectory", "trajectory_mask"),
        out_keys: Sequence[NestedKey] = ("embedding",),
    ):
        net = P2RTrajectoryNet(
            feature_dim,
            window,
            hidden,
            embedding_dim,
            c=c,
            input_scale=input_scale,
            learn_input_scale=learn_input_scale,
            activation_class=activation_class,
        )
        super().__init__(net, in_keys, out_keys)

    @property
    def c(self) -> float:
        return self.module.c

    @property
    def window(self) -> int:
        return self.module.window
