"""MAPPO for a population: clipped PPO with a centralised critic over the population's stacked actor and critic,
advantages by GAE and standardised per policy.

Two faces of one objective:

- :meth:`PopulationMAPPOLoss.rl_loss` is torchrl's ``MAPPOLoss`` on a TensorDict minibatch (the reference; what
  tests and other callers use).
- The training loop's path: :meth:`~PopulationMAPPOLoss.ppo_data` turns a collected batch into policy-major
  tensors once (each policy's learner rows ``[A, R, ...]``, its network inputs already built, advantages by one
  critic pass over ``T + 1`` states, :mod:`torchrl_p2r.gae`), and :meth:`~PopulationMAPPOLoss.ppo_loss` is the
  same clipped objective on a minibatch of them: every layer one batched matmul for all policies, no routing,
  no TensorDict work per step. ``tests/test_population.py`` checks it against ``MAPPOLoss``.

A representation method's parameters never enter here: the population reads embeddings recorded in the
batch (detached), and each method steps its own loss with its own optimiser (paper, appendix A.2).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives.multiagent import MAPPOLoss

from torchrl_p2r.gae import bootstrap_steps, gae, next_values, normalize_rows, policy_major_rows
from torchrl_p2r.population import LEARNER, PARTNER_EMBEDDING, POLICY_ID, Population

OBSERVATION = ("agents", "observation")
NextEmbedding = Callable[[TensorDictBase], torch.Tensor]


def total_loss(losses: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` entries (torchrl's trainer rule)."""
    return sum(v for k, v in losses.items() if k.startswith("loss_"))


@dataclass
class PPOData:
    """One batch's learner rows, policy-major: row ``p`` of every tensor is policy ``p``'s ``R`` rows."""

    rows: torch.Tensor  # [A, R] indices into the batch's flattened [E * T * slots] rows
    actor_input: torch.Tensor  # [A, R, Fa] float32: the actor's input (scaled features ⊕ partner embedding)
    critic_input: torch.Tensor  # [A, R, Fc]: the critic's (the same tensor for an own-observation critic)
    action: torch.Tensor  # [A, R] int64
    log_prob: torch.Tensor  # [A, R] at collection
    value: torch.Tensor  # [A, R] the critic's estimate before the update
    advantage: torch.Tensor  # [A, R] standardised per policy
    value_target: torch.Tensor  # [A, R]

    @property
    def rows_per_policy(self) -> int:
        return self.rows.shape[1]


def _rows_taker(index: torch.Tensor | None):
    """Selects the rows ``index`` of every policy (dim 1 of ``[A, R, ...]``); all rows when ``index`` is None."""
    return (lambda x: x) if index is None else (lambda x: x.index_select(1, index))


