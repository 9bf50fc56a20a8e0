"""Poincaré Policy Representations (P2R) for multi-agent RL, as TorchRL components."""

import os

# MKL's conditional numerical reproducibility: without it, MKL's AVX2 kernels (an AMD EPYC here) give a row of a
# product different last bits depending on the other rows and on alignment, so PPO's minibatches recompute the
# collected log-probs only to ~2e-7 instead of exactly. MKL reads this once, at its first product (importing
# tensordict or torchrl makes one): it takes effect when this package is imported first, as the recipe and the
# benchmarks do, or when set before Python starts. A value the user chose is kept. It cost nothing measurable
# (benchmarks/pipeline_profile.py, none and LIAM, with and without, alternating).
os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")

from torchrl_p2r.encoders import P2REncoder  # noqa: E402
from torchrl_p2r.metrics import cluster_ratio, crpb  # noqa: E402
from torchrl_p2r.objectives import P2RLoss  # noqa: E402
from torchrl_p2r.optim import riemannian_optimizer  # noqa: E402

__all__ = ["P2REncoder", "P2RLoss", "crpb", "cluster_ratio", "riemannian_optimizer"]
