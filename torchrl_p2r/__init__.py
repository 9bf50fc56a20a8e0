"""Poincaré Policy Representations (P2R) for multi-agent RL, as TorchRL components."""

from torchrl_p2r.encoders import P2REncoder
from torchrl_p2r.metrics import cluster_ratio, crpb
from torchrl_p2r.objectives import P2RLoss
from torchrl_p2r.optim import riemannian_optimizer

__all__ = ["P2REncoder", "P2RLoss", "crpb", "cluster_ratio", "riemannian_optimizer"]
