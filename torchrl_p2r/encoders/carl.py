"""CARLEncoder: a trajectory -> a Euclidean vector through an LSTM, the encoders f_w and f_u of CARL
(the P2R paper's appendix B.4).

Public API:

    encoder = CARLEncoder(feature_dim=F, hidden_size=128, embedding_dim=20, head_hidden=(128,),
                          activation_class=nn.ReLU,
                          in_keys=("trajectory", "trajectory_mask"), out_keys=("embedding",))
    td = encoder(TensorDict({"trajectory": x, "trajectory_mask": m}, batch_size=B))
    td["embedding"]            # [*B, d]; CARL compares embeddings by cosine, so only the direction matters
    encoder.embed(x, m)        # the same on plain tensors
    encoder.feature_dim, encoder.embedding_dim, encoder.hidden_size

CARL has two of these: f_w over the controlled agent's own trajectory (the only one used at
execution) and f_u over the modelled agent's trajectory (training only); :class:`CARLLoss` ties them.

How a trajectory ``x`` [*B, T, F] with mask ``m`` [*B, T] (True = valid step) is encoded: the valid
steps, in their order, are run through a one-layer LSTM from a zero state, masked steps being
skipped (not fed as zeros), so a trajectory's embedding is that of its valid sub-sequence; the
hidden state after the last valid step goes through the head (ReLU-Linear blocks of
``head_hidden``, then a Linear to d). Every trajectory needs at least one valid step.

Why an LSTM (not a GRU): B.4 says CARL's implementation follows Papoudakis et al. (2021), whose
LIAM encoder is an LSTM; the defaults are that encoder's (the authors' code, uoe-agents/LIAM
``models.py`` ``Encoder``: LSTM, then ReLU(Linear(hidden, hidden)), then Linear to z), with the
sizes this project uses for LIAM (DESIGN.md: hidden 128, z of 20), so CARL and LIAM compare at
equal capacity.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from torchrl_p2r.encoders.amf import check_finite_output, check_trajectory, mlp
from torchrl_p2r.encoders.trajectory import TrajectoryEncoder


class CARLTrajectoryNet(nn.Module):
    """The tensor-level CARL encoder: ``(trajectory [*B,T,F], mask [*B,T]) -> [*B,d]``."""

    def __init__(self, feature_dim: int, hidden_size: int = 128, embedding_dim: int = 20,
                 head_hidden: Sequence[int] = (128,), activation_class: type[nn.Module] = nn.ReLU):
        super().__init__()
        for name, value in (("feature_dim", feature_dim), ("hidden_size", hidden_size), ("embedding_dim", embedding_dim)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"CARLEncoder {name} must be a positive int, got {value!r}")
        self.feature_dim, self.hidden_size, self.embedding_dim = feature_dim, hidden_size, embedding_dim
        self.lstm = nn.LSTM(feature_dim, hidden_size, batch_first=True)
        self.head = mlp(hidden_size, head_hidden, embedding_dim, activation_class, "CARLEncoder head")

    def forward(self, trajectory: torch.Tensor, trajectory_mask: torch.Tensor, masked_steps_zero: bool = False
                ) -> torch.Tensor:
        # masked_steps_zero changes nothing here: the LSTM reads the valid steps alone
        check_trajectory(trajectory, trajectory_mask, self.feature_dim, "CARLEncoder")
        *batch, T, F_ = trajectory.shape
        x = trajectory.reshape(-1, T, F_)
        mask = trajectory_mask.reshape(-1, T)
        # valid steps moved to the front in their order (a stable sort), so that a packed sequence of
        # length |valid| skips the masked ones wherever they are
        order = torch.sort((~mask).to(torch.uint8), dim=-1, stable=True).indices
        x = x.gather(1, order.unsqueeze(-1).expand(-1, -1, F_))
        lengths = mask.sum(-1)
        packed = pack_padded_sequence(x, lengths.cpu(), batch_first=True, enforce_sorted=False)
        _, (h_n, _) = self.lstm(packed)  # h_n [1, N, H]: the state after each sequence's last valid step
        embedding = self.head(h_n[-1]).reshape(*batch, self.embedding_dim)
        check_finite_output(embedding, trajectory, trajectory_mask, "CARLEncoder")
        return embedding


class CARLEncoder(TrajectoryEncoder):
    """TensorDict face of :class:`CARLTrajectoryNet`: reads a trajectory and its mask, writes the embedding.

    Args:
        feature_dim: F, features per step (the encoded agent's observation ⊕ one-hot action).
        hidden_size: LSTM width. Default 128: LIAM's (see the module docstring).
        embedding_dim: d. Default 20: LIAM's z.
        head_hidden: hidden widths of the head after the LSTM. Default (128,): LIAM's ReLU Linear(128);
            () makes the head one Linear.
        activation_class: the head's non-linearity.
        in_keys: (trajectory key, mask key). out_keys: (embedding key,).
    """

    def __init__(
        self,
        feature_dim: int,
        hidden_size: int = 128,  # LIAM's LSTM width (Papoudakis et al. 2021; DESIGN.md)
        embedding_dim: int = 20,  # LIAM's z width (DESIGN.md)
        head_hidden: Sequence[int] = (128,),  # LIAM's ReLU Linear(hidden, hidden) before z (uoe-agents/LIAM models.py)
        *,
        activation_class: type[nn.Module] = nn.ReLU,
        in_keys: Sequence[NestedKey] = ("trajectory", "trajectory_mask"),
        out_keys: Sequence[NestedKey] = ("embedding",),
    ):
        net = CARLTrajectoryNet(feature_dim, hidden_size, embedding_dim, head_hidden, activation_class)
        super().__init__(net, in_keys, out_keys)

    @property
    def hidden_size(self) -> int:
        return self.module.hidden_size
