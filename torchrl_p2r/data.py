"""Per-policy trajectories cut from collector batches, and the buffer the representation loss reads.

A collector batch ``[E, T]`` holds, for every env, both agents' steps. Each agent's steps are cut into
segments of ``segment_len`` steps; a segment's ``trajectory`` row is the acting agent's observation ⊕
one-hot action (what the encoder models), and ``trajectory_mask`` marks the steps of the episode the
segment starts in, so a segment never spans an episode boundary. The pairing gives every policy the
same number of segments per batch, so they are stored policy-major: one buffer item holds one segment
of every policy, ``[A, segment_len, F]``, and a sample of K items is K trajectories per policy.

The buffer keeps segments raw (the env's observation dtype, e.g. Pommerman's bytes, and action indices) and
builds the float ``trajectory`` rows only for what a step samples: a Pommerman batch's segments are ~4x
smaller that way, and most of them are overwritten before any update reads them.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from torchrl_p2r.population import LEARNER, POLICY_ID

TRAJ_IDS = ("collector", "traj_ids")


def agent_segments(batch: TensorDictBase, segment_len: int, num_actions: int,
                   obs_scale: torch.Tensor | float = 1.0, with_partner: bool = False) -> TensorDict:
    """``[E, T]`` collector batch → segments ``[E * 2 * T // segment_len]`` with trajectory, mask, policy_id.
    Observations are cast to float32 and multiplied by ``obs_scale`` (the env's per-feature scale).
    ``with_partner``: each segment also holds ``partner_trajectory``, the other slot's own observation ⊕
    action over the same steps (what a method reading the controlled agent's side needs)."""
    return trajectory_features(raw_segments(batch, segment_len, with_partner), num_actions, obs_scale)


def raw_segments(batch: TensorDictBase, segment_len: int, with_partner: bool = False) -> TensorDict:
    """As :func:`agent_segments`, with ``observation`` (the env's dtype) and ``action`` (indices) in place of the
    float ``trajectory`` rows (``partner_observation`` / ``partner_action`` with ``with_partner``)."""
    num_envs, steps = batch.batch_size
    if steps % segment_len:
        raise ValueError(f"steps per env in a batch ({steps}) must be a multiple of segment_len={segment_len}")
    obs = batch.get(("agents", "observation")).flatten(3).transpose(1, 2)  # [E, 2, T, D]
    action = batch.get(("agents", "action")).transpose(1, 2)  # [E, 2, T]
    if TRAJ_IDS not in batch.keys(True):
        raise KeyError(f"collector batch lacks {TRAJ_IDS}; it is needed to cut segments at episode boundaries")
    traj = batch.get(TRAJ_IDS)[:, None].expand(-1, 2, -1)  # [E, 2, T]
    policy_id = batch.get(POLICY_ID)[:, 0]  # [E, 2]: fixed within a batch
    learner = batch.get(LEARNER)[:, 0] if LEARNER in batch.keys(True) else torch.ones_like(policy_id, dtype=torch.bool)
    n_seg = steps // segment_len
    keep = learner[:, :, None].expand(-1, -1, n_seg).flatten()  # a scripted slot is no policy of ours
    kept = None if keep.all() else keep.nonzero().squeeze(1)

    def kept_rows(x: torch.Tensor) -> torch.Tensor:  # [segments, ...] -> the kept ones (row copies: faster than x[keep])
        return x if kept is None else x.index_select(0, kept)

    def cut(x: torch.Tensor) -> torch.Tensor:  # [E, 2, T, ...] -> the kept [segments, segment_len, ...]
        return kept_rows(x.reshape(num_envs * 2 * n_seg, segment_len, *x.shape[3:]))

    traj = traj.reshape(num_envs, 2, n_seg, segment_len)
    mask = traj == traj[..., :1]
    segments = TensorDict(
        {
            "observation": cut(obs),
            "action": cut(action),
            "trajectory_mask": kept_rows(mask.flatten(0, 2)),
            "policy_id": kept_rows(policy_id[:, :, None].expand(-1, -1, n_seg).flatten()),
        },
        batch_size=[num_envs * 2 * n_seg if kept is None else kept.numel()],
    )
    if with_partner:
        segments.set("partner_observation", cut(obs.flip(1)))
        segments.set("partner_action", cut(action.flip(1)))
    return segments


def trajectory_features(segments: TensorDictBase, num_actions: int, obs_scale: torch.Tensor | float = 1.0) -> TensorDict:
    """Raw segments → the encoders' input: ``trajectory`` = float32 observation × ``obs_scale`` ⊕ one-hot action
    (and ``partner_trajectory`` likewise), zero at the masked steps, with the mask and policy ids as they are.
    The encoders zero masked steps themselves; rows that are zero there already spare them a copy per sample."""
    out = segments.exclude("observation", "action", "partner_observation", "partner_action")
    masked = ~segments.get("trajectory_mask").unsqueeze(-1)
    for prefix in ("", "partner_"):
        if f"{prefix}observation" not in segments.keys():
            continue
        obs, action = segments.get(f"{prefix}observation"), segments.get(f"{prefix}action").long()
        dim = obs.shape[-1]
        rows = torch.zeros(*obs.shape[:-1], dim + num_actions, device=obs.device)  # in place: no float copy of obs to cat
        rows[..., :dim] = obs
        rows[..., :dim].mul_(obs_scale)
        rows[..., dim:].scatter_(-1, action.unsqueeze(-1), 1.0)
        out.set(f"{prefix}trajectory", rows.masked_fill_(masked, 0.0))
    return out


def by_policy(segments: TensorDict, num_policies: int) -> TensorDict:
    """Segments regrouped policy-major, ``[m, A]``: item ``i`` holds the ``i``-th segment of every policy."""
    counts = torch.bincount(segments["policy_id"], minlength=num_policies)
    if (counts != counts[0]).any():
        raise ValueError(f"segments per policy must be equal to stack them, got counts {counts.tolist()}")
    order = torch.argsort(segments["policy_id"], stable=True)
    ordered = segments.apply(lambda x: x.index_select(0, order), batch_size=segments.batch_size)  # faster than [order]
    return ordered.reshape(num_policies, -1).transpose(0, 1)


class RepresentationBuffer:
    """Latest trajectories of every policy, for the representation loss (Algorithm 1, buffers B_α).

    A TorchRL replay buffer of policy-major items ``[A, segment_len, F]`` that keeps the newest
    ``capacity`` items (round-robin writes) and is cleared after every representation step.
    """

    def __init__(self, num_policies: int, capacity: int, segment_len: int, num_actions: int, generator=None,
                 obs_scale: torch.Tensor | float = 1.0, with_partner: bool = False):
        self.num_policies, self.segment_len, self.num_actions = num_policies, segment_len, num_actions
        self.obs_scale, self.with_partner = obs_scale, with_partner
        self.generator = generator
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=RandomSampler())
        self._rows = None  # every held item as encoder rows, built at the first sample after a write

    def __len__(self) -> int:
        return len(self.buffer)

    @property
    def capacity(self) -> int:
        return self.buffer._storage.max_size

    def items_in(self, batch: TensorDictBase) -> int:
        """How many items ``extend(batch)`` would add (segments per policy), without cutting them."""
        slots = batch.get(LEARNER)[:, 0].sum() if LEARNER in batch.keys(True) else 2 * batch.shape[0]
        return int(slots) * (batch.shape[1] // self.segment_len) // self.num_policies

    def extend(self, batch: TensorDictBase) -> None:
        """Add the segments of a ``[E, T]`` collector batch (the oldest items make room when full)."""
        items = by_policy(raw_segments(batch, self.segment_len, self.with_partner), self.num_policies)
        if items.shape[0] > self.capacity:  # the older ones would be overwritten by this same write
            items = items[-self.capacity:]
        self.buffer.extend(items)
        self._rows = None

    def sample(self, k: int) -> TensorDict:
        """``[A, k]`` trajectories: k distinct recent segments per policy (all of them if fewer are held)."""
        n = len(self.buffer)
        if n == 0:
            raise RuntimeError("representation buffer is empty; extend it with a collector batch first")
        index = torch.randperm(n, generator=self.generator)[:k]
        if self._rows is None:  # once per update's samples: the rows of all n items cost less than those of each sample
            # policy-major, [A, n], built from a view of the held items (a write to the buffer drops the rows): a
            # sample is then one contiguous gather along dim 1, which the encoders read without another copy
            items = self.buffer.storage[:n].transpose(0, 1)
            # a checkpoint written before segments were kept raw holds the rows themselves
            self._rows = (items.contiguous() if "trajectory" in items.keys()
                          else trajectory_features(items, self.num_actions, self.obs_scale))
        return self._rows.apply(lambda x: x.index_select(1, index), batch_size=[self.num_policies, len(index)])

    def clear(self) -> None:
        self.buffer.empty()
        self._rows = None

    def state_dict(self) -> dict:
        """The held segments and the write cursor: a resumed run samples exactly what it would have."""
        return self.buffer.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.buffer.load_state_dict(state)
        self._rows = None
