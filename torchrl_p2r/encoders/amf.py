"""AMFEncoder: a trajectory -> a Euclidean point, the representation function of AMF (Grover et al., 2018).

Public API:

    encoder = AMFEncoder(feature_dim=F, hidden=(64, 64), embedding_dim=8, activation_class=nn.ReLU,
                         in_keys=("trajectory", "trajectory_mask"), out_keys=("embedding",))
    td = encoder(TensorDict({"trajectory": x, "trajectory_mask": m}, batch_size=B))
    td["embedding"]            # [*B, d], Euclidean
    encoder.embed(x, m)        # the same on plain tensors
    encoder.feature_dim, encoder.embedding_dim

A trajectory ``x`` [*B, T, F] (F = the modelled agent's observation ⊕ one-hot action) with mask
``m`` [*B, T] (True = valid step) is encoded as ``f(x) = 1/|V| Σ_{t∈V} φ(x_t)``, V its valid steps
and φ a per-step MLP (Linear-activation blocks, then a last Linear to d): Grover et al.'s (2018)
representation function f_φ, an episode's interactions embedded and pooled, in the per-step
form that DESIGN.md fixes for this baseline. The mean (not a sum) keeps the scale independent of
the number of valid steps, so segments cut short by an episode's end share one space with full
ones. Every trajectory needs at least one valid step.

The sizes are this package's: Grover et al. publish no code, and the defaults match
P2REncoder's (hidden (64, 64), d = 8) so that the methods compare at equal network size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torch import nn

from torchrl_p2r.encoders.trajectory import TrajectoryEncoder, zero_masked_steps


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation_class: type[nn.Module], name: str) -> nn.Sequential:
    """``Linear-activation`` per hidden width, then a last Linear; widths checked with ``name`` in errors."""
    hidden = list(hidden)
    for value in (in_dim, out_dim, *hidden):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} layer widths must be positive ints, got in={in_dim!r}, hidden={hidden!r}, out={out_dim!r}")
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers += [nn.Linear(width, h), activation_class()]
        width = h
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


def check_trajectory(trajectory: torch.Tensor, mask: torch.Tensor, feature_dim: int, name: str) -> None:
    """Shape, dtype and non-empty checks shared by the trajectory encoders (errors name ``name``)."""
    if not isinstance(trajectory, torch.Tensor) or trajectory.dim() < 2:
        shape = tuple(trajectory.shape) if isinstance(trajectory, torch.Tensor) else type(trajectory).__name__
        raise ValueError(f"{name} trajectory must have shape [*B, T, F] (rank >= 2), got {shape}")
    if trajectory.shape[-1] != feature_dim:
        raise ValueError(
            f"{name} trajectory has {trajectory.shape[-1]} features (shape {tuple(trajectory.shape)}); "
            f"this encoder was built for feature_dim={feature_dim}"
        )
    if not trajectory.is_floating_point():
        raise TypeError(f"{name} trajectory must be a floating-point tensor, got dtype {trajectory.dtype}")
    if not isinstance(mask, torch.Tensor) or mask.shape != trajectory.shape[:-1]:
        shape = tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
        raise ValueError(f"{name} trajectory_mask must have shape {tuple(trajectory.shape[:-1])} (the trajectory's [*B, T]), got {shape}")
    if mask.dtype != torch.bool:
        raise TypeError(f"{name} trajectory_mask must be a bool tensor (True = valid step), got dtype {mask.dtype}")
    if trajectory.shape[-2] == 0:
        raise ValueError(f"{name} trajectory has no steps (shape {tuple(trajectory.shape)})")
    has_step = mask.any(dim=-1)
    if not has_step.all():
        first = [int(i) for i in (~has_step).nonzero()[0]]
        raise ValueError(
            f"{name}: every trajectory needs at least one valid step; trajectory at batch index {first} "
            f"is fully masked ({int((~has_step).sum())} such trajectories)"
        )


def check_finite_output(embedding: torch.Tensor, trajectory: torch.Tensor, mask: torch.Tensor, name: str) -> None:
    # a NaN or inf in a valid step always reaches the output; checking the (small) output is cheaper
    if not math.isfinite(embedding.sum().item()):
        bad = ~torch.isfinite(trajectory).all(-1) & mask
        where = [int(i) for i in bad.nonzero()[0][:-1]] if bad.any() else "none found (a numerical failure)"
        raise ValueError(f"{name} trajectory has NaN or infinite values in valid (unmasked) steps, at batch index {where}")


class AMFTrajectoryNet(nn.Module):
    """The tensor-level AMF encoder: ``(trajectory [*B,T,F], mask [*B,T]) -> [*B,d]``, a masked mean of φ(x_t)."""

    def __init__(self, feature_dim: int, hidden: Sequence[int] = (64, 64), embedding_dim: int = 8,
                 activation_class: type[nn.Module] = nn.ReLU):
        super().__init__()
        for name, value in (("feature_dim", feature_dim), ("embedding_dim", embedding_dim)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"AMFEncoder {name} must be a positive int, got {value!r}")
        self.feature_dim, self.embedding_dim = feature_dim, embedding_dim
        self.step_net = mlp(feature_dim, hidden, embedding_dim, activation_class, "AMFEncoder")

    def forward(self, trajectory: torch.Tensor, trajectory_mask: torch.Tensor, masked_steps_zero: bool = False
                ) -> torch.Tensor:
        check_trajectory(trajectory, trajectory_mask, self.feature_dim, "AMFEncoder")
        # masked steps are zeroed first so that a NaN there cannot leak through 0 * NaN
        x = zero_masked_steps(trajectory, trajectory_mask, masked_steps_zero)
        w = trajectory_mask.to(x.dtype).unsqueeze(-1)  # [*B, T, 1]
        embedding = (self.step_net(x) * w).sum(-2) / w.sum(-2)
        check_finite_output(embedding, trajectory, trajectory_mask, "AMFEncoder")
        return embedding


class AMFEncoder(TrajectoryEncoder):
    """TensorDict face of :class:`AMFTrajectoryNet`: reads a trajectory and its mask, writes the embedding.

    Args:
        feature_dim: F, features per step (the modelled agent's observation ⊕ one-hot action).
        hidden: widths of φ's hidden layers. Default (64, 64): this package's (see the module docstring).
        embedding_dim: d. Default 8: this package's, as P2REncoder.
        activation_class: φ's non-linearity.
        in_keys: (trajectory key, mask key). out_keys: (embedding key,).
    """

    def __init__(
        self,
        feature_dim: int,
        hidden: Sequence[int] = (64, 64),  # this package's (Grover et al. publish no code): P2REncoder's default
        embedding_dim: int = 8,  # this package's: P2REncoder's default d
        *,
        activation_class: type[nn.Module] = nn.ReLU,
        in_keys: Sequence[NestedKey] = ("trajectory", "trajectory_mask"),
        out_keys: Sequence[NestedKey] = ("embedding",),
    ):
        super().__init__(AMFTrajectoryNet(feature_dim, hidden, embedding_dim, activation_class), in_keys, out_keys)
