"""Representation losses (TorchRL LossModules)."""

from torchrl_p2r.objectives.p2r import P2RLoss

__all__ = ["P2RLoss"]
