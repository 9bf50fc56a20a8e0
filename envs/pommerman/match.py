"""Play a batch of games to the end: the win/loss/tie count used to measure scripted and learned agents."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from . import constants as C
from .env import PommermanEnv


@dataclass
class MatchResult:
    wins0: int  # games won by agent 0
    wins1: int  # games won by agent 1
    ties: int
    mean_length: float  # steps per game


def play_games(num_games: int, policy: Callable[[TensorDictBase], TensorDictBase], seed: int) -> MatchResult:
    """Run ``num_games`` games in one batch until every one has ended; ``policy`` writes both agents' actions."""
    env = PommermanEnv(num_envs=num_games, seed=seed)
    td = env.reset()
    finished = torch.zeros(num_games, dtype=torch.bool)
    reward = torch.zeros(num_games, 2)
    length = torch.zeros(num_games)
    for t in range(C.MAX_STEPS):
        td = env.step(policy(td))
        done = td["next", "done"][:, 0] & ~finished
        reward[done] = td["next", "agents", "reward"][done][..., 0]
        length[done] = t + 1
        finished |= done
        if finished.all():
            break
        td = td["next"]
    wins0, wins1 = int((reward[:, 0] > 0).sum()), int((reward[:, 1] > 0).sum())
    return MatchResult(wins0, wins1, num_games - wins0 - wins1, float(length.mean()))


class UniformRandomPolicy(torch.nn.Module):
    """Both agents' actions uniformly at random, from its own seeded generator."""

    def __init__(self, seed: int):
        super().__init__()
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        action = torch.randint(0, C.NUM_ACTIONS, (td.shape[0], C.NUM_AGENTS), generator=self.generator)
        return td.set(("agents", "action"), action)
