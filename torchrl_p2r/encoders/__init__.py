"""Trajectory encoders: each is a TensorDictModule reading "trajectory"/"trajectory_mask" and writing "embedding"."""

from torchrl_p2r.encoders.p2r import P2REncoder, P2RTrajectoryNet

__all__ = ["P2REncoder", "P2RTrajectoryNet"]
