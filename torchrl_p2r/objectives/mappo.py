"""MAPPO for a population, composed with a representation loss that has its own schedule and optimiser.

The RL side is torchrl's ``MAPPOLoss`` (clipped PPO, centralised critic, ``MultiAgentGAE``) over the
population's stacked actor and critic. The representation side is an encoder (``trajectory`` →
``embedding``) and a representation ``LossModule`` over embeddings labelled by ``policy_id`` (e.g.
``P2RLoss``). The two parameter sets are disjoint and get separate optimisers and learning rates
(paper, appendix A.2); the population only ever sees embeddings through the detached table in
``PartnerConditioning``, so no RL gradient reaches the encoder.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import ValueEstimators
from torchrl.objectives.multiagent import MAPPOLoss

from torchrl_p2r import geometry
from torchrl_p2r.population import LEARNER, PARTNER_EMBEDDING, POLICY_ID, Population


def total_loss(losses: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` entries (torchrl's trainer rule)."""
    return sum(v for k, v in losses.items() if k.startswith("loss_"))


class PopulationMAPPOLoss(nn.Module):
    """MAPPO over a :class:`Population` plus an optional representation loss on an encoder.

    Args:
        population: the stacked actor and critic.
        encoder: a TensorDictModule ``trajectory, trajectory_mask -> embedding`` (P2R: a point of the
            ball), or ``None`` for unconditioned MAPPO.
        representation_loss: a LossModule over ``embedding`` labelled by ``policy_id``; with ``encoder``.
        curvature: the ball's c, to read embeddings into tangent coordinates at the origin.
    """

    def __init__(
        self,
        population: Population,
        encoder: nn.Module | None = None,
        representation_loss: nn.Module | None = None,
        *,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.01,
        critic_coeff: float = 0.5,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        curvature: float = 1.0,
    ):
        super().__init__()
        if (encoder is None) != (representation_loss is None):
            raise ValueError("encoder and representation_loss go together: give both or neither")
        self.population = population
        self.rl = MAPPOLoss(
            population.actor,
            population.critic,
            clip_epsilon=clip_epsilon,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            normalize_advantage=False,  # done per policy over the whole batch in compute_advantage
        )
        self.rl.loss_mask_key = LEARNER  # slots played by a scripted opponent take no part in the loss
        self.rl.set_keys(
            reward=("agents", "reward"),
            action=("agents", "action"),
            sample_log_prob=("agents", "action_log_prob"),
            value=("agents", "state_value"),
        )
        # routing rows to policies is data-dependent, which torch.vmap cannot trace
        self.rl.make_value_estimator(ValueEstimators.MAGAE, gamma=gamma, lmbda=lmbda, deactivate_vmap=True)
        self.encoder = encoder
        self.representation = representation_loss
        self.curvature = curvature

    def rl_parameters(self) -> list[nn.Parameter]:
        return list(self.population.actor.parameters()) + list(self.population.critic.parameters())

    def representation_parameters(self) -> list[nn.Parameter]:
        if self.encoder is None:
            return []
        seen = {id(p) for p in self.encoder.parameters()}
        extra = [p for p in self.representation.parameters() if id(p) not in seen]
        return list(self.encoder.parameters()) + extra

    @torch.no_grad()
    def compute_advantage(self, batch: TensorDictBase) -> TensorDictBase:
        """GAE on a ``[E, T]`` batch; the critic of the next state uses the same policy and partner."""
        for key in (POLICY_ID, PARTNER_EMBEDDING):
            batch.set(("next", *key), batch.get(key))
        self.rl.value_estimator(
            batch, params=self.rl.critic_network_params, target_params=self.rl.target_critic_network_params
        )
        batch.set("advantage", self.normalize_per_policy(batch.get("advantage"), batch.get(POLICY_ID), batch.get(LEARNER)))
        return batch

    def normalize_per_policy(self, advantage: torch.Tensor, policy_id: torch.Tensor, learner: torch.Tensor) -> torch.Tensor:
        """Standardise ``advantage [..., 2, 1]`` over each policy's learner rows."""
        num_policies = self.population.num_policies
        group = torch.where(learner, policy_id, num_policies).flatten()  # non-learners into a spare group
        adv = advantage.squeeze(-1).flatten()
        count = torch.bincount(group, minlength=num_policies + 1).clamp_min(1).to(adv.dtype)
        mean = torch.zeros_like(count).index_add_(0, group, adv) / count
        var = torch.zeros_like(count).index_add_(0, group, (adv - mean[group]) ** 2) / count
        return ((adv - mean[group]) / (var[group].sqrt() + 1e-8)).reshape(advantage.shape)

    def rl_loss(self, minibatch: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase]:
        losses = self.rl(minibatch)
        return total_loss(losses), losses

    def embed(self, trajectories: TensorDictBase) -> torch.Tensor:
        """Embeddings of ``[A, K]`` trajectories, ``[A, K, d]``."""
        return self.encoder(trajectories.select("trajectory", "trajectory_mask").clone(False))["embedding"]

    def representation_loss(self, trajectories: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase, torch.Tensor]:
        """The representation loss on ``[A, K]`` trajectories; also returns their embeddings ``[A, K, d]``."""
        z = self.embed(trajectories)
        num_policies, k = z.shape[:2]
        labels = torch.arange(num_policies, device=z.device)[:, None].expand(num_policies, k)
        losses = self.representation(TensorDict({"embedding": z.flatten(0, 1), "policy_id": labels.flatten()}, [num_policies * k]))
        return total_loss(losses), losses, z

    def policy_embeddings(self, z: torch.Tensor) -> torch.Tensor:
        """Each policy's embedding in tangent coordinates: ``logmap0`` of the gyromidpoint of its K points."""
        midpoint = geometry.gyromidpoint(z.detach(), None, self.curvature)
        return geometry.logmap0(midpoint, self.curvature)
