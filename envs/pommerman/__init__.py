"""Batched two-player 8x8 Pommerman (OneVsOne-v0) for TorchRL; rules in ../shared/spec/pommerman.md.

    env = PommermanEnv(num_envs=1024, device="cpu", seed=0)          # TorchRL EnvBase, batch [1024]
    policy = TensorDictSequential(my_actor, SimpleAgent(slot=1))      # learned agent 0 vs the scripted agent 1
"""
from .env import PommermanEnv
from .pettingzoo_env import PommermanParallelEnv
from .simple_agent import SimpleAgent

__all__ = ["PommermanEnv", "PommermanParallelEnv", "SimpleAgent"]
