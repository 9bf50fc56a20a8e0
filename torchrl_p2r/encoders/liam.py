"""LIAM's encoder (Papoudakis, Christianos & Albrecht, NeurIPS 2021), as in its authors' code.

The reference is github.com/uoe-agents/LIAM; file:line below are at its commit 8545b9e.

Public API (stable):

    encoder = LIAMEncoder(observation_dim, num_actions, hidden=128, fc=128, embedding_dim=20)
    z, h, c = encoder.step(obs [N, D], prev_action [N], h [N, H], c [N, H])      # one step
    z = encoder.sequence(obs [B, T, D], prev_action [B, T], is_init [B, T],       # a batch of sequences
                         h0=None, c0=None, return_states=False)                   # -> [B, T, z]

    online = LIAMOnlineEncoder(encoder)          # TensorDictModule for the collection policy
    recorder = online.action_recorder()          # goes AFTER the actor
    env = TransformedEnv(base_env, Compose(InitTracker(), online.make_tensordict_primer()))
    policy = TensorDictSequential(online, actor, recorder)

The encoder (authors' ``Encoder``, lb_foraging/models.py:27-41): an LSTM over the controlled agent's
own observation ⊕ one-hot(its previous action), then ``z = W_2 relu(W_1 h_t + b_1) + b_2``. The
previous action is zeros at an episode's first step (lb_foraging/main.py:75); here an index of -1
means "none" and gives that zero vector. Defaults: hidden 128 (``hidden_dim1``, the width of the LSTM
and of ``fc1``), z of 20 (``embedding_dim``), lb_foraging/run_tests.py:27,29.

Recurrent state is reset to zeros where ``is_init`` is True, at the step itself (the step's input is
then read with a zero state and no previous action), as torchrl's ``LSTMModule`` does. The authors reset
it at every episode start (lb_foraging/main.py:79-82 with ``update_episode=1``, run_tests.py:28).

``LIAMOnlineEncoder`` keys (defaults; E any env batch dims, 2 the agents of the group):

| key | shape | role |
|---|---|---|
| ("agents", "observation") | [*E, 2, *obs] float | each slot's own observation, flattened to D features |
| "is_init" | [*E, 1] bool | from torchrl.envs.InitTracker: reset the state here |
| ("agents", "liam_h"), ("agents", "liam_c") | [*E, 2, H] float | LSTM state before this step (primer: zeros) |
| ("agents", "liam_prev_action") | [*E, 2] int64 | previous action, -1 = none (primer: -1) |
| ("agents", "embedding") | [*E, 2, z] float | written, detached: z enters actor and critic detached |
| ("next", "agents", "liam_h"/"liam_c") | [*E, 2, H] | written: the state after this step |
| ("next", "agents", "liam_prev_action") | [*E, 2] | written by ``action_recorder()`` = ("agents", "action") |

Both slots of an env are embedded, each from its own history. Under
``torchrl.modules.set_recurrent_mode(True)`` the online module takes ``[*B, T]`` TensorDicts (time last),
starts from the state stored at t = 0, resets where ``is_init`` is True, and writes the embedding and
the state after every step (``LSTMModule`` leaves zeros at all but the last step; this writes them all).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer
from torchrl.modules.tensordict_module.rnn import recurrent_mode as _global_recurrent_mode


def _check_positive(name: str, value) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"LIAMEncoder {name} must be a positive int, got {value!r}")
    return value


class LIAMEncoder(nn.Module):
    """LSTM(obs ⊕ one-hot previous action) -> ReLU linear -> linear to z.

    Args:
        observation_dim: D, features of one agent's (flattened) observation.
        num_actions: K, size of the agent's discrete action space.
        hidden: LSTM width (authors: ``hidden_dim1=128``, lb_foraging/run_tests.py:27).
        fc: width of the ReLU layer after the LSTM (authors: the same ``hidden_dim1``, models.py:32).
        embedding_dim: size of z (authors: 20, run_tests.py:29).

    Parameters are named as the authors' ``Encoder`` (``lstm``, ``fc1``, ``embedding``), so its
    state_dict loads here. ``step`` and ``sequence`` compute the same cell in the same order of
    operations, so a rollout step by step and a sequence over it agree to float rounding.
    """

    def __init__(self, observation_dim: int, num_actions: int, hidden: int = 128, fc: int = 128, embedding_dim: int = 20,
                 observation_scale: torch.Tensor | float = 1.0):
        super().__init__()
        # per-feature factor bringing the env's observation to ~[0, 1] (e.g. Pommerman's uint8 board values);
        # the decoders' reconstruction target is the scaled observation too
        scale = torch.as_tensor(observation_scale, dtype=torch.float32)
        if scale.dim() > 1 or (scale.dim() == 1 and scale.numel() != observation_dim) or not torch.isfinite(scale).all():
            raise ValueError(f"LIAMEncoder observation_scale must be a finite number or [{observation_dim}] tensor, "
                             f"got shape {tuple(scale.shape)}")
        self.register_buffer("observation_scale", scale, persistent=False)
        self.unit_scale = bool(scale.dim() == 0 and scale.item() == 1.0)  # x * 1.0 == x: the product is skipped
        self.observation_dim = _check_positive("observation_dim", observation_dim)
        self.num_actions = _check_positive("num_actions", num_actions)
        self.hidden = _check_positive("hidden", hidden)
        self.fc = _check_positive("fc", fc)
        self.embedding_dim = _check_positive("embedding_dim", embedding_dim)
        self.input_dim = observation_dim + num_actions
        self.lstm = nn.LSTM(self.input_dim, hidden)  # models.py:30
        self.fc1 = nn.Linear(hidden, fc)  # models.py:32
        self.embedding = nn.Linear(fc, embedding_dim)  # models.py:33
        # row a + 1 is one_hot(a), row 0 (a = -1, "none") zeros: one index_select instead of one_hot's own checks
        # and the mask's product, with the same values
        self.register_buffer("action_rows", torch.cat([torch.zeros(1, num_actions), torch.eye(num_actions)]),
                             persistent=False)

    # --- pieces -------------------------------------------------------------------------------
    def features(self, observation: torch.Tensor, prev_action: torch.Tensor, n_batch: int) -> torch.Tensor:
        """``observation [*S, *obs] ⊕ one_hot(prev_action [*S])``, -1 -> zeros; ``*S`` has ``n_batch`` dims."""
        if not isinstance(observation, torch.Tensor) or observation.dim() <= n_batch:
            raise ValueError(f"LIAMEncoder observation must be a tensor with {n_batch} batch dims and features, got "
                             f"{getattr(observation, 'shape', type(observation).__name__)}")
        lead = observation.shape[:n_batch]
        obs = observation.flatten(n_batch)
        if obs.shape[-1] != self.observation_dim:
            raise ValueError(f"LIAMEncoder observation has {obs.shape[-1]} features per agent (shape {tuple(observation.shape)}); "
                             f"this encoder was built for observation_dim={self.observation_dim}")
        dtype = self.fc1.weight.dtype
        obs = obs.to(dtype)
        if not self.unit_scale:
            obs = obs * self.observation_scale.to(dtype)  # e.g. uint8 boards
        if not isinstance(prev_action, torch.Tensor) or prev_action.shape != lead:
            raise ValueError(f"LIAMEncoder prev_action must have shape {tuple(lead)}, got "
                             f"{getattr(prev_action, 'shape', type(prev_action).__name__)}")
        if prev_action.is_floating_point() or prev_action.dtype == torch.bool or prev_action.is_complex():
            raise TypeError(f"LIAMEncoder prev_action must be integer action indices (-1 = none), got dtype {prev_action.dtype}")
        index = prev_action.reshape(-1).long()
        try:  # index_select checks the bounds (-1 -> row 0 "none", a -> row a + 1): no separate pass over the actions
            onehot = self.action_rows.to(dtype).index_select(0, index + 1)
        except IndexError:
            bad = index[(index < -1) | (index >= self.num_actions)]
            raise ValueError(f"LIAMEncoder prev_action must lie in [-1, {self.num_actions}) (-1 = none), "
                             f"got {bad.unique().tolist()}") from None
        return torch.cat([obs, onehot.view(*lead, self.num_actions)], -1)

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """z from the LSTM output (models.py:39-40)."""
        return self.embedding(F.relu(self.fc1(h)))

    def _cell(self, gates_x: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # torch.nn.LSTM's cell, gate order (i, f, g, o); the input projection (with both biases) is precomputed
        # (fused addmm/addcmul: ~1.5x faster than the plain expression on CPU)
        gates = torch.addmm(gates_x, h, self.lstm.weight_hh_l0.t())
        i, f, g, o = gates.chunk(4, -1)
        c = torch.addcmul(f.sigmoid() * c, i.sigmoid(), g.tanh())
        h = o.sigmoid() * c.tanh()
        return h, c

    def _input_gates(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.lstm.weight_ih_l0, self.lstm.bias_ih_l0 + self.lstm.bias_hh_l0)

    def initial_state(self, *batch: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Zero (h, c) of shape [*batch, H]."""
        device = self.fc1.weight.device if device is None else device
        z = torch.zeros(*batch, self.hidden, dtype=self.fc1.weight.dtype, device=device)
        return z, z.clone()

    def _check_state(self, name: str, x: torch.Tensor | None, lead: torch.Size) -> None:
        if x is None:
            return
        if not isinstance(x, torch.Tensor) or x.shape != (*lead, self.hidden):
            raise ValueError(f"LIAMEncoder {name} must have shape {(*lead, self.hidden)}, got "
                             f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}")

    # --- one step -----------------------------------------------------------------------------
    def step(self, observation: torch.Tensor, prev_action: torch.Tensor, h: torch.Tensor | None = None,
             c: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step for N agents: ``(obs [N, *obs], prev_action [N], h [N, H], c [N, H]) -> (z [N, z], h, c)``.

        ``h``/``c`` None means zeros (a fresh episode). The caller resets them at episode starts.
        """
        x = self.features(observation, prev_action, 1)
        n = x.shape[0]
        if (h is None) != (c is None):
            raise ValueError("LIAMEncoder.step needs both h and c, or neither")
        if h is None:
            h, c = self.initial_state(n, device=x.device)
        self._check_state("h", h, x.shape[:1])
        self._check_state("c", c, x.shape[:1])
        h, c = self._cell(self._input_gates(x), h.to(x.dtype), c.to(x.dtype))
        return self.head(h), h, c

    # --- sequences ----------------------------------------------------------------------------
    def sequence(self, observation: torch.Tensor, prev_action: torch.Tensor, is_init: torch.Tensor,
                 h0: torch.Tensor | None = None, c0: torch.Tensor | None = None, *, return_states: bool = False):
        """Embeddings of B sequences of T steps: ``obs [B, T, *obs]``, ``prev_action [B, T]`` (-1 = none),
        ``is_init [B, T]`` bool. Returns z [B, T, z], or (z, h [B, T, H], c [B, T, H]) with the state after
        every step when ``return_states``.

        Where ``is_init[b, t]``, the state is zeroed and the previous action dropped before step t.
        ``h0``/``c0`` [B, H] are the states before step 0 (default zeros), used where ``is_init[:, 0]`` is False:
        a row that continues an episode from an earlier batch.
        """
        if not isinstance(observation, torch.Tensor) or observation.dim() < 3:
            raise ValueError(f"LIAMEncoder.sequence observation must have shape [B, T, *obs], got "
                             f"{getattr(observation, 'shape', type(observation).__name__)}")
        B, T = observation.shape[:2]
        if not isinstance(is_init, torch.Tensor) or is_init.shape != (B, T) or is_init.dtype != torch.bool:
            raise ValueError(f"LIAMEncoder.sequence is_init must be a bool tensor of shape {(B, T)}, got "
                             f"{getattr(is_init, 'dtype', type(is_init).__name__)} {tuple(getattr(is_init, 'shape', ()))}")
        if T == 0:
            raise ValueError(f"LIAMEncoder.sequence needs at least one step, got shape {tuple(observation.shape)}")
        if not isinstance(prev_action, torch.Tensor) or prev_action.shape != (B, T):
            raise ValueError(f"LIAMEncoder.sequence prev_action must have shape {(B, T)}, got "
                             f"{tuple(getattr(prev_action, 'shape', ())) or type(prev_action).__name__}")
        # a reset step has no previous action, exactly as online
        prev_action = torch.where(is_init, -1, prev_action)
        x = self.features(observation, prev_action, 2)
        if (h0 is None) != (c0 is None):
            raise ValueError("LIAMEncoder.sequence needs both h0 and c0, or neither")
        if h0 is None:
            h, c = self.initial_state(B, device=x.device)
        else:
            self._check_state("h0", h0, x.shape[:1])
            self._check_state("c0", c0, x.shape[:1])
            h, c = h0.to(x.dtype), c0.to(x.dtype)
        # One matmul for all steps; the loop keeps only the recurrent part. unbind, not [:, t]: the backward of
        # T slices would allocate T full-size gradients, that of unbind is one stack.
        # Time-major, so that each step's slice is contiguous (addmm copies its input: strided, that copy dominated)
        gates_x = self._input_gates(x.transpose(0, 1)).unbind(0)
        keep = (~is_init).to(x.dtype).unsqueeze(-1).unbind(1)  # T x [B, 1]
        resets = is_init.any(0).tolist()  # steps where some row resets; elsewhere the mask is all ones
        hs, cs = [], []
        for t in range(T):
            if resets[t]:
                h, c = h * keep[t], c * keep[t]
            h, c = self._cell(gates_x[t], h, c)
            hs.append(h)
            cs.append(c)
        h_all = torch.stack(hs, 1)
        z = self.head(h_all)
        if return_states:
            return z, h_all, torch.stack(cs, 1)
        return z


def _set_next(tensordict: TensorDictBase, key: tuple, value: torch.Tensor) -> None:
    """``tensordict[("next", *key)] = value``, first creating each missing ``("next", *prefix)`` with the
    batch size of the root's ``prefix`` (("next", "agents") as [*E, 2]): a sub-TensorDict created
    implicitly would get [*E] and no longer stack with the env's ("next", "agents") in a collector."""
    parent = tensordict.get(("next", *key[:-1]), None)
    if parent is not None:  # the usual case after the first key of a step: one lookup, one write
        parent.set(key[-1], value)
        return
    for depth in range(len(key)):
        nested = ("next", *key[:depth])
        if tensordict.get(nested, None) is None:
            template = tensordict if depth == 0 else tensordict.get(key[:depth], None)
            if not isinstance(template, TensorDictBase):
                template = tensordict.get(nested[:-1])
            tensordict.set(nested, template.empty())
    tensordict.set(("next", *key), value)


def previous_actions(action: torch.Tensor, is_init: torch.Tensor, first: torch.Tensor | None = None) -> torch.Tensor:
    """The previous action of every step of ``[B, T, *A]`` integer actions: ``action[:, t-1]``, -1 where
    ``is_init [B, T]`` is True; at t = 0 ``first [B, *A]`` (the action before the batch; default -1)."""
    if first is None:
        first = torch.full_like(action[:, 0], -1)
    prev = torch.cat([first.unsqueeze(1).to(action.dtype), action[:, :-1]], 1)
    mask = is_init.reshape(*is_init.shape[:2], *([1] * (action.dim() - 2)))
    return torch.where(mask, torch.full_like(prev, -1), prev)


class LIAMOnlineEncoder(TensorDictModuleBase):
    """The LIAM encoder inside a collection policy, TorchRL-recurrent (``LSTMModule``'s conventions).

    Args:
        encoder: the :class:`LIAMEncoder` (shared with :class:`~torchrl_p2r.objectives.liam.LIAMLoss`).
        n_agents: slots of the group (2), all embedded.
        observation_key, embedding_key, hidden_key, cell_key, prev_action_key, is_init_key: keys (module docstring).
            The state is written under ``("next", *hidden_key)`` etc., so ``step_mdp`` carries it to the next step.
        action_key: the action that ``action_recorder()`` copies into ``("next", *prev_action_key)``; in recurrent
            mode, the fallback source of previous actions when ``prev_action_key`` is absent.
        default_recurrent_mode: the mode when no ``set_recurrent_mode`` context is active (default False: one step).
    """

    def __init__(
        self,
        encoder: LIAMEncoder,
        *,
        n_agents: int = 2,
        observation_key: NestedKey = ("agents", "observation"),
        embedding_key: NestedKey = ("agents", "embedding"),
        hidden_key: NestedKey = ("agents", "liam_h"),
        cell_key: NestedKey = ("agents", "liam_c"),
        prev_action_key: NestedKey = ("agents", "liam_prev_action"),
        action_key: NestedKey = ("agents", "action"),
        is_init_key: NestedKey = "is_init",
        default_recurrent_mode: bool | None = None,
    ):
        super().__init__()
        if not isinstance(encoder, LIAMEncoder):
            raise TypeError(f"LIAMOnlineEncoder wraps a LIAMEncoder, got {type(encoder).__name__}")
        if not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"LIAMOnlineEncoder n_agents must be a positive int, got {n_agents!r}")
        self.encoder = encoder
        self.n_agents = n_agents
        as_tuple = lambda k: k if isinstance(k, tuple) else (k,)  # noqa: E731
        self.observation_key, self.embedding_key = observation_key, embedding_key
        self.hidden_key, self.cell_key, self.prev_action_key = as_tuple(hidden_key), as_tuple(cell_key), as_tuple(prev_action_key)
        self.action_key, self.is_init_key = action_key, is_init_key
        self.in_keys = [observation_key, self.hidden_key, self.cell_key, self.prev_action_key, is_init_key]
        self.out_keys = [embedding_key, ("next", *self.hidden_key), ("next", *self.cell_key)]
        self._recurrent_mode = default_recurrent_mode

    @property
    def recurrent_mode(self) -> bool:
        mode = _global_recurrent_mode()
        return bool(self._recurrent_mode) if mode is None else mode

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The primer that registers the state keys with the env and sets them at every (partial) reset:
        h, c = 0 and previous action = -1, like ``LSTMModule.make_tensordict_primer``. Append it after
        ``InitTracker`` in a ``TransformedEnv``."""
        A, H = self.n_agents, self.encoder.hidden
        leaves = {
            self.hidden_key: Unbounded(shape=(A, H)),
            self.cell_key: Unbounded(shape=(A, H)),
            self.prev_action_key: Unbounded(shape=(A,), dtype=torch.long),
        }
        # The group's Composite must carry the agent dim (shape (A,)), like the env's own ("agents", ...) specs:
        # flat nested keys would make the primer's state spec an "agents" Composite of shape [*E], and the
        # collector's buffers an ("agents",) TensorDict [*E, T] that no longer stacks with the env's [*E, T, A]
        primers = Composite()
        for key, leaf in leaves.items():
            node = primers
            for depth, name in enumerate(key[:-1]):
                if name not in node.keys():
                    node[name] = Composite(shape=(A,) if depth == len(key) - 2 else ())
                node = node[name]
            node[key[-1]] = leaf
        return TensorDictPrimer(
            primers,
            default_value={self.hidden_key: 0.0, self.cell_key: 0.0, self.prev_action_key: -1},
            expand_specs=True,
        )

    def action_recorder(self) -> LIAMActionRecorder:
        """The module to place after the actor: ``("next", *prev_action_key) = action_key``."""
        return LIAMActionRecorder(self.action_key, ("next", *self.prev_action_key))

    def _read(self, tensordict: TensorDictBase, key: NestedKey, what: str) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(f"LIAMOnlineEncoder reads {what} from {key!r}, which the input lacks "
                           f"(keys: {sorted(map(str, tensordict.keys(True, True)))})")
        return value

    def _agent_obs(self, tensordict: TensorDictBase, lead: int) -> torch.Tensor:
        obs = self._read(tensordict, self.observation_key, "the observations")
        if obs.dim() < lead + 1 or obs.shape[lead] != self.n_agents:
            raise ValueError(f"LIAMOnlineEncoder observation {self.observation_key!r} must have shape "
                             f"[*batch, {self.n_agents}, *obs] with batch {tuple(tensordict.shape)}, got {tuple(obs.shape)}")
        return obs

    @torch.no_grad()  # z enters the actor and critic detached; the representation loss reruns the encoder
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.recurrent_mode:
            return self._forward_sequence(tensordict)
        return self._forward_step(tensordict)

    def _forward_step(self, tensordict: TensorDictBase) -> TensorDictBase:
        E, A, H = tensordict.shape, self.n_agents, self.encoder.hidden
        n = E.numel()
        obs = self._agent_obs(tensordict, len(E)).reshape(n * A, -1)
        is_init = self._read(tensordict, self.is_init_key, "the episode starts (add torchrl.envs.InitTracker)")
        h = tensordict.get(self.hidden_key, None)
        c = tensordict.get(self.cell_key, None)
        prev = tensordict.get(self.prev_action_key, None)
        # no primer: start from zeros, as LSTMModule does with absent hidden states
        h = torch.zeros(n * A, H, device=obs.device) if h is None else h.reshape(n * A, H)
        c = torch.zeros(n * A, H, device=obs.device) if c is None else c.reshape(n * A, H)
        prev = torch.full((n * A,), -1, dtype=torch.long, device=obs.device) if prev is None else prev.reshape(n * A)
        if is_init.any():  # most steps start no episode
            reset = is_init.reshape(n, -1).any(-1).repeat_interleave(A)  # [n·A]
            keep = (~reset).unsqueeze(-1)
            h, c = torch.where(keep, h, 0.0), torch.where(keep, c, 0.0)
            prev = torch.where(reset, -1, prev)
        z, h, c = self.encoder.step(obs, prev, h, c)
        tensordict.set(self.embedding_key, z.reshape(*E, A, -1))
        _set_next(tensordict, self.hidden_key, h.reshape(*E, A, H))
        _set_next(tensordict, self.cell_key, c.reshape(*E, A, H))
        return tensordict

    def _forward_sequence(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.ndim < 1:
            raise ValueError("LIAMOnlineEncoder in recurrent mode needs a TensorDict with a time dimension (the last)")
        shape, A, H = tensordict.shape, self.n_agents, self.encoder.hidden
        td = tensordict.reshape(-1, shape[-1])  # [B, T]
        B, T = td.shape
        obs = self._agent_obs(td, 2).reshape(B, T, A, -1).transpose(1, 2).reshape(B * A, T, -1)
        is_init = self._read(td, self.is_init_key, "the episode starts").reshape(B, T, -1).any(-1)
        is_init_rows = is_init.repeat_interleave(A, 0)
        prev = td.get(self.prev_action_key, None)
        if prev is None:  # rebuilt from the actions, as the recorder would have stored them
            prev = previous_actions(self._read(td, self.action_key, "the actions (no previous actions stored)"), is_init)
        prev = prev.reshape(B, T, A).transpose(1, 2).reshape(B * A, T)
        h0, c0 = td.get(self.hidden_key, None), td.get(self.cell_key, None)
        if h0 is not None and c0 is not None:
            h0, c0 = h0[:, 0].reshape(B * A, H), c0[:, 0].reshape(B * A, H)
        else:
            h0 = c0 = None
        z, h, c = self.encoder.sequence(obs, prev, is_init_rows, h0, c0, return_states=True)
        back = lambda x: x.reshape(B, A, T, -1).transpose(1, 2).reshape(*shape, A, x.shape[-1])  # noqa: E731
        tensordict.set(self.embedding_key, back(z))
        _set_next(tensordict, self.hidden_key, back(h))
        _set_next(tensordict, self.cell_key, back(c))
        return tensordict


class LIAMActionRecorder(TensorDictModuleBase):
    """Copies the action just taken into the next step's previous-action state; place it after the actor."""

    def __init__(self, action_key: NestedKey = ("agents", "action"),
                 prev_action_key: NestedKey = ("next", "agents", "liam_prev_action")):
        super().__init__()
        prev_action_key = prev_action_key if isinstance(prev_action_key, tuple) else (prev_action_key,)
        if len(prev_action_key) < 2 or prev_action_key[0] != "next":
            raise ValueError(f"LIAMActionRecorder writes the next step's state: prev_action_key must be ('next', ...), "
                             f"got {prev_action_key!r}")
        self.in_keys, self.out_keys = [action_key], [prev_action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.in_keys[0], None)
        if action is None:
            raise KeyError(f"LIAMActionRecorder reads the action from {self.in_keys[0]!r}, which the input lacks; "
                           "place it after the actor")
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"LIAMActionRecorder needs integer (Categorical) actions, got dtype {action.dtype}")
        _set_next(tensordict, self.out_keys[0][1:], action.detach().long())
        return tensordict


__all__: Sequence[str] = ["LIAMEncoder", "LIAMOnlineEncoder", "LIAMActionRecorder", "previous_actions"]
