"""A representation method as the loop sees it: what conditions each policy on its partner, and how it learns.

Two routes for an embedding to reach the policy (the paper's appendix B.3):
- ``table``: every policy has one embedding, recomputed from its latest trajectories every so many frames
  (P2R, AMF, CARL); the loop writes it into the population's embedding table, which the conditioning
  module reads at every step (the partner's row, detached).
- ``online``: a module inside the collection policy writes each step's embedding from the controlled
  agent's own history (LIAM), with recurrent state reset at episode starts.
Either way the embedding is recorded in the collected batch under ``("agents", "partner_embedding")``,
and PPO reads it from there: it never recomputes an embedding with newer weights.

A method is an ``nn.Module``: its encoders, losses and decoders are submodules, and everything else it
needs to continue exactly after a resume (optimiser, schedule, buffers, RNG) is its ``extra_state``,
so ``state_dict()`` / ``load_state_dict()`` carry the whole method.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs import Transform

from torchrl_p2r.step_stream import StepStream
from torchrl_p2r.tasks.base import Task

ROUTES = ("table", "online")


@dataclass
class MethodContext:
    """What a method is built from: the config, the task, the population size and the loop's generator."""

    cfg: DictConfig
    task: Task
    num_policies: int
    generator: torch.Generator


class RepresentationMethod(nn.Module):
    """Base class: subclasses set ``embedding_dim`` and ``route`` and override what they use."""

    embedding_dim: int = 0
    route: str = "table"
    space: str = "euclidean"  # where the method's cluster ratio is measured: "poincare" | "euclidean" | "cosine"

    def __init__(self, context: MethodContext):
        super().__init__()
        self.context = context
        if self.route not in ROUTES:
            raise ValueError(f"{type(self).__name__}.route={self.route!r}; allowed: {ROUTES}")

    # ----- collection ------------------------------------------------------------------------------
    def env_transforms(self) -> list[Transform]:
        """Transforms the collection env needs (an online method's InitTracker and state primer)."""
        return []

    def collection_modules(self) -> tuple[list[TensorDictModuleBase], list[TensorDictModuleBase]]:
        """Modules placed before and after the actor in the collection policy (online route)."""
        return [], []

    def step_stream(self) -> StepStream | None:
        """A :class:`~torchrl_p2r.step_stream.StepStream` that the loop appends to the training collector's policy
        (after any scripted opponent), so the method learns from each batch while it is collected; its ``update``
        then takes the stream's results. Called once per collector; None (default): whole batches only."""
        return None

    # ----- training ---------------------------------------------------------------------------------
    def next_embedding(self, batch: TensorDictBase) -> torch.Tensor:
        """The embedding the critic reads at each step's next state, ``[E, T, 2, d]``.

        Table route: the table does not change within a batch, so it is the recorded one.
        """
        return batch.get(("agents", "partner_embedding"))

    def update(self, batch: TensorDictBase, iteration: int, frames: int) -> tuple[dict, torch.Tensor | None]:
        """Learn from a collected ``[E, T]`` batch (``frames``: env frames collected so far, this batch included).

        Returns the stats to log (``repr/...``) and, on the table route, the new embedding table
        ``[A, d]`` in the coordinates the policy reads, or ``None`` to keep the current one.
        """
        return {}, None

    # ----- evaluation -------------------------------------------------------------------------------
    def evaluate(self, batch: TensorDictBase) -> dict:
        """Embeddings of test episodes ``[E, T]`` (one episode per env, every policy in the same number of
        envs): ``{"embedding": [A, K, d], "policy_id": [A, K]}``, or ``{}`` for a method without embeddings."""
        return {}

    def cluster_ratio(self, z: torch.Tensor, labels: torch.Tensor) -> float:
        """Intra/inter cluster ratio of embeddings ``[..., d]`` labelled ``[...]``, in the method's own space."""
        raise NotImplementedError

    def get_extra_state(self):
        return {}

    def set_extra_state(self, state) -> None:
        pass
