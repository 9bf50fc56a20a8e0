"""P2R (the paper): a hyperbolic encoder of each policy's own trajectories, its CON/DIS/ENS loss stepped by
Riemannian Adam on the table route; a policy reads its partner's embedding as ``logmap0`` of the
gyromidpoint of that partner's latest trajectory embeddings (tangent coordinates at the origin)."""
from __future__ import annotations

from functools import partial

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from torchrl_p2r import geometry
from torchrl_p2r.config import ConfigError, choice
from torchrl_p2r.encoders.p2r import P2REncoder
from torchrl_p2r.methods.base import MethodContext
from torchrl_p2r.methods.periodic import PeriodicMethod
from torchrl_p2r.metrics import crpb
from torchrl_p2r.objectives.p2r import MODES, P2RLoss
from torchrl_p2r.optim import riemannian_optimizer

# eq. 10's φ (the paper leaves it open); a run saved without the key was trained with ReLU
ACTIVATIONS = {"relu": nn.ReLU, "leaky_relu": nn.LeakyReLU, "elu": nn.ELU, "tanh": nn.Tanh}


def activation_class(cfg):
    name = choice(cfg, "p2r.activation", tuple(ACTIVATIONS), default="relu")
    if name != "leaky_relu":
        return ACTIVATIONS[name]
    slope = cfg.p2r.get("negative_slope")
    if isinstance(slope, bool) or not isinstance(slope, (int, float)) or not 0 < slope < 1:
        raise ConfigError(f"p2r.negative_slope={slope!r} must be a number in (0, 1) with p2r.activation=leaky_relu")
    return partial(nn.LeakyReLU, float(slope))


class P2RMethod(PeriodicMethod):
    space = "poincare"

    def __init__(self, context: MethodContext):
        options = context.cfg.p2r
        choice(context.cfg, "p2r.mode", MODES)
        super().__init__(context, options)
        self.embedding_dim = options.embedding_dim
        self.c = float(options.curvature)
        self.encoder = P2REncoder(self.feature_dim, options.window, tuple(options.hidden), options.embedding_dim,
                                  c=self.c, activation_class=activation_class(context.cfg))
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
