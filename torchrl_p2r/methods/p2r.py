"""P2R (the paper): a hyperbolic encoder of each policy's own trajectories, its CON/DIS/ENS loss stepped by
Riemannian Adam on the table route; a policy reads its partner's embedding as ``logmap0`` of the
gyromidpoint of that partner's latest trajectory embeddings (tangent coordinates at the origin)."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_p2r import geometry
from torchrl_p2r.config import ConfigError, choice
from torchrl_p2r.encoders.p2r import P2REncoder
from torchrl_p2r.methods.base import MethodContext
from torchrl_p2r.methods.periodic import PeriodicMethod
from torchrl_p2r.metrics import crpb
from torchrl_p2r.objectives.p2r import MODES, P2RLoss
from torchrl_p2r.optim import riemannian_optimizer


class P2RMethod(PeriodicMethod):
    space = "poincare"

    def __init__(self, context: MethodContext):
        options = context.cfg.p2r
        choice(context.cfg, "p2r.mode", MODES)
        super().__init__(context, options)
        self.embedding_dim = options.embedding_dim
        self.c = float(options.curvature)
        self.encoder = P2REncoder(self.feature_dim, options.window, tuple(options.hidden), options.embedding_dim,
                                  c=self.c)
        self.loss_module = P2RLoss(mode=options.mode, beta=options.beta, epsilon=options.epsilon, mu=options.mu,
                                   c=self.c)
        self.optimizer = riemannian_optimizer(list(self.encoder.parameters()), lr=options.lr)

    def embed(self, trajectories: TensorDictBase) -> torch.Tensor:
        """Trajectories as :mod:`torchrl_p2r.data` builds them (zero at masked steps: the encoder skips that copy)."""
        return self.encoder.embed(trajectories.get("trajectory"), trajectories.get("trajectory_mask"),
                                  masked_steps_zero=True)

    def loss(self, trajectories: TensorDictBase):
        z = self.embed(trajectories)
        num_policies, k = z.shape[:2]
        labels = torch.arange(num_policies)[:, None].expand(num_policies, k)
        out = self.loss_module(TensorDict({"embedding": z.flatten(0, 1), "policy_id": labels.flatten()},
                                          [num_policies * k]))
        loss = sum(v for key, v in out.items() if key.startswith("loss_"))
        parts = {key: out[key].detach() for key in out.keys() if key.startswith("loss_") or key.startswith("distance")}
        return loss, parts

    def table(self, z: torch.Tensor) -> torch.Tensor:
        """Each policy's embedding in tangent coordinates: ``logmap0`` of the gyromidpoint of its K points."""
        return geometry.logmap0(geometry.gyromidpoint(z.detach(), None, self.c), self.c)

    def cluster_ratio(self, z: torch.Tensor, labels: torch.Tensor) -> float:
        """CRPB (eq. 15), geodesic distances in the ball."""
        return crpb(z.flatten(0, -2).double(), labels.flatten(), c=self.c)