class PopulationMAPPOLoss(nn.Module):
    """MAPPO over a :class:`Population`.

    Args:
        population: the stacked actor and critic.
    """

    def __init__(
        self,
        population: Population,
        *,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.01,
        critic_coeff: float = 0.5,
        gamma: float = 0.99,
        lmbda: float = 0.95,
    ):
        super().__init__()
        self.population = population
        self.clip_epsilon, self.entropy_coeff, self.critic_coeff = clip_epsilon, entropy_coeff, critic_coeff
        self.gamma, self.lmbda = gamma, lmbda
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

    def rl_parameters(self) -> list[nn.Parameter]:
        return list(self.population.actor.parameters()) + list(self.population.critic.parameters())

    @property
    def actor_net(self):
        return self.population.actor.module[0].module

    @property
    def critic_net(self):
        return self.population.critic.module

    # ----- advantages ------------------------------------------------------------------------------
    @torch.no_grad()
    def ppo_data(self, batch: TensorDictBase, next_embedding: NextEmbedding | torch.Tensor | None = None,
                 shifted: bool = True) -> PPOData:
        """A collected ``[E, T]`` batch (slots ``[E, T, S]``) as policy-major learner rows with advantages.

        ``shifted``: the batch is one rollout per env (a collector's), so the next state of a step that does not
        end an episode is the following step's state and the critic runs once per state (:mod:`torchrl_p2r.gae`);
        ``False`` evaluates it on every recorded next state. ``next_embedding`` gives the embedding the agent
        holds at a next state that is not in the batch: a method's ``next_embedding`` (called on the sub-batch of
        those steps), a tensor ``[E, T, S, d]``, or ``None`` (the recorded one: a table that does not change
        within a batch).
        """
        actor, critic = self.actor_net, self.critic_net
        policy_id, learner = batch.get(POLICY_ID), batch.get(LEARNER)
        num_envs, steps, slots = policy_id.shape
        if critic.joint and slots != 2:
            raise ValueError(f"a joint critic reads both slots of a step; this batch has {slots}")
        rows = policy_major_rows(policy_id, learner, self.population.num_policies)
        flat = rows.flatten()
        num_policies, per_policy = rows.shape

        # the learner rows' inputs, built once for every epoch: gathered first, then scaled and joined
        obs, emb = batch.get(OBSERVATION), batch.get(PARTNER_EMBEDDING)
        obs = obs.reshape(num_envs * steps * slots, *obs.shape[3:])
        emb = emb.reshape(num_envs * steps * slots, emb.shape[-1])
        own, own_emb = obs.index_select(0, flat), emb.index_select(0, flat)  # row copies: ~4x faster than obs[flat]
        actor_input = actor.inputs(own, own_emb, 1).view(num_policies, per_policy, -1)
        if critic.input_is_actor_input(actor):
            critic_input = actor_input
        else:
            partner = obs.index_select(0, flat + 1 - 2 * (flat % 2)) if critic.joint else None  # (e, t, s) -> (e, t, 1 - s)
            critic_input = critic.row_inputs(own, partner, own_emb).view(num_policies, per_policy, -1)
        del own, own_emb
        # stored in the first layer's matmul dtype: bfloat16 halves what every minibatch gathers
        shared = critic_input is actor_input and critic.net.matmul_dtype == actor.net.matmul_dtype
        actor_input = actor_input.to(actor.net.matmul_dtype)
        critic_input = actor_input if shared else critic_input.to(critic.net.matmul_dtype)
        value_rows = critic.net._layers(critic_input).squeeze(-1)  # [A, R]
        value = torch.zeros(num_envs * steps * slots, dtype=value_rows.dtype, device=value_rows.device)
        value[flat] = value_rows.flatten()
        value = value.view(num_envs, steps, slots)

        done = batch.get(("next", "done")).reshape(num_envs, steps)
        terminated = batch.get(("next", "terminated")).reshape(num_envs, steps)
        boot = bootstrap_steps(done, terminated) if shifted else torch.ones_like(done)
        sub = batch[boot]  # [n]: the steps whose next state is not in the batch
        if next_embedding is None:
            sub_emb = sub.get(PARTNER_EMBEDDING)
        elif callable(next_embedding):
            sub_emb = next_embedding(sub)
        else:
            sub_emb = next_embedding[boot]
        boot_value = critic(sub.get(("next", *OBSERVATION)), sub_emb, sub.get(POLICY_ID)).squeeze(-1)  # [n, S]
        next_value = next_values(value, boot_value, boot) if shifted else boot_value.view_as(value)

        reward = batch.get(("next", "agents", "reward")).reshape(num_envs, steps, slots)
        advantage, target = gae(value, next_value, reward, done, terminated, self.gamma, self.lmbda)
        pick_rows = lambda x: x.reshape(-1)[flat].view(num_policies, per_policy)  # noqa: E731
        return PPOData(
            rows=rows,
            actor_input=actor_input,
            critic_input=critic_input,
            action=pick_rows(batch.get(("agents", "action"))),
            log_prob=pick_rows(batch.get(("agents", "action_log_prob"))),
            value=value_rows,
            advantage=normalize_rows(pick_rows(advantage)),
            value_target=pick_rows(target),
        )

    @torch.no_grad()
    def compute_advantage(self, batch: TensorDictBase, next_embedding: NextEmbedding | torch.Tensor | None = None,
                          shifted: bool = False) -> TensorDictBase:
        """GAE on a ``[E, T]`` batch, written into it: ``advantage`` (standardised over each policy's learner rows;
        0 on other rows), ``value_target`` and ``("agents", "state_value")``, each ``[E, T, S, 1]``. The next
        states' critic uses the same policy and ``next_embedding`` (see :meth:`ppo_data`)."""
        data = self.ppo_data(batch, next_embedding, shifted=shifted)
        shape = batch.get(POLICY_ID).shape
        flat = data.rows.flatten()
        for key, rows in (("advantage", data.advantage), ("value_target", data.value_target),
                          (("agents", "state_value"), data.value)):
            out = torch.zeros(shape.numel(), dtype=rows.dtype, device=rows.device)
            out[flat] = rows.flatten()
            batch.set(key, out.view(*shape, 1))
        return batch

    # ----- the objective ---------------------------------------------------------------------------
    def rl_loss(self, minibatch: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase]:
        """torchrl's ``MAPPOLoss`` on a TensorDict minibatch (with ``advantage`` and ``value_target``)."""
        losses = self.rl(minibatch)
        return total_loss(losses), losses

    def action_log_probs(self, data: PPOData, index: torch.Tensor | None = None) -> torch.Tensor:
        """log π(a | o, e) [A, m] of the taken actions on the rows ``index`` of every policy, as :meth:`ppo_loss`
        computes them (at the first epoch they equal the collected ``data.log_prob`` exactly)."""
        take = _rows_taker(index)
        return self._log_probs(take(data.actor_input), take(data.action))[1]

    def _log_probs(self, actor_input: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.actor_net.net._layers(actor_input)  # [A, m, K]
        log_pmf = logits - logits.logsumexp(-1, keepdim=True)
        return log_pmf, log_pmf.gather(-1, action.unsqueeze(-1)).squeeze(-1)

    def ppo_loss(self, data: PPOData, index: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
        """The clipped objective on the rows ``index [m]`` of every policy (all rows if ``None``): the same terms
        as ``MAPPOLoss`` (ratio clipped in log space, smooth-L1 critic loss, Categorical entropy), each a mean
        over the minibatch's rows. Returns the total and the detached terms."""
        take = _rows_taker(index)
        actor_input = take(data.actor_input)
        critic_input = actor_input if data.critic_input is data.actor_input else take(data.critic_input)
        log_pmf, log_prob = self._log_probs(actor_input, take(data.action))
        entropy = -(log_pmf * log_pmf.exp()).sum(-1)  # log_pmf is normalised: its exp is Categorical.probs
        log_weight = log_prob - take(data.log_prob)
        advantage = take(data.advantage)
        clipped = log_weight.clamp(math.log1p(-self.clip_epsilon), math.log1p(self.clip_epsilon))
        gain = torch.minimum(log_weight.exp() * advantage, clipped.exp() * advantage)
        value = self.critic_net.net._layers(critic_input).squeeze(-1)
        loss_objective = -gain.mean()
        loss_critic = self.critic_coeff * F.smooth_l1_loss(value, take(data.value_target))
        loss_entropy = -self.entropy_coeff * entropy.mean()
        with torch.no_grad():
            parts = {
                "loss_objective": loss_objective.detach(),
                "loss_critic": loss_critic.detach(),
                "loss_entropy": loss_entropy.detach(),
                "entropy": entropy.mean(),
                "kl_approx": (-log_weight).mean(),
                "clip_fraction": (clipped != log_weight).float().mean(),
            }
        return loss_objective + loss_entropy + loss_critic, parts
