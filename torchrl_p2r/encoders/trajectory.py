"""TrajectoryEncoder: the TensorDict face shared by the trajectory encoders (P2R, AMF, CARL).

A subclass builds its tensor-level net, ``(trajectory [*B, T, F], mask [*B, T]) -> [*B, d]`` with attributes
``feature_dim`` and ``embedding_dim``, and hands it here with its keys: ``in_keys = (trajectory key, mask key)``,
``out_keys = (embedding key,)``.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn


def zero_masked_steps(trajectory: torch.Tensor, mask: torch.Tensor, already_zero: bool = False) -> torch.Tensor:
    """``trajectory [*B, T, F]`` with the steps where ``mask [*B, T]`` is False set to zero (a copy). ``already_zero``:
    the caller's promise that they are (rows built by :func:`torchrl_p2r.data.trajectory_features` are), which
    spares the copy: ~30 ms per Pommerman P2R sample. Checking it would cost as much as the copy."""
    return trajectory if already_zero else trajectory.masked_fill(~mask.unsqueeze(-1), 0)


class TrajectoryEncoder(TensorDictModule):
    """Reads a trajectory and its mask, writes the embedding; ``embed`` does the same on plain tensors."""

    def __init__(self, net: nn.Module, in_keys: Sequence[NestedKey], out_keys: Sequence[NestedKey]):
        in_keys, out_keys = list(in_keys), list(out_keys)
        if len(in_keys) != 2 or len(out_keys) != 1:
            raise ValueError(
                f"{type(self).__name__} needs in_keys=[trajectory_key, mask_key] and out_keys=[embedding_key], "
                f"got in_keys={in_keys}, out_keys={out_keys}"
            )
        super().__init__(net, in_keys=in_keys, out_keys=out_keys)

    @property
    def embedding_dim(self) -> int:
        return self.module.embedding_dim

    @property
    def feature_dim(self) -> int:
        return self.module.feature_dim

    def embed(self, trajectory: torch.Tensor, trajectory_mask: torch.Tensor, *, masked_steps_zero: bool = False
              ) -> torch.Tensor:
        """The embedding [*B, d] of plain tensors (no TensorDict); ``masked_steps_zero``: see :func:`zero_masked_steps`."""
        return self.module(trajectory, trajectory_mask, masked_steps_zero=masked_steps_zero)
