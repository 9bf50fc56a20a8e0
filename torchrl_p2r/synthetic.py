"""A small random MDP played by random stochastic policies: labelled trajectories for encoder tests and demos.

Each trajectory step is one-hot(state) ⊕ one-hot(action), the layout of the encoders' "trajectory" key.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict


def random_mdp(
    num_states: int, num_actions: int, num_policies: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Transitions [S, A, S] and policies [P, S, A], each row a distribution (sharpened softmax of normals)."""
    transitions = torch.softmax(2 * torch.randn(num_states, num_actions, num_states, generator=generator), -1)
    policies = torch.softmax(2 * torch.randn(num_policies, num_states, num_actions, generator=generator), -1)
    return transitions, policies


def sample_trajectories(
    transitions: torch.Tensor, policies: torch.Tensor, per_policy: int, steps: int, generator: torch.Generator
) -> TensorDict:
    """``per_policy`` trajectories of ``steps`` steps for every policy, from uniform start states.

    Returns a TensorDict [P·K] with "trajectory" [P·K, T, S+A], "trajectory_mask" (all valid) and "policy_id".
    """
    num_states, num_actions = transitions.shape[:2]
    ids = torch.arange(len(policies)).repeat_interleave(per_policy)
    s = torch.randint(num_states, (len(ids),), generator=generator)
    rows = []
    for _ in range(steps):
        a = torch.multinomial(policies[ids, s], 1, generator=generator).squeeze(-1)
        rows.append(torch.cat([torch.eye(num_states)[s], torch.eye(num_actions)[a]], -1))
        s = torch.multinomial(transitions[s, a], 1, generator=generator).squeeze(-1)
    x = torch.stack(rows, 1)
    mask = torch.ones(x.shape[:2], dtype=torch.bool)
    return TensorDict({"trajectory": x, "trajectory_mask": mask, "policy_id": ids}, batch_size=[len(ids)])
