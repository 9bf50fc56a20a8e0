"""LIAMLoss: LIAM's reconstruction objective (Papoudakis, Christianos & Albrecht, NeurIPS 2021).

The reference is its authors' code, github.com/uoe-agents/LIAM at commit 8545b9e (file:line below).

Public API (stable):

    encoder = LIAMEncoder(observation_dim=D, num_actions=K)          # torchrl_p2r.encoders.liam
    loss = LIAMLoss(encoder, observation_dim=D, num_actions=K, hidden=128,
                    observation_coeff=1.0, action_coeff=1.0, action_decoder_sees_observation=True)
    loss.set_keys(observation=..., action=..., is_init=..., learner=..., mask=..., hidden=..., cell=..., prev_action=...)
    out = loss(td)              # TensorDict [], loss_observation, loss_action, action_accuracy
    optimiser = torch.optim.Adam(loss.parameters(), lr=LIAM_LR)
    liam_update(loss, optimiser, td)   # the authors' schedule on one iteration's batch (below)

Input: a TensorDict [B, T] (time last) with

| key | shape | notes |
|---|---|---|
| ("agents", "observation") | [B, T, 2, *obs] | flattened to D features per slot |
| ("agents", "action") | [B, T, 2] int64 | |
| "is_init" | [B, T, 1] bool | episode starts: the encoder's state resets there |
| ("agents", "learner") | [B, T, 2] bool, optional | slots whose z is trained; default all |
| ("collector", "mask") | [B, T] bool, optional | valid steps (padded trajectories); default all |
| ("agents", "liam_h"/"liam_c") | [B, T, 2, H], optional | collection-time state: its t = 0 value starts each row |
| ("agents", "liam_prev_action") | [B, T, 2], optional | collection-time previous action: its t = 0 value |

For slot i the encoder runs over slot i's own observation ⊕ previous action (its own action one step
earlier, -1 at episode starts), and the decoders predict the modelled agent's, slot 1 - i's, observation
and action at the same step (agent.py:53-55):

    loss_observation = observation_coeff · mean over (row, step) of ½ Σ_features (ô − o)²
    loss_action      = action_coeff · mean over (row, step) of −log softmax(decoder(z ⊕ o))[a]

the means over the steps that are valid (mask) and learner for the embedded slot. The authors sum the
two with weight 1 (agent.py:76, predator_prey/agent.py:88). A slot that is not a learner in any step
of a row is not embedded at all, but it is still the modelled agent of its partner.

Decoders (authors' ``Decoder``, lb_foraging/models.py:60-80): two ReLU MLPs with two hidden layers of
``hidden_dim1 = 128``: z -> ô, and z -> the action distribution. This package's action decoder reads
z ⊕ the modelled agent's observation by default (the project's design); ``action_decoder_sees_observation=
False`` is the authors' z-only head.

Differences from the authors' loop, on purpose: the mean runs over the valid steps only (theirs divides
by all steps and drops the last step of each episode, through ``(1 - dones)``, agent.py:76).

Optimisation (the authors' values): Adam, lr ``LIAM_LR = 7e-4`` (``lr2``, lb_foraging/run_tests.py:17,
agent.py:18-19); gradient norms clipped at ``LIAM_MAX_GRAD_NORM = 0.5`` (run_tests.py:24), the encoder and
the decoders each separately (agent.py:78-79; ``LIAMLoss.clip_grad_norm_``). Schedule: A2C, each collected
step is used by exactly one gradient step (``LIAM_EPOCHS = 1``): an episode of 50 steps is cut into 10
chunks of ``batch_size = 5`` consecutive steps (``LIAM_BPTT_STEPS``, main.py:55,62-65, run_tests.py:25),
one gradient step per chunk, each chunk starting from the recurrent state recorded at collection
(storage.py:24-26,51-53, agent.py:57-82): truncated backpropagation through time. ``liam_update`` does this
on a [B, T] batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives.common import LossModule

from torchrl_p2r.encoders.liam import LIAMEncoder, LIAMOnlineEncoder, previous_actions

LIAM_LR = 7e-4  # Adam lr of the encoder and decoders: lr2, lb_foraging/run_tests.py:17
LIAM_MAX_GRAD_NORM = 0.5  # max_grad_norm, run_tests.py:24, applied to encoder and decoder separately (agent.py:78-79)
LIAM_EPOCHS = 1  # each collected step enters one gradient step (agent.py:57-82: one pass over the rollout's chunks)
LIAM_BPTT_STEPS = 5  # steps per gradient step: batch_size, run_tests.py:25 (main.py:55,62-65)


def _decoder(in_features: int, hidden: int, out_features: int) -> nn.Sequential:
    # fc1 -> relu -> fc2 -> relu -> out, lb_foraging/models.py:63-65,72-74
    return nn.Sequential(
        nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out_features)
    )


class LIAMLoss(LossModule):
    """LIAM's reconstruction loss; owns the two decoders. See the module docstring.

    Args:
        encoder: a :class:`LIAMEncoder`, or the :class:`LIAMOnlineEncoder` that wraps it (its encoder is used).
        observation_dim: D of the modelled agent's (flattened) observation; default the encoder's.
        num_actions: K of the modelled agent; default the encoder's.
        hidden: width of the decoders' two hidden layers (authors: 128, ``hidden_dim1``).
        observation_coeff, action_coeff: weights of the two terms (authors: 1 and 1).
        action_decoder_sees_observation: the action decoder reads z ⊕ the modelled agent's observation
            (True) or z alone (False, the authors' code).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``loss.set_keys(...)``).

        Attributes:
            observation: every slot's observation [B, T, 2, *obs].
            action: every slot's action [B, T, 2] (integer).
            is_init: episode starts [B, T, 1] bool.
            learner: optional [B, T, 2] bool, the slots whose embedding is trained.
            mask: optional [B, T] bool, the valid steps.
            hidden, cell: optional collection-time LSTM state [B, T, 2, H]; t = 0 starts each row.
            prev_action: optional collection-time previous action [B, T, 2]; t = 0 is used.
        """

        observation: NestedKey = ("agents", "observation")
        action: NestedKey = ("agents", "action")
        is_init: NestedKey = "is_init"
        learner: NestedKey = ("agents", "learner")
        mask: NestedKey = ("collector", "mask")
        hidden: NestedKey = ("agents", "liam_h")
        cell: NestedKey = ("agents", "liam_c")
        prev_action: NestedKey = ("agents", "liam_prev_action")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_observation", "loss_action", "action_accuracy"]

    def __init__(
        self,
        encoder: LIAMEncoder | LIAMOnlineEncoder,
        *,
        observation_dim: int | None = None,
        num_actions: int | None = None,
        hidden: int = 128,
        observation_coeff: float = 1.0,
        action_coeff: float = 1.0,
        action_decoder_sees_observation: bool = True,
    ):
        super().__init__()
        if isinstance(encoder, LIAMOnlineEncoder):
            encoder = encoder.encoder
        if not isinstance(encoder, LIAMEncoder):
            raise TypeError(f"LIAMLoss needs a LIAMEncoder (or LIAMOnlineEncoder), got {type(encoder).__name__}")
        observation_dim = encoder.observation_dim if observation_dim is None else observation_dim
        num_actions = encoder.num_actions if num_actions is None else num_actions
        for name, value in (("observation_dim", observation_dim), ("num_actions", num_actions), ("hidden", hidden)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"LIAMLoss {name} must be a positive int, got {value!r}")
        for name, value in (("observation_coeff", observation_coeff), ("action_coeff", action_coeff)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"LIAMLoss {name} must be a finite number >= 0, got {value!r}")
        self.encoder = encoder
        self.observation_dim, self.num_actions = observation_dim, num_actions
        self.observation_coeff, self.action_coeff = float(observation_coeff), float(action_coeff)
        self.action_decoder_sees_observation = bool(action_decoder_sees_observation)
        z = encoder.embedding_dim
        self.observation_decoder = _decoder(z, hidden, observation_dim)
        self.action_decoder = _decoder(z + (observation_dim if action_decoder_sees_observation else 0), hidden, num_actions)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.observation, k.action, k.is_init, k.learner, k.mask, k.hidden, k.cell, k.prev_action]

    @property
    def first_step_keys(self) -> list[NestedKey]:
        """The keys read only at a sequence's first step: the state it starts from."""
        k = self.tensor_keys
        return [k.hidden, k.cell, k.prev_action]

    def decoders(self) -> list[nn.Module]:
        return [self.observation_decoder, self.action_decoder]

    def clip_grad_norm_(self, max_norm: float = LIAM_MAX_GRAD_NORM) -> tuple[torch.Tensor, torch.Tensor]:
        """Clip the encoder's and the decoders' gradients, each group to ``max_norm`` (agent.py:78-79).
        Returns the two norms before clipping."""
        enc = nn.utils.clip_grad_norm_(self.encoder.parameters(), max_norm)
        dec = nn.utils.clip_grad_norm_([p for m in self.decoders() for p in m.parameters()], max_norm)
        return enc, dec

    # --- input -------------------------------------------------------------------------------
    def _get(self, td: TensorDictBase, key: NestedKey, what: str, required: bool = True):
        value = td.get(key, None)
        if value is None and required:
            raise KeyError(f"LIAMLoss reads {what} from key {key!r}, which the input lacks "
                           f"(it has {sorted(map(str, td.keys(True, True)))}); rename with set_keys")
        return value

    def _inputs(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        k = self.tensor_keys
        if td.ndim != 2:
            raise ValueError(f"LIAMLoss needs a TensorDict [B, T] (time last), got batch_size {tuple(td.shape)}")
        B, T = td.shape
        obs = self._get(td, k.observation, "the observations")
        if obs.dim() < 4 or obs.shape[2] != 2:
            raise ValueError(f"LIAMLoss observation {k.observation!r} must have shape [B, T, 2, *obs], got {tuple(obs.shape)}")
        obs = obs.flatten(3)
        if obs.shape[-1] != self.observation_dim or obs.shape[-1] != self.encoder.observation_dim:
            raise ValueError(f"LIAMLoss observation has {obs.shape[-1]} features per agent; the encoder expects "
                             f"{self.encoder.observation_dim} and the observation decoder {self.observation_dim}")
        action = self._get(td, k.action, "the actions")
        if action.shape != (B, T, 2) or action.is_floating_point() or action.dtype == torch.bool:
            raise ValueError(f"LIAMLoss action {k.action!r} must be an integer tensor [B, T, 2] = {(B, T, 2)}, "
                             f"got {action.dtype} {tuple(action.shape)}")
        limit = min(self.num_actions, self.encoder.num_actions)  # every slot can be embedded and modelled
        if action.numel() and (action.min() < 0 or action.max() >= limit):
            raise ValueError(f"LIAMLoss actions must lie in [0, {limit}), got values in "
                             f"[{int(action.min())}, {int(action.max())}]")
        is_init = self._get(td, k.is_init, "the episode starts")
        if is_init.dtype != torch.bool or is_init.shape not in ((B, T), (B, T, 1)):
            raise ValueError(f"LIAMLoss is_init {k.is_init!r} must be bool [B, T, 1], got {is_init.dtype} {tuple(is_init.shape)}")
        is_init = is_init.reshape(B, T)
        valid = self.valid_steps(td)
        if not valid.any():
            raise ValueError("LIAMLoss has no step to learn from: every step is masked out or played by a non-learner")
        h, c = self._get(td, k.hidden, "", required=False), self._get(td, k.cell, "", required=False)
        for key, state in ((k.hidden, h), (k.cell, c)):
            if state is not None and state.shape != (B, T, 2, self.encoder.hidden):
                raise ValueError(f"LIAMLoss recurrent state {key!r} must have shape {(B, T, 2, self.encoder.hidden)}, "
                                 f"got {tuple(state.shape)}")
        first_prev = self._get(td, k.prev_action, "", required=False)
        if first_prev is not None and first_prev.shape != (B, T, 2):
            raise ValueError(f"LIAMLoss prev_action {k.prev_action!r} must have shape {(B, T, 2)}, got {tuple(first_prev.shape)}")
        return {"obs": obs, "action": action, "is_init": is_init, "valid": valid, "h": h, "c": c,
                "first_prev": None if first_prev is None else first_prev[:, 0]}

    def valid_steps(self, td: TensorDictBase) -> torch.Tensor:
        """[B, T, 2] bool: the (step, slot) pairs whose embedding is trained (mask and learner keys)."""
        k = self.tensor_keys
        if td.ndim != 2:
            raise ValueError(f"LIAMLoss needs a TensorDict [B, T] (time last), got batch_size {tuple(td.shape)}")
        B, T = td.shape
        valid = torch.ones(B, T, 2, dtype=torch.bool, device=self._get(td, k.observation, "the observations").device)
        mask = self._get(td, k.mask, "", required=False)
        if mask is not None:
            if mask.dtype != torch.bool or mask.shape not in ((B, T), (B, T, 1)):
                raise ValueError(f"LIAMLoss mask {k.mask!r} must be bool [B, T], got {mask.dtype} {tuple(mask.shape)}")
            valid = valid & mask.reshape(B, T, 1)
        learner = self._get(td, k.learner, "", required=False)
        if learner is not None:
            if learner.dtype != torch.bool or learner.shape != (B, T, 2):
                raise ValueError(f"LIAMLoss learner {k.learner!r} must be bool [B, T, 2], got {learner.dtype} {tuple(learner.shape)}")
            valid = valid & learner
        return valid

    # --- the loss ----------------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.terms(tensordict)

    def terms(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``forward`` without the context TorchRL's ``LossModule`` puts around it: its exploration type and
        recurrent mode are process-wide, not per thread, so a loss computed beside a running collection would
        switch that collection's sampling to deterministic and its recurrent modules to sequence mode. Nothing
        here reads them."""
        x = self._inputs(tensordict)
        obs, action, is_init, valid = x["obs"], x["action"], x["is_init"], x["valid"]
        prev = previous_actions(action, is_init, x["first_prev"])  # [B, T, 2]
        # rows (b, i): slot i of sequence b, embedded if it is a learner somewhere in the row
        rows = valid.any(1).nonzero(as_tuple=True)  # (b, i), each [R]
        b, i = rows
        own_obs = obs[b, :, i]  # [R, T, D]
        own_prev = prev[b, :, i]  # [R, T]
        h0 = c0 = None
        if x["h"] is not None and x["c"] is not None:
            # the collection-time state before the row's first step (detached, as the authors' stored hidden)
            h0, c0 = x["h"][b, 0, i].detach(), x["c"][b, 0, i].detach()
        z = self.encoder.sequence(own_obs, own_prev, is_init[b], h0, c0)  # [R, T, z]
        other_obs = obs[b, :, 1 - i].to(z.dtype) * self.encoder.observation_scale.to(z.dtype)  # the modelled agent
        other_action = action[b, :, 1 - i]
        w = valid[b, :, i].to(z.dtype)  # [R, T]
        n = w.sum()
        obs_err = 0.5 * (self.observation_decoder(z) - other_obs).square().sum(-1)  # [R, T]
        dec_in = torch.cat([z, other_obs], -1) if self.action_decoder_sees_observation else z
        logits = self.action_decoder(dec_in)
        nll = F.cross_entropy(logits.flatten(0, 1), other_action.flatten(), reduction="none").view_as(obs_err)
        accuracy = ((logits.argmax(-1) == other_action).to(z.dtype) * w).sum() / n
        return TensorDict(
            {
                "loss_observation": self.observation_coeff * (obs_err * w).sum() / n,
                "loss_action": self.action_coeff * (nll * w).sum() / n,
                "action_accuracy": accuracy.detach(),
            },
            batch_size=[],
        )


def _state_along(loss: LIAMLoss, td: TensorDictBase) -> TensorDictBase:
    """``td`` with the encoder's state before every step (h, c and the previous action), computed with the
    current weights, for batches collected without the online module's state keys."""
    k = loss.tensor_keys
    B, T = td.shape
    obs = td.get(k.observation).flatten(3)
    action = td.get(k.action)
    is_init = td.get(k.is_init).reshape(B, T)
    prev = previous_actions(action, is_init)
    flat = lambda x: x.transpose(1, 2).reshape(B * 2, T, *x.shape[3:])  # noqa: E731
    with torch.no_grad():
        _, h, c = loss.encoder.sequence(flat(obs), flat(prev), is_init.repeat_interleave(2, 0), return_states=True)
    H = loss.encoder.hidden
    fresh = is_init.repeat_interleave(2, 0)[..., None]  # zeros at episode starts, as the primer stores them

    def before(s: torch.Tensor) -> torch.Tensor:
        s = torch.cat([torch.zeros_like(s[:, :1]), s[:, :-1]], 1).masked_fill(fresh, 0.0)
        return s.reshape(B, 2, T, H).transpose(1, 2)

    out = td.copy()
    out.set(k.hidden, before(h))
    out.set(k.cell, before(c))
    out.set(k.prev_action, prev)
    return out


def liam_step(loss: LIAMLoss, optimizer: torch.optim.Optimizer, chunk: TensorDictBase,
              max_grad_norm: float | None = LIAM_MAX_GRAD_NORM) -> TensorDictBase:
    """One Adam step on ``loss_observation + loss_action`` of a chunk [B, T], both gradient groups clipped to
    ``max_grad_norm`` (None: no clip); returns the loss module's output. Safe beside a collection in another
    thread (``LIAMLoss.terms``)."""
    out = loss.terms(chunk)
    total = sum(v for key, v in out.items() if key.startswith("loss_"))
    optimizer.zero_grad()
    total.backward()
    if max_grad_norm is not None:
        loss.clip_grad_norm_(max_grad_norm)
    optimizer.step()
    return out


def liam_chunk_step(loss: LIAMLoss, optimizer: torch.optim.Optimizer, chunk: TensorDictBase,
                    max_grad_norm: float | None = LIAM_MAX_GRAD_NORM) -> TensorDictBase | None:
    """``liam_step`` on a chunk with a learner step, None (no step) for a chunk without one."""
    if not loss.valid_steps(chunk).any():
        return None
    return liam_step(loss, optimizer, chunk, max_grad_norm)


def liam_update(
    loss: LIAMLoss,
    optimizer: torch.optim.Optimizer,
    batch: TensorDictBase,
    *,
    chunk_steps: int | None = LIAM_BPTT_STEPS,
    epochs: int = LIAM_EPOCHS,
    max_grad_norm: float | None = LIAM_MAX_GRAD_NORM,
    first_pass: list | None = None,
) -> dict[str, float]:
    """The authors' representation update on one iteration's batch [B, T] (module docstring): for each of
    ``epochs`` passes, the time axis is cut into chunks of ``chunk_steps`` steps (None: the whole sequence),
    and each chunk is one Adam step on ``loss_observation + loss_action``, with both gradient groups
    clipped to ``max_grad_norm``. A chunk starts from the collection-time state stored in the batch (the
    online module's keys); when absent it is computed first with the current weights. Chunks with no
    learner step are skipped. Returns the mean of each output over the gradient steps.

    ``first_pass``: the first pass's ``liam_chunk_step`` outputs, chunk by chunk, when it already ran on this
    batch's chunks while the batch was collected (``LIAMMethod``'s step stream); the other passes run here."""
    if batch.ndim != 2:
        raise ValueError(f"liam_update needs a batch [B, T], got batch_size {tuple(batch.shape)}")
    T = batch.shape[1]
    if chunk_steps is None:
        chunk_steps = T
    if not isinstance(chunk_steps, int) or chunk_steps < 1:
        raise ValueError(f"liam_update chunk_steps must be a positive int or None, got {chunk_steps!r}")
    if not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"liam_update epochs must be a positive int, got {epochs!r}")
    chunks = -(-T // chunk_steps)
    if first_pass is not None and len(first_pass) != chunks:
        raise ValueError(f"liam_update first_pass has {len(first_pass)} chunk outputs; a batch of {T} steps in chunks "
                         f"of {chunk_steps} has {chunks}")
    k = loss.tensor_keys
    if chunk_steps < T and (k.hidden not in batch.keys(True) or k.cell not in batch.keys(True)
                            or k.prev_action not in batch.keys(True)):
        batch = _state_along(loss, batch)

    def outputs():
        for epoch in range(epochs):
            if epoch == 0 and first_pass is not None:
                yield from first_pass
                continue
            for start in range(0, T, chunk_steps):
                yield liam_chunk_step(loss, optimizer, batch[:, start:start + chunk_steps], max_grad_norm)

    totals: dict[str, float] = {}
    count = 0
    for out in outputs():
        if out is None:
            continue
        for key, v in out.items():
            totals[key] = totals.get(key, 0.0) + (v if isinstance(v, float) else float(v.detach()))
        count += 1
    return {key: v / max(count, 1) for key, v in totals.items()}
