"""Poincaré Policy Representations (P2R) for multi-agent RL, as TorchRL components."""
