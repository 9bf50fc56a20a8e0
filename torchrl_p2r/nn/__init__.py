"""Hyperbolic layers on the Poincaré ball: MobiusLinear (eq. 8-9) and HyperbolicMLP (eq. 10)."""

from torchrl_p2r.nn.hyperbolic import HyperbolicMLP, MobiusLinear

__all__ = ["MobiusLinear", "HyperbolicMLP"]
