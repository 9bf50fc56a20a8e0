"""A population of policies evaluated in one batched pass, the pairing schedule and the embedding table.

Every policy's actor and critic have the same shape, so their parameters are stacked along a leading
policy dimension ``[A, ...]``. A forward pass routes each row to its policy's slice: rows are sorted
by policy into an ``[A, rows_per_policy, features]`` block (zero-padded when the counts differ) and
every layer is one ``torch.baddbmm`` for all policies together (no Python loop over policies).

Pairing (Algorithm 1, cooperative form): the E envs are cut into A equal blocks; in block ``b`` slot 0
is policy ``b`` and slot 1 is policy ``σ(b)``, with σ a fresh random derangement every iteration, so
every policy plays both slots with a partner other than itself and gets the same number of steps.
Each agent's input is its observation ⊕ its partner's current embedding, read from the embedding
table in tangent coordinates at the origin (``logmap0``) and detached: no RL gradient reaches the
encoder.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.nn.probabilistic import interaction_type
from torch import nn
from torchrl.modules import ProbabilisticActor
from torch.distributions import Categorical

AGENTS = "agents"
POLICY_ID = (AGENTS, "policy_id")
PARTNER_ID = (AGENTS, "partner_id")
PARTNER_EMBEDDING = (AGENTS, "partner_embedding")
LEARNER = (AGENTS, "learner")  # False for a slot played by a scripted opponent: PPO ignores it


def route(policy_id: torch.Tensor, num_policies: int) -> tuple[torch.Tensor, torch.Tensor | None, int]:
    """How rows reach their policy's group: ``(order, position, width)``.

    ``order`` sorts rows by policy. When every policy has the same number of rows (what the
    pairing produces) the sorted rows reshape to ``[A, n, ...]`` and ``position`` is ``None``;
    otherwise ``position`` is each sorted row's slot in a zero-padded ``[A, width, ...]`` block.
    """
    if policy_id.numel() and (policy_id.min() < 0 or policy_id.max() >= num_policies):
        raise ValueError(
            f"policy_id must lie in [0, {num_policies}), got values in "
            f"[{int(policy_id.min())}, {int(policy_id.max())}]"
        )
    order = torch.argsort(policy_id, stable=True)
    counts = torch.bincount(policy_id, minlength=num_policies)
    width = int(counts.max()) if policy_id.numel() else 0
    if (counts == width).all():
        return order, None, width
    start = torch.cumsum(counts, 0) - counts
    sorted_id = policy_id[order]
    position = torch.arange(policy_id.numel(), device=policy_id.device) - start[sorted_id]
    return order, position, width


def grouped_layout(policy_id: torch.Tensor, num_policies: int) -> str | None:
    """Whether rows with ``policy_id [N]`` read as ``[A, N / A, ...]`` without a copy, and how.

    ``"policy_major"`` (rows of policy 0, then of policy 1, ...: a collection batch against a scripted
    opponent) is a reshape, ``"interleaved"`` (row ``i`` is policy ``i % A``) a transposed view, which
    batched matmul reads with strides; ``None`` for any other layout (rows are then gathered).
    """
    total = policy_id.numel()
    if total == 0 or total % num_policies:
        return None
    index = torch.arange(total, device=policy_id.device)
    if torch.equal(policy_id, index // (total // num_policies)):
        return "policy_major"
    if torch.equal(policy_id, index % num_policies):
        return "interleaved"
    return None


class StackedMLP(nn.Module):
    """``num_policies`` MLPs of one shape with stacked parameters; ``forward(x, policy_id)`` routes rows.

    ``x`` is ``[..., in_features]`` and ``policy_id`` the matching ``[...]`` int64 tensor; the
    output is ``[..., out_features]``, row ``i`` computed by policy ``policy_id[i]``'s MLP.
    """

    def __init__(
        self,
        num_policies: int,
        in_features: int,
        out_features: int,
        num_cells: tuple[int, ...] = (64, 64),
        activation: type[nn.Module] = nn.Tanh,
        out_scale: float = 1.0,
        matmul_dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        self.num_policies = num_policies
        self.matmul_dtype = matmul_dtype  # of the hidden layers' products (see _layers); not part of the state
        sizes = [in_features, *num_cells, out_features]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        self.bounds = []
        for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            # nn.Linear's default init, drawn for all policies at once; the last layer is scaled down
            # (out_scale) so a fresh actor starts near uniform, as PPO implementations usually do.
            bound = 1.0 / math.sqrt(fan_in)
            if i == len(sizes) - 2:
                bound *= out_scale
            self.bounds.append(bound)
            self.weights.append(nn.Parameter(torch.empty(num_policies, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(num_policies, 1, fan_out).uniform_(-bound, bound)))
        self.activation = activation()
        self._plan_cache = None  # (policy ids, routing plan) of the last call

    @torch.no_grad()
    def reset_member(self, index: int, generator: torch.Generator) -> None:
        """Redraw policy ``index``'s parameters (the same init) from ``generator``."""
        for weight, bias, bound in zip(self.weights, self.biases, self.bounds):
            for p in (weight, bias):
                drawn = torch.empty(p.shape[1:], dtype=p.dtype).uniform_(-bound, bound, generator=generator)
                p[index].copy_(drawn)

    @property
    def in_features(self) -> int:
        return self.weights[0].shape[1]

    @property
    def out_features(self) -> int:
        return self.weights[-1].shape[2]

    def forward(self, x: torch.Tensor, policy_id: torch.Tensor) -> torch.Tensor:
        if x.shape[:-1] != policy_id.shape:
            raise ValueError(f"x {tuple(x.shape)} and policy_id {tuple(policy_id.shape)} must share leading dims")
        lead, num_policies = x.shape[:-1], self.num_policies
        rows = x.reshape(-1, x.shape[-1])
        kind, order, position, width = self._plan(policy_id.reshape(-1))
        if kind != "routed":  # no gather of the (wide) input rows, no scatter of the output
            h = rows.view(num_policies, -1, rows.shape[-1]) if kind == "policy_major" else \
                rows.view(-1, num_policies, rows.shape[-1]).transpose(0, 1)
            h = self._layers(h)
            h = h.transpose(0, 1) if kind == "interleaved" else h
            return h.reshape(*lead, self.out_features)
        if position is None:
            h = rows[order].reshape(num_policies, width, -1)
        else:
            sorted_id, slot = position
            h = rows.new_zeros(num_policies, width, rows.shape[-1])
            h[sorted_id, slot] = rows[order]
        h = self._layers(h)
        h = h.reshape(-1, self.out_features) if position is None else h[position]
        out = torch.empty_like(h).index_copy_(0, order, h)
        return out.reshape(*lead, self.out_features)

    def _plan(self, ids: torch.Tensor):
        """How rows with policy ids ``ids`` reach their policy: ``(kind, order, position, width)``. Collection calls
        the network every step with the same pairing, so the last plan is kept and reused while the ids repeat."""
        cached = self._plan_cache
        if cached is not None and cached[0].shape == ids.shape and torch.equal(cached[0], ids):
            return cached[1]
        kind = grouped_layout(ids, self.num_policies)
        if kind is not None:
            plan = (kind, None, None, None)
        else:
            order, position, width = route(ids, self.num_policies)
            if position is not None:
                position = (ids[order], position)
            plan = ("routed", order, position, width)
        self._plan_cache = (ids.clone(), plan)
        return plan

    def _layers(self, h: torch.Tensor) -> torch.Tensor:
        """``[A, n, in_features]`` → ``[A, n, out_features]``, one batched matmul per layer.

        With ``matmul_dtype=torch.bfloat16`` the hidden layers multiply in bfloat16 (the CPU's AMX/AVX-512 bf16
        units: ~5x the float32 rate on wide inputs) from float32 parameters; the output layer stays float32, so
        logits and values keep float32 resolution. A row's result does not depend on the other rows of the call
        (collection and PPO compute the same numbers, as in float32; on an AVX2 CPU float32 needs MKL's strict mode
        for that, which importing the package sets: ``torchrl_p2r/__init__.py``).
        """
        last = len(self.weights) - 1
        low = self.matmul_dtype != torch.float32
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if low and i < last:
                # the activation in float32: CPU kernels convert bfloat16 element by element (2x slower)
                h = self.activation(torch.baddbmm(self._low(b), h.to(self.matmul_dtype), self._low(w)).float())
            else:
                h = torch.baddbmm(b, h, w)
                if i < last:
                    h = self.activation(h)
        return h

    def _low(self, p: torch.Tensor) -> torch.Tensor:
        # cast at every call: a cache keyed on the parameter's version would go stale, as fused Adam updates
        # parameters in place without bumping their version counter
        return p.to(self.matmul_dtype)

    def member(self, index: int) -> nn.Sequential:
        """Policy ``index`` as a plain ``nn.Sequential`` of ``nn.Linear`` (a copy, for checks and export)."""
        layers: list[nn.Module] = []
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            linear = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                linear.weight.copy_(w[index].T)
                linear.bias.copy_(b[index, 0])
            layers.append(linear)
            if i < len(self.weights) - 1:
                layers.append(type(self.activation)())
        return nn.Sequential(*layers)


