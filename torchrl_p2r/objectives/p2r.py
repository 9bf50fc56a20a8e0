"""P2RLoss: the consistency (eq. 11), discriminative (eq. 12) and ensemble (eq. 13) objectives.

Public API (stable):

    loss = P2RLoss(encoder=None, *, mode="ens", beta=1.0, epsilon=1.0, mu=0.1, c=None)
    loss.set_keys(embedding="embedding", policy_id="policy_id")
    out = loss(td)             # TensorDict, batch_size []
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()

Two ways in:
- ``P2RLoss(encoder=None)``: ``td`` holds precomputed embeddings ``[*N, d]`` (points of the ball)
  under ``tensor_keys.embedding`` and integer labels ``[*N]`` under ``tensor_keys.policy_id``.
- ``P2RLoss(encoder)``: ``td`` holds trajectories (the encoder's in_keys, e.g. ``[N, T, F]`` and
  ``[N, T]``) and ``policy_id`` ``[N]``; the encoder is run on them and its output key is read.
  This is the representation step of Algorithm 1 (lines 22-31). The encoder is a plain submodule,
  so ``loss.parameters()`` are the encoder's own parameters, ManifoldParameters included.

Definitions, for A policies present in the batch with K_α embeddings f_α^k each:
- ``L_con = 1/A Σ_α [ mean_{k≠k'} log(1 + d(f_α^k, f_α^k')/ε) + μ mean_k log(1/(1 - √c‖f_α^k‖)) ]``
  (eq. 11; the regulariser does not depend on k', so its mean over pairs is its mean over k;
  √c makes it the distance to the boundary of B_c, and is 1 at the paper's c = 1).
- ``L_dis = 1/A Σ_{α≠α'} mean_k log(1 + d(f_α^k, f_α'^k)/ε)`` (eq. 12, the sum over ordered pairs
  and the 1/A factor as printed). The k-th embedding of a policy is its k-th occurrence in the
  batch; for unequal counts k runs to min(K_α, K_α').
- The text says the discriminative distance is maximised, while eq. 13 prints ``L_con + β L_dis``.
  This loss minimises ``L_ens = L_con − β·L_dis``; a plus sign would pull different policies together.

Outputs (the sum of ``loss_*`` is the minimised objective):
- mode "con": ``loss_con = L_con``
- mode "dis": ``loss_dis = −L_dis``
- mode "ens": ``loss_con = L_con`` and ``loss_dis = −β·L_dis``
- always: ``distance_intra`` / ``distance_inter``, the mean geodesic distance over all pairs of
  embeddings of the same / of different policies (detached; NaN when the batch has no such pair).

The paper gives no values for ε, μ and β; the defaults (1, 0.1, 1) are this package's, chosen on
the synthetic-policy test (tests/test_p2r_learning.py).

Requirements: "con" and "ens" need at least 2 embeddings for every policy, "dis" and "ens" at
least 2 policies. Embeddings must lie strictly inside the ball. The loss is computed in float64
(the [N, N] distance matrix is small) and returned in the embeddings' dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule

from torchrl_p2r import geometry

MODES = ("con", "dis", "ens")


class P2RLoss(LossModule):
    """Representation loss of P2R on embeddings labelled by policy id. See the module docstring."""

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``loss.set_keys(...)``).

        Attributes:
            embedding: the embeddings [*N, d], read when the loss has no encoder.
            policy_id: integer policy labels [*N].
        """

        embedding: NestedKey = "embedding"
        policy_id: NestedKey = "policy_id"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        encoder: TensorDictModuleBase | None = None,
        *,
        mode: str = "ens",
        beta: float = 1.0,
        epsilon: float = 1.0,
        mu: float = 0.1,
        c: float | None = None,
    ):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"P2RLoss mode must be one of {MODES}, got {mode!r}")
        for name, value, low_ok in (("beta", beta, True), ("epsilon", epsilon, False), ("mu", mu, True)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and (value > 0 or (low_ok and value == 0))):
                allowed = ">= 0" if low_ok else "> 0"
                raise ValueError(f"P2RLoss {name} must be a finite number {allowed}, got {value!r}")
        encoder_c = getattr(encoder, "c", None)
        if c is None:
            c = 1.0 if encoder_c is None else encoder_c
        self.c = geometry.check_curvature(c)
        if encoder_c is not None and not math.isclose(float(encoder_c), self.c):
            raise ValueError(f"P2RLoss c={self.c} differs from the encoder's curvature c={encoder_c}")
        if encoder is not None and len(encoder.out_keys) != 1:
            raise ValueError(f"P2RLoss needs an encoder with one out_key (the embedding), got {encoder.out_keys}")
        self.encoder = encoder
        self.mode, self.beta, self.epsilon, self.mu = mode, float(beta), float(epsilon), float(mu)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        source = list(self.encoder.in_keys) if self.encoder is not None else [self.tensor_keys.embedding]
        return [*source, self.tensor_keys.policy_id]

    @property
    def out_keys(self) -> list[str]:
        losses = {"con": ["loss_con"], "dis": ["loss_dis"], "ens": ["loss_con", "loss_dis"]}[self.mode]
        return [*losses, "distance_intra", "distance_inter"]

    def _embeddings(self, tensordict: TensorDictBase) -> torch.Tensor:
        if self.encoder is None:
            return _read(tensordict, self.tensor_keys.embedding, "embedding")
        out = self.encoder(tensordict.select(*self.encoder.in_keys).clone(False))
        return _read(out, self.encoder.out_keys[0], "embedding")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        z = self._embeddings(tensordict)
        policy_id = _read(tensordict, self.tensor_keys.policy_id, "policy_id")
        z, labels, num_policies = self._check(z, policy_id)
        terms = p2r_terms(z.double(), labels, num_policies, c=self.c, epsilon=self.epsilon, mu=self.mu, mode=self.mode)
        out = {}
        if self.mode in ("con", "ens"):
            out["loss_con"] = terms["con"]
        if self.mode == "dis":
            out["loss_dis"] = -terms["dis"]
        elif self.mode == "ens":
            out["loss_dis"] = -self.beta * terms["dis"]
        out["distance_intra"] = terms["intra"].detach()
        out["distance_inter"] = terms["inter"].detach()
        return TensorDict({k: v.to(z.dtype) for k, v in out.items()}, batch_size=[])

    def _check(self, z: torch.Tensor, policy_id: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        if not isinstance(z, torch.Tensor) or z.dim() < 2 or not z.is_floating_point():
            desc = f"shape {tuple(z.shape)}, dtype {z.dtype}" if isinstance(z, torch.Tensor) else type(z).__name__
            raise ValueError(f"P2RLoss embeddings must be a floating-point tensor [*N, d], got {desc}")
        if not isinstance(policy_id, torch.Tensor) or policy_id.shape != z.shape[:-1]:
            shape = tuple(policy_id.shape) if isinstance(policy_id, torch.Tensor) else type(policy_id).__name__
            raise ValueError(f"P2RLoss policy_id must have shape {tuple(z.shape[:-1])} (the embeddings' [*N]), got {shape}")
        if policy_id.is_floating_point() or policy_id.is_complex() or policy_id.dtype == torch.bool:
            raise TypeError(f"P2RLoss policy_id must be an integer tensor, got dtype {policy_id.dtype}")
        z, policy_id = z.reshape(-1, z.shape[-1]), policy_id.reshape(-1)
        if not torch.isfinite(z).all():
            raise ValueError("P2RLoss embeddings contain NaN or infinite values")
        radius = z.detach().double().norm(dim=-1) * math.sqrt(self.c)
        if (radius >= 1).any():
            i = int(radius.argmax())
            raise ValueError(
                f"P2RLoss embeddings must lie inside the Poincaré ball (√c‖z‖ < 1 with c={self.c}); "
                f"embedding {i} has √c‖z‖={float(radius[i]):.9g}"
            )
        ids, labels, counts = torch.unique(policy_id, return_inverse=True, return_counts=True)
        if self.mode in ("con", "ens") and (counts < 2).any():
            lonely = ids[counts < 2].tolist()
            raise ValueError(f"P2RLoss mode={self.mode!r} needs >= 2 embeddings per policy; policies {lonely} have 1")
        if self.mode in ("dis", "ens") and len(ids) < 2:
            raise ValueError(f"P2RLoss mode={self.mode!r} needs >= 2 distinct policies, got ids {ids.tolist()}")
        return z, labels, len(ids)


def _read(tensordict: TensorDictBase, key: NestedKey, role: str) -> torch.Tensor:
    if key not in tensordict.keys(include_nested=True):
        raise KeyError(
            f"P2RLoss reads the {role} from key {key!r}, which the input lacks "
            f"(it has {sorted(map(str, tensordict.keys(include_nested=True, leaves_only=True)))}); rename with set_keys"
        )
    return tensordict.get(key)


def p2r_terms(
    z: torch.Tensor, labels: torch.Tensor, num_policies: int, *, c: float, epsilon: float, mu: float, mode: str = "ens"
) -> dict[str, torch.Tensor]:
    """L_con, L_dis and the mean intra/inter distances for embeddings z [N, d] with dense labels [N] in [0, A)."""
    n = z.shape[0]
    d = geometry.pairwise_dist(z, c)  # [N, N]
    log_d = torch.log1p(d / epsilon)
    onehot = torch.nn.functional.one_hot(labels, num_policies).to(z.dtype)  # [N, A]
    same = labels.unsqueeze(0) == labels.unsqueeze(1)
    off_diag = ~torch.eye(n, dtype=torch.bool, device=z.device)
    intra_pairs, inter_pairs = same & off_diag, ~same
    terms = {
        "intra": d[intra_pairs].mean() if intra_pairs.any() else z.new_tensor(float("nan")),
        "inter": d[inter_pairs].mean() if inter_pairs.any() else z.new_tensor(float("nan")),
    }

    def per_policy_pair(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # sums and counts of log_d over the masked sample pairs, per (policy, policy): [A, A]
        m = mask.to(z.dtype)
        return onehot.T @ (log_d * m) @ onehot, onehot.T @ m @ onehot

    if mode in ("con", "ens"):
        sums, counts = per_policy_pair(intra_pairs)
        pair_term = sums.diagonal() / counts.diagonal()
        boundary = -torch.log1p(-math.sqrt(c) * z.norm(dim=-1))  # log 1/(1 - √c‖f‖)
        reg_term = (onehot.T @ boundary) / onehot.sum(0)
        terms["con"] = (pair_term + mu * reg_term).mean()
    if mode in ("dis", "ens"):
        # rank of each sample among its policy's samples: the k of f_α^k
        rank = (torch.cumsum(onehot, dim=0) * onehot).sum(-1)
        paired = (~same) & (rank.unsqueeze(0) == rank.unsqueeze(1))
        sums, counts = per_policy_pair(paired)
        off = ~torch.eye(num_policies, dtype=torch.bool, device=z.device)
        terms["dis"] = (sums[off] / counts[off]).sum() / num_policies
    return terms
