"""The table route (P2R, AMF, CARL): buffered trajectories of every policy, a loss stepped every so many
frames, then each policy's embedding recomputed from fresh trajectories and the buffer cleared (appendix A.1).

The interval between representation updates is counted in env frames, so a change of batch shape keeps
its meaning: it starts at ``interval_start_frames`` and grows by ``interval_growth`` up to
``interval_max_frames`` (short first, while the policies change fast, longer later).
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_p2r.config import ConfigError
from torchrl_p2r.data import RepresentationBuffer, by_policy, agent_segments
from torchrl_p2r.methods.base import MethodContext, RepresentationMethod
from torchrl_p2r.optim import load_optimizer_state
from torchrl_p2r.population import NonFiniteError


class FrameSchedule:
    """Frame counts at which the representation is updated: intervals start short and grow."""

    def __init__(self, start: int, growth: float, maximum: int):
        if not (isinstance(start, int) and start > 0 and isinstance(maximum, int) and maximum >= start and growth >= 1):
            raise ConfigError(f"representation interval: need 0 < interval_start_frames={start!r} <= "
                              f"interval_max_frames={maximum!r} and interval_growth={growth!r} >= 1")
        self.interval, self.growth, self.maximum = start, growth, maximum
        self.next_update = start

    def due(self, frames: int) -> bool:
        if frames < self.next_update:
            return False
        self.interval = min(self.maximum, int(round(self.interval * self.growth)))
        self.next_update = frames + self.interval
        return True

    def state_dict(self) -> dict:
        return {"interval": self.interval, "next_update": self.next_update}

    def load_state_dict(self, state: dict) -> None:
        self.interval, self.next_update = int(state["interval"]), int(state["next_update"])


class PeriodicMethod(RepresentationMethod):
    """Base of the table-route methods. Subclasses build ``self.optimizer`` and implement ``loss``,
    ``embed`` (trajectories ``[A, K]`` → per-trajectory embeddings ``[A, K, d]``), ``table`` (those
    embeddings → ``[A, d]`` as the policy reads them) and ``cluster_ratio``.

    ``options`` is the method's config section (``cfg.p2r``, ``cfg.amf``, ...) with ``segment_len``,
    ``trajectories``, ``steps``, ``buffer_capacity`` and the interval knobs.
    """

    route = "table"
    with_partner = False  # whether a segment also carries the partner's own trajectory (CARL's f_w input)

    def __init__(self, context: MethodContext, options):
        super().__init__(context)
        cfg, task = context.cfg, context.task
        self.options = options
        self.segment_len = options.segment_len
        if cfg.steps_per_batch % self.segment_len:
            raise ConfigError(f"steps_per_batch={cfg.steps_per_batch} must be a multiple of the segment length "
                              f"{self.segment_len} ({type(self).__name__})")
        if options.trajectories < 2:
            raise ConfigError(f"trajectories={options.trajectories!r} must be >= 2: the losses compare trajectories "
                              "of one policy with each other")
        self.feature_dim = task.observation_dim + task.num_actions
        self.frames_per_batch = cfg.num_envs * cfg.steps_per_batch
        self.buffer = RepresentationBuffer(context.num_policies, options.buffer_capacity, self.segment_len,
                                           task.num_actions, context.generator, task.observation_scale,
                                           with_partner=self.with_partner)
        self.schedule = FrameSchedule(options.interval_start_frames, options.interval_growth,
                                      options.interval_max_frames)
        self.optimizer = None  # built by the subclass once its parameters exist

    # ----- what subclasses define ---------------------------------------------------------------------
    def loss(self, trajectories: TensorDictBase) -> tuple[torch.Tensor, dict]:
        raise NotImplementedError

    def embed(self, trajectories: TensorDictBase) -> torch.Tensor:
        raise NotImplementedError

    def table(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def cluster_ratio(self, z: torch.Tensor, labels: torch.Tensor) -> float:
        raise NotImplementedError

    def clip_grad(self) -> None:
        """Hook for a gradient-norm clip before each step (none by default)."""

    def step(self, trajectories: TensorDictBase, when: str) -> tuple[torch.Tensor, dict]:
        """One optimiser step of the loss on ``[A, K]`` trajectories; a non-finite loss is refused, naming ``when``."""
        loss, parts = self.loss(trajectories)
        if not torch.isfinite(loss):
            raise NonFiniteError(f"{when}: the representation loss is {loss.item()}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.clip_grad()
        self.optimizer.step()
        return loss.detach(), parts

    # ----- the route ----------------------------------------------------------------------------------
    def will_be_read(self, batch: TensorDictBase, frames: int) -> bool:
        """Whether any of this batch's segments is still held when the next update samples: with ``later``
        batches (this one's successors up to the due one) adding ``later x items`` >= capacity, none is."""
        if frames >= self.schedule.next_update:
            return True
        later = -(-(self.schedule.next_update - frames) // self.frames_per_batch)
        return later * self.buffer.items_in(batch) < self.buffer.capacity

    def update(self, batch: TensorDictBase, iteration: int, frames: int):
        if self.will_be_read(batch, frames):  # cutting a batch that would be overwritten unread is wasted work
            self.buffer.extend(batch)
        if not self.schedule.due(frames):
            return {}, None
        stats = {}
        for _ in range(self.options.steps):
            loss, parts = self.step(self.buffer.sample(self.options.trajectories), f"iteration {iteration}")
            stats["repr/loss"] = loss.item()
            stats.update({f"repr/{k}": float(v) for k, v in parts.items()})
        with torch.no_grad():
            z = self.embed(self.buffer.sample(self.options.trajectories))
            table = self.table(z)
        if not torch.isfinite(table).all():
            raise NonFiniteError(f"iteration {iteration}: non-finite policy embedding; refusing to condition on it")
        self.buffer.clear()
        stats.update(embedding_stats(table))
        return stats, table

    @torch.no_grad()
    def evaluate(self, batch: TensorDictBase) -> dict:
        """One trajectory per test episode (the whole episode), grouped by policy: ``[A, K, d]``."""
        horizon = batch.shape[1]
        segments = agent_segments(batch, horizon, self.context.task.num_actions, self.context.task.observation_scale,
                                  with_partner=self.with_partner)
        z = self.embed(by_policy(segments, self.context.num_policies).transpose(0, 1))
        labels = torch.arange(z.shape[0])[:, None].expand(z.shape[:2])
        return {"embedding": z, "policy_id": labels}

    def get_extra_state(self):
        return {"optimizer": self.optimizer.state_dict(), "schedule": self.schedule.state_dict(),
                "buffer": self.buffer.state_dict()}

    def set_extra_state(self, state) -> None:
        load_optimizer_state(self.optimizer, state["optimizer"])
        self.schedule.load_state_dict(state["schedule"])
        self.buffer.load_state_dict(state["buffer"])


def embedding_stats(table: torch.Tensor) -> dict:
    """What the policies receive: its scale, and whether the embeddings collapsed onto a line.

    ``repr/embedding_norm``: mean norm of the rows; ``repr/embedding_spread``: mean pairwise angle between rows
    (radians; near 0 or π when they lie on a line through the origin); ``repr/embedding_top_sv_share``: the first
    singular direction's share of the rows' squared spread about their mean (1: all on one line).
    """
    table = table.detach().double()
    stats = {"repr/embedding_norm": table.norm(dim=-1).mean().item()}
    if table.shape[0] >= 2 and table.shape[1] >= 2:
        unit = torch.nn.functional.normalize(table, dim=-1)
        cos = (unit @ unit.T).clamp(-1, 1)
        off = ~torch.eye(table.shape[0], dtype=torch.bool)
        stats["repr/embedding_angle"] = torch.arccos(cos[off]).mean().item()
        sv = torch.linalg.svdvals(table - table.mean(0))
        stats["repr/embedding_top_sv_share"] = (sv[0] ** 2 / (sv**2).sum().clamp_min(1e-30)).item()
    return stats