class NonFiniteError(FloatingPointError):
    """A NaN or infinity where training cannot go on (an observation, a loss, an embedding)."""


def non_finite_message(observation: torch.Tensor) -> str:
    return f"the observation has {(~torch.isfinite(observation)).sum().item()} NaN/inf value(s)"


def scaled(observation: torch.Tensor, scale: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``observation * scale`` in ``dtype`` (the first layer's matmul dtype: bfloat16 inputs are built as such, a
    third of the float32 route's memory traffic); a converted copy scaled in place is ~3x faster for uint8 input."""
    return observation.to(dtype, copy=True).mul_(scale.to(dtype))


def read_features(observation: torch.Tensor, features: nn.Module | None, agent_dims: int) -> torch.Tensor:
    """``[*agent_dims, F]``: the observation flattened per agent, re-read by ``features`` if given."""
    return observation.flatten(agent_dims) if features is None else features(observation)


def scaled_with_embedding(observation: torch.Tensor, scale: torch.Tensor, embedding: torch.Tensor,
                          dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``scaled(observation, scale, dtype) ⊕ embedding``, written into one buffer (no copy of the wide rows by cat)."""
    if not embedding.shape[-1]:
        return scaled(observation, scale, dtype)
    width = observation.shape[-1]
    out = torch.empty(*observation.shape[:-1], width + embedding.shape[-1], dtype=dtype, device=observation.device)
    out[..., :width].copy_(observation).mul_(scale.to(dtype))
    out[..., width:].copy_(embedding)
    return out


class PopulationActor(nn.Module):
    """Logits ``[..., 2, K]`` from own observation ⊕ partner embedding, per agent, by its policy.

    A non-finite observation raises :class:`NonFiniteError` here, before it can turn into NaN
    probabilities inside the sampler. ``features`` (optional) re-reads the observation first (e.g.
    :class:`~torchrl_p2r.egocentric.EgocentricView`); ``observation_dim`` is then its output size.
    """

    def __init__(self, num_policies, observation_dim, embedding_dim, num_actions, num_cells, obs_scale, features=None,
                 matmul_dtype=torch.float32):
        super().__init__()
        self.register_buffer("obs_scale", torch.as_tensor(obs_scale, dtype=torch.float32))  # [] or [D]
        self.features = features
        self.net = StackedMLP(num_policies, observation_dim + embedding_dim, num_actions, num_cells, out_scale=0.01,
                              matmul_dtype=matmul_dtype)

    def inputs(self, observation, partner_embedding, agent_dims: int) -> torch.Tensor:
        """The network's input rows ``[*agent_dims, F]``: scaled features ⊕ partner embedding."""
        return scaled_with_embedding(read_features(observation, self.features, agent_dims), self.obs_scale,
                                     partner_embedding, self.net.matmul_dtype)

    def forward(self, observation, partner_embedding, policy_id):
        if observation.is_floating_point() and not torch.isfinite(observation).all():
            raise NonFiniteError(non_finite_message(observation))
        return self.net(self.inputs(observation, partner_embedding, policy_id.ndim), policy_id)


CRITIC_INPUTS = ("joint", "own")


class PopulationCritic(nn.Module):
    """Value per agent from own observation ⊕ partner's observation (``joint``) ⊕ partner embedding.

    ``joint``: both agents' views together are the global state, ordered from the valued agent's side,
    so one critic per policy serves either slot (MAPPO's centralised critic). ``own``: the agent's own
    observation only, for envs whose observation already shows the whole game (Pommerman's does);
    it halves the critic's input and lets a batch hold the learner's slot alone.
    """

    def __init__(self, num_policies, observation_dim, embedding_dim, num_cells, obs_scale, critic_input="joint",
                 features=None, matmul_dtype=torch.float32):
        super().__init__()
        if critic_input not in CRITIC_INPUTS:
            raise ValueError(f"critic_input={critic_input!r}; allowed: {CRITIC_INPUTS}")
        self.joint = critic_input == "joint"
        self.register_buffer("obs_scale", torch.as_tensor(obs_scale, dtype=torch.float32))  # [] or [D]
        self.features = features
        self.net = StackedMLP(num_policies, (1 + self.joint) * observation_dim + embedding_dim, 1, num_cells,
                              matmul_dtype=matmul_dtype)

    def inputs(self, observation, partner_embedding, agent_dims: int) -> torch.Tensor:
        """The network's input rows ``[*agent_dims, F]`` (the agent dim is the last of ``agent_dims``)."""
        features = read_features(observation, self.features, agent_dims)
        if not self.joint:
            return scaled_with_embedding(features, self.obs_scale, partner_embedding, self.net.matmul_dtype)
        obs = scaled(features, self.obs_scale, self.net.matmul_dtype)  # the agent dim is -2: [..., 2, D]
        return torch.cat([obs, obs.flip(-2), partner_embedding.to(obs.dtype)], -1)

    def row_inputs(self, observation, partner_observation, partner_embedding) -> torch.Tensor:
        """The input of rows ``[N, ...]`` given apart: own observation, the partner's (read if ``joint``), embedding."""
        if not self.joint:
            return scaled_with_embedding(read_features(observation, self.features, 1), self.obs_scale,
                                         partner_embedding, self.net.matmul_dtype)
        obs = scaled(read_features(observation, self.features, 1), self.obs_scale, self.net.matmul_dtype)
        partner = scaled(read_features(partner_observation, self.features, 1), self.obs_scale, self.net.matmul_dtype)
        return torch.cat([obs, partner, partner_embedding.to(obs.dtype)], -1)

    def input_is_actor_input(self, actor: PopulationActor) -> bool:
        """Whether this critic reads exactly the actor's input rows (own observation, same features and scale)."""
        return (not self.joint and self.features is actor.features and self.net.matmul_dtype == actor.net.matmul_dtype
                and torch.equal(self.obs_scale, actor.obs_scale))

    def forward(self, observation, partner_embedding, policy_id):
        return self.net(self.inputs(observation, partner_embedding, policy_id.ndim), policy_id)


def random_derangement(n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """A uniformly random permutation of ``range(n)`` with no fixed point (rejection sampling)."""
    if n < 2:
        raise ValueError(f"a derangement needs at least 2 elements, got n={n}")
    while True:  # accepted with probability ~1/e, so ~2.7 draws on average
        perm = torch.randperm(n, generator=generator)
        if not (perm == torch.arange(n)).any():
            return perm


def block_assignment(num_envs: int, partner_of: torch.Tensor) -> torch.Tensor:
    """``policy_id [num_envs, 2]``: block ``b`` of the envs has policies ``(b, partner_of[b])``."""
    num_policies = partner_of.numel()
    if num_envs % num_policies:
        raise ValueError(f"num_envs={num_envs} must be a multiple of the population size {num_policies}")
    block = torch.arange(num_envs) // (num_envs // num_policies)
    return torch.stack([block, partner_of[block]], -1)


class PartnerConditioning(TensorDictModuleBase):
    """Writes each agent's policy id, partner id, partner embedding (tangent, detached) and learner flag.

    Holds the current pairing and the embedding table ``[A, d]`` as buffers, so collector workers
    receive them with the weights (``update_policy_weights_``). With ``scripted_opponent`` slot 1 of
    every env is played by a fixed scripted agent (Pommerman's SimpleAgent): slot 0 is policy ``b`` in
    block ``b``, its partner is the extra table row ``A`` (kept at the origin: one fixed opponent has
    nothing to tell apart), and slot 1 is flagged as no learner.
    """

    def __init__(self, num_envs: int, num_policies: int, embedding_dim: int, scripted_opponent: bool = False):
        super().__init__()
        self.in_keys = []
        self.out_keys = [POLICY_ID, PARTNER_ID, PARTNER_EMBEDDING, LEARNER]
        self.num_policies, self.scripted_opponent = num_policies, scripted_opponent
        self.register_buffer("pairing", torch.zeros(num_envs, 2, dtype=torch.long))
        self.register_buffer("partners", torch.zeros(num_envs, 2, dtype=torch.long))
        self.register_buffer("embedding_table", torch.zeros(num_policies + scripted_opponent, embedding_dim))
        # not in the state dict: a constant of the mode
        self.register_buffer("learner", torch.tensor([True, not scripted_opponent]), persistent=False)
        self.repair(torch.roll(torch.arange(num_policies), 1))

    def resized(self, num_envs: int) -> "PartnerConditioning":
        """A copy for ``num_envs`` envs with the same embedding table (e.g. for test episodes)."""
        other = PartnerConditioning(num_envs, self.num_policies, self.embedding_table.shape[1], self.scripted_opponent)
        other.embedding_table.copy_(self.embedding_table)
        return other.to(self.embedding_table.device)

    def repair(self, partner_of: torch.Tensor) -> None:
        """Pair block ``b`` with policy ``partner_of[b]`` (ignored against a scripted opponent)."""
        pairing = block_assignment(self.pairing.shape[0], partner_of)
        if self.scripted_opponent:
            block = pairing[:, :1]
            pairing = torch.cat([block, block], -1)  # slot 1's actor output is overwritten by the script
            partners = torch.cat([torch.full_like(block, self.num_policies), block], -1)
        else:
            partners = pairing.flip(-1)
        self.pairing.copy_(pairing)
        self.partners.copy_(partners)

    def set_embeddings(self, tangent: torch.Tensor) -> None:
        """The population's embeddings ``[A, d]`` in tangent coordinates."""
        if not torch.isfinite(tangent).all():
            raise NonFiniteError("non-finite policy embedding; refusing to condition the population on it")
        self.embedding_table[: self.num_policies].copy_(tangent.detach())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape, num_envs = tensordict.batch_size, self.pairing.shape[0]
        if shape[:1] != (num_envs,):
            raise ValueError(f"expected the batch to start with the {num_envs} envs, got batch_size {tuple(shape)}")
        view = (num_envs, *[1] * (len(shape) - 1), 2)
        partner_id = self.partners.view(view).expand(*shape, 2).clone()
        tensordict.set(POLICY_ID, self.pairing.view(view).expand(*shape, 2).clone())
        tensordict.set(PARTNER_ID, partner_id)
        tensordict.set(PARTNER_EMBEDDING, self.embedding_table[partner_id])
        tensordict.set(LEARNER, self.learner.expand(*shape, 2).clone())
        return tensordict


class CollectionActor(TensorDictModuleBase):
    """:attr:`Population.actor` as the collector runs it, without the distribution machinery.

    The same logits, a draw from the same probabilities (``Categorical``'s; the mode outside a ``RANDOM``
    exploration context, as ``ProbabilisticActor``'s default) and the same log-probability
    (``Categorical.log_prob``), so PPO's recomputation through :attr:`Population.actor` gives a first-epoch
    ratio of exactly 1. A non-finite observation raises :class:`NonFiniteError`; it is looked for
    in the logits (a few numbers per row: NaN/inf anywhere in a row's input reaches them) and only then in
    the observation, to name it.
    """

    def __init__(self, actor: PopulationActor):
        super().__init__()
        self.actor = actor
        self.in_keys = [(AGENTS, "observation"), PARTNER_EMBEDDING, POLICY_ID]
        self.out_keys = [(AGENTS, "action"), (AGENTS, "action_log_prob")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get((AGENTS, "observation"))
        policy_id = tensordict.get(POLICY_ID)
        x = self.actor.inputs(observation, tensordict.get(PARTNER_EMBEDDING), policy_id.ndim)
        logits = self.actor.net(x, policy_id)
        if not torch.isfinite(logits).all():
            if observation.is_floating_point() and not torch.isfinite(observation).all():
                raise NonFiniteError(non_finite_message(observation))
            raise NonFiniteError("the policy's logits are NaN/inf on a finite observation (its weights?)")
        log_pmf = logits - logits.logsumexp(-1, keepdim=True)  # Categorical's normalised logits
        probs = torch.softmax(log_pmf, -1)  # Categorical.probs
        if interaction_type() is InteractionType.RANDOM:
            # inverse CDF, ~6x cheaper than torch.multinomial on [N, 6]; u < the total, so the draw always
            # lands on an action of positive probability
            cdf = probs.cumsum(-1)
            u = torch.rand(cdf.shape[:-1] + (1,), dtype=cdf.dtype, device=cdf.device) * cdf[..., -1:]
            action = (cdf <= u).sum(-1)
        else:
            action = probs.argmax(-1)
        tensordict.set((AGENTS, "action"), action)
        tensordict.set((AGENTS, "action_log_prob"), log_pmf.gather(-1, action.unsqueeze(-1)).squeeze(-1))
        return tensordict


class Population(nn.Module):
    """A policies for a 2-agent group: the stacked actor and critic as TorchRL modules.

    ``actor`` (a ``ProbabilisticActor``) and ``critic`` read the recorded ``policy_id`` and
    ``partner_embedding`` keys, so PPO recomputes exactly what was collected; ``collection_policy``
    puts ``conditioning`` in front to write those keys from the live pairing and table, and a
    ``scripted_opponent`` module (writing slot 1's action) behind.
    """

    def __init__(
        self,
        num_policies: int,
        num_envs: int,
        observation_dim: int,
        num_actions: int,
        embedding_dim: int,
        actor_cells=(64, 64),
        critic_cells=(64, 64),
        obs_scale: float = 1.0,
        action_spec=None,
        scripted_opponent: nn.Module | None = None,
        critic_input: str = "joint",
        features: nn.Module | None = None,
        matmul_dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        if num_policies < 2:
            raise ValueError(f"population size must be at least 2, got {num_policies}")
        self.num_policies = num_policies
        obs_key = (AGENTS, "observation")
        self.conditioning = PartnerConditioning(num_envs, num_policies, embedding_dim, scripted_opponent is not None)
        self.scripted_opponent = scripted_opponent
        actor_module = TensorDictModule(
            PopulationActor(num_policies, observation_dim, embedding_dim, num_actions, actor_cells, obs_scale, features,
                            matmul_dtype),
            in_keys=[obs_key, PARTNER_EMBEDDING, POLICY_ID],
            out_keys=[(AGENTS, "logits")],
        )
        self.actor = ProbabilisticActor(
            actor_module,
            in_keys={"logits": (AGENTS, "logits")},
            out_keys=[(AGENTS, "action")],
            distribution_class=Categorical,
            return_log_prob=True,
            spec=action_spec,
        )
        self.critic = TensorDictModule(
            PopulationCritic(num_policies, observation_dim, embedding_dim, critic_cells, obs_scale, critic_input,
                             features, matmul_dtype),
            in_keys=[obs_key, PARTNER_EMBEDDING, POLICY_ID],
            out_keys=[(AGENTS, "state_value")],
        )

    def initialise_from_seeds(self, seeds) -> None:
        """Policies drawn in ``len(seeds)`` equal consecutive groups, group ``g`` from ``seeds[g]`` alone (appendix
        B.3: 10 agents from 5 seeds, 2 per seed); within a group the policies are drawn one after the other, so they
        differ. A group's initial weights do not depend on the population size or on the other seeds."""
        seeds = [int(s) for s in seeds]
        if not seeds or self.num_policies % len(seeds):
            raise ValueError(f"init_seeds={seeds} must be a non-empty list whose length divides the population "
                             f"({self.num_policies})")
        per_group = self.num_policies // len(seeds)
        stacks = [m for m in self.modules() if isinstance(m, StackedMLP)]
        for g, seed in enumerate(seeds):
            generator = torch.Generator().manual_seed(seed)
            for index in range(g * per_group, (g + 1) * per_group):
                for stack in stacks:
                    stack.reset_member(index, generator)

    def collection_policy(self, conditioning: PartnerConditioning | None = None, before=(), after=(),
                          last=()) -> TensorDictSequential:
        """Conditioning (``self.conditioning`` by default), ``before`` (e.g. an online encoder writing the
        embedding), the actor, ``after`` (e.g. a module recording the action for the next step), then any
        scripted opponent in slot 1, then ``last`` (a method's step stream: it sees every slot's action)."""
        # a fresh sampler around the shared actor network: its parameters are the collection policy's (workers
        # receive them), while the population's state dict keeps only self.actor's
        sampler = CollectionActor(self.actor.module[0].module)
        modules = [conditioning if conditioning is not None else self.conditioning, *before, sampler, *after]
        if self.scripted_opponent is not None:
            modules.append(self.scripted_opponent)
        return TensorDictSequential(*modules, *last)
