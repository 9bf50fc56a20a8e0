"""LIAM (Papoudakis et al., NeurIPS 2021): the online route. An LSTM over the controlled agent's own observation ⊕
previous action runs inside the collection policy and writes each step's embedding of the partner (detached);
its decoders reconstruct the modelled agent's observation and action, trained once per iteration on that
iteration's sequences with the authors' schedule (``liam_update``: one pass, 5-step truncated BPTT chunks).

The collection embeds with a copy of the encoder that takes the trained weights after each update, so that the
update of a batch can run while that batch is collected and still compute exactly what the sequential loop
computes (the batch collected with the weights before its update, the update's chunks in the same order on the
same tensors): ``step_stream`` hands each 5-step chunk, as soon as it is collected, to a second process
(``liam_process.py``) that trains on it.
"""
from __future__ import annotations

import copy
import functools

import torch
from tensordict import TensorDictBase
from torchrl.envs import InitTracker

from torchrl_p2r.encoders.liam import LIAMEncoder, LIAMOnlineEncoder
from torchrl_p2r.methods.base import MethodContext, RepresentationMethod
from torchrl_p2r.methods.liam_process import LIAMUpdateProcess
from torchrl_p2r.metrics import cluster_ratio
from torchrl_p2r.objectives.liam import LIAMLoss, liam_update
from torchrl_p2r.population import PARTNER_EMBEDDING, POLICY_ID
from torchrl_p2r.step_stream import StepStream

OBSERVATION = ("agents", "observation")


def liam_modules(observation_dim: int, num_actions: int, observation_scale, options: dict):
    """The encoder inside its loss module, and the loss's Adam (the method's, and its update process's)."""
    encoder = LIAMEncoder(observation_dim, num_actions, options["hidden"], options["fc"], options["embedding_dim"],
                          observation_scale=observation_scale)
    loss = LIAMLoss(encoder, hidden=options["decoder_hidden"])
    return loss, torch.optim.Adam(loss.parameters(), lr=options["lr"])


class LIAMMethod(RepresentationMethod):
    route = "online"
    space = "euclidean"

    def __init__(self, context: MethodContext):
        super().__init__(context)
        options, task = context.cfg.liam, context.task
        self.options = options
        self.embedding_dim = options.embedding_dim
        self.build = functools.partial(liam_modules, task.observation_dim, task.num_actions, task.observation_scale,
                                       {k: options[k] for k in ("hidden", "fc", "embedding_dim", "decoder_hidden", "lr")})
        loss_module, self.optimizer = self.build()
        self.encoder = loss_module.encoder
        # the collection's copy (state_dict key ``online.encoder``): never trained, it takes the weights after each update
        self.online = LIAMOnlineEncoder(copy.deepcopy(self.encoder).requires_grad_(False), embedding_key=PARTNER_EMBEDDING)
        self.loss_module = loss_module
        self.stream: StepStream | None = None
        self.process: LIAMUpdateProcess | None = None

    def env_transforms(self):
        return [InitTracker(), self.online.make_tensordict_primer()]

    def collection_modules(self):
        return [self.online], [self.online.action_recorder()]

    @torch.no_grad()
    def next_embedding(self, batch: TensorDictBase) -> torch.Tensor:
        """The embedding at each next state: one more LSTM step from the state after each step, on the next
        observation and the action just taken (exact at the batch's last step and at episode ends)."""
        obs = batch.get(("next", *OBSERVATION))
        h, c = batch.get(("next", "agents", "liam_h")), batch.get(("next", "agents", "liam_c"))
        action = batch.get(("agents", "action"))
        lead = action.shape
        z, _, _ = self.online.encoder.step(obs.reshape(lead.numel(), -1), action.reshape(-1),
                                    h.reshape(lead.numel(), -1), c.reshape(lead.numel(), -1))
        return z.reshape(*lead, -1)

    def step_stream(self) -> StepStream | None:
        """The update's first pass, chunk by chunk as the batch is collected, in a second process (the other passes
        need the whole batch); None when a chunk is the whole batch (``bptt_steps`` null)."""
        if self.options.bptt_steps is None:
            return None
        if self.stream is None:
            self.process = LIAMUpdateProcess(self.loss_module, self.optimizer, self.build, self.options.max_grad_norm)
            keys = self.loss_module.tensor_keys  # what the loss reads of a chunk; the mask is the collector's, absent here
            stored = [key for key in self.loss_module.in_keys if key != keys.mask]
            self.stream = StepStream(stored, self.options.bptt_steps, self.process, self.loss_module.first_step_keys)
        return self.stream

    def update(self, batch: TensorDictBase, iteration: int, frames: int):
        first_pass = None
        if self.stream is not None and self.stream.take():
            if self.stream.buffer.shape != batch.shape:
                raise RuntimeError(f"LIAM's stream holds a batch of shape {tuple(self.stream.buffer.shape)}, the "
                                   f"update got {tuple(batch.shape)}")
            first_pass = self.process.results()
        stats = liam_update(self.loss_module, self.optimizer, batch, chunk_steps=self.options.bptt_steps,
                            epochs=self.options.epochs, max_grad_norm=self.options.max_grad_norm, first_pass=first_pass)
        self._publish()
        return {f"repr/{k}": v for k, v in stats.items()}, None

    @torch.no_grad()
    def _publish(self) -> None:
        """The collection's copy takes the trained weights."""
        for target, source in zip(self.online.encoder.parameters(), self.encoder.parameters()):
            target.copy_(source)

    @torch.no_grad()
    def evaluate(self, batch: TensorDictBase) -> dict:
        """Each learner slot's embedding at the last step of its test episode, labelled by its partner's policy:
        what LIAM tells about the partner after a whole episode with it. ``[A, K, d]`` grouped by partner."""
        num_envs, steps = batch.shape
        first = batch.get(("collector", "traj_ids")) == batch.get(("collector", "traj_ids"))[:, :1]
        last = first.long().sum(1) - 1  # each env's first episode's last step
        z = batch.get(PARTNER_EMBEDDING)[torch.arange(num_envs), last]  # [E, 2, d]
        partner = batch.get(("agents", "partner_id"))[:, 0]  # [E, 2]
        learner = batch.get(("agents", "learner"))[:, 0]
        z, partner = z[learner], partner[learner]
        order = torch.argsort(partner, stable=True)
        counts = torch.bincount(partner, minlength=self.context.num_policies)
        if (counts != counts[0]).any():
            raise ValueError(f"test episodes per partner must be equal, got {counts.tolist()}")
        return {"embedding": z[order].reshape(self.context.num_policies, -1, z.shape[-1]),
                "policy_id": partner[order].reshape(self.context.num_policies, -1)}

    def cluster_ratio(self, z: torch.Tensor, labels: torch.Tensor) -> float:
        return cluster_ratio(z.flatten(0, -2).double(), labels.flatten())

    def get_extra_state(self):
        return {"optimizer": self.optimizer.state_dict()}

    def set_extra_state(self, state) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
