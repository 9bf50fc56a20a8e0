"""Batched two-player 8x8 Pommerman (OneVsOne-v0) for TorchRL; rules in ../shared/spec/pommerman.md."""
from .env import PommermanEnv

__all__ = ["PommermanEnv"]
