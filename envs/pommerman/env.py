"""PommermanEnv: E OneVsOne games as one batched TorchRL environment (keys as in DESIGN.md)."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from . import constants as C
from .board_generator import BoardPool
from .forward_model import step as forward_step
from .observations import FEATURIZED_DIM, PLANES, SCALARS, SHARED_DIM, STATE_DIM, featurized, global_state, planes
from .state import DEFAULT_BOMB_SLOTS, initial_state

OBSERVATION_KINDS = ("featurized", "planes")


class PommermanEnv(EnvBase):
    """Batched two-player 8x8 Pommerman (OneVsOne-v0 rules, spec §1-5).

    Keys: ("agents","observation") [E,2,900] (``observation="featurized"``) or [E,2,14,8,8] plus
    ("agents","scalars") [E,2,4] (``observation="planes"``); ("agents","action") [E,2] Categorical(6);
    ("agents","reward") [E,2,1]; "state" [E,905]; root "done", "terminated" (at most one agent alive) and
    "truncated" (``max_steps`` reached with both alive; the reference still pays [-1,-1] then).
    The raw game state of every env is ``env.game_state`` (the layout of ``envs.pommerman.state``).
    """

    batch_locked = True

    def __init__(self, num_envs: int = 1, *, device="cpu", seed: int | None = None, max_steps: int = C.MAX_STEPS,
                 observation: str = "featurized"):
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if observation not in OBSERVATION_KINDS:
            raise ValueError(f"observation={observation!r}; allowed: {OBSERVATION_KINDS}")
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs, self.max_steps, self.observation = num_envs, max_steps, observation
        A = C.NUM_AGENTS
        if observation == "featurized":
            agent_obs = Composite(observation=Unbounded(shape=(A, FEATURIZED_DIM)), shape=(A,))
        else:
            agent_obs = Composite(
                observation=Unbounded(shape=(A, len(PLANES), C.BOARD_SIZE, C.BOARD_SIZE)),
                scalars=Unbounded(shape=(A, len(SCALARS))), shape=(A,))
        self.full_observation_spec_unbatched = Composite(agents=agent_obs, state=Unbounded(shape=(STATE_DIM,)))
        self.full_action_spec_unbatched = Composite(
            agents=Composite(action=Categorical(n=C.NUM_ACTIONS, shape=(A,)), shape=(A,)))
        self.full_reward_spec_unbatched = Composite(agents=Composite(reward=Unbounded(shape=(A, 1)), shape=(A,)))
        self.full_done_spec_unbatched = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool))
        self.group_map = {"agents": [f"agent_{i}" for i in range(A)]}
        self.rng = torch.Generator(device=self.device)
        self._boards = BoardPool(self.rng, self.device, size=max(num_envs, 256))
        self._set_seed(seed)
        self.game_state = initial_state(*self._boards.draw(num_envs), DEFAULT_BOMB_SLOTS)

    def _set_seed(self, seed: int | None) -> None:
        self.rng.manual_seed(int(torch.seed() if seed is None else seed))
        self._boards = BoardPool(self.rng, self.device, size=self._boards.size)  # drop boards drawn before

    def _observations(self, state) -> tuple[dict, torch.Tensor]:
        """(the ("agents", ...) tensors, the critic state) of every game in ``state``."""
        critic_state = global_state(state, self.max_steps)
        shared = critic_state[:, :SHARED_DIM]  # the planes both agents see, computed once
        if self.observation == "featurized":
            agents = {"observation": featurized(state, self.max_steps, shared)}
        else:
            grid, scalars = planes(state, self.max_steps, shared)
            agents = {"observation": grid, "scalars": scalars}
        return agents, critic_state

    def _wrap(self, agents: dict, critic_state: torch.Tensor) -> TensorDict:
        group = TensorDict(agents, (*self.batch_size, C.NUM_AGENTS), device=self.device)
        return TensorDict({"agents": group, "state": critic_state}, self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDict:
        if tensordict is not None and "_reset" in tensordict.keys():
            where = tensordict.get("_reset").reshape(self.batch_size)
        else:
            where = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        idx = where.nonzero(as_tuple=True)[0]
        agents, critic_state = self._fresh_games(idx)
        if len(idx) < self.num_envs:
            # EnvBase.reset keeps the rows that are not reset, so only the fresh games are observed
            agents = {k: self._scatter_rows(v, idx) for k, v in agents.items()}
            critic_state = self._scatter_rows(critic_state, idx)
        out = self._wrap(agents, critic_state)
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _fresh_games(self, idx: torch.Tensor) -> tuple[dict, torch.Tensor]:
        """Start new games in the rows ``idx``; returns their observations (rows in ``idx`` order)."""
        fresh = initial_state(*self._boards.draw(len(idx)), self.game_state["bomb_life"].shape[1])
        if len(idx) == self.num_envs:
            self.game_state = fresh
        else:
            self.game_state[idx] = fresh
        return self._observations(fresh)

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """EnvBase.maybe_reset with the same result, computed only for the rows that are done.

        EnvBase merges a partial reset with a whole-batch ``TensorDict.where`` (observations, state and every other
        entry, about 20 ms a step at batch 4096); here each entry is copied once and only the reset rows are
        rewritten: fresh observations, False done flags, zeros for any other entry (as ``where(..., pad=0)`` does).
        The copy keeps the step's "next" entries, which share tensors with ``tensordict``, untouched.
        """
        done = tensordict.get("done", None)
        leaves = list(tensordict.items(True, True))
        if (done is None or "_reset" in tensordict.keys() or tensordict.batch_size != self.batch_size
                or not all(isinstance(v, torch.Tensor) for _, v in leaves)):
            return super().maybe_reset(tensordict)
        rows = done.reshape(self.batch_size).nonzero(as_tuple=True)[0]
        if len(rows) == 0:
            return tensordict
        if len(rows) == self.num_envs:
            return super().maybe_reset(tensordict)
        agents, critic_state = self._fresh_games(rows)
        fresh = {("agents", k): v for k, v in agents.items()}
        fresh["state"] = critic_state
        out = tensordict.clone(recurse=False)
        for key, value in leaves:
            value = value.clone()
            value[rows] = fresh.get(key, 0)
            out.set(key, value)
        return out

    def _scatter_rows(self, rows: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        full = rows.new_empty((self.num_envs, *rows.shape[1:]))
        full[idx] = rows
        return full

    def _check_action(self, action: torch.Tensor) -> torch.Tensor:
        expected = (*self.batch_size, C.NUM_AGENTS)
        if not isinstance(action, torch.Tensor) or tuple(action.shape) != expected:
            shape = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise ValueError(f"('agents','action') must have shape {expected}, got {shape}")
        if action.dtype.is_floating_point or action.dtype.is_complex or action.dtype == torch.bool:
            raise TypeError(f"('agents','action') must be an integer tensor (int64), got {action.dtype}")
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= C.NUM_ACTIONS):
            bad = action[(action < 0) | (action >= C.NUM_ACTIONS)][0].item()
            raise ValueError(f"action {bad} out of range; allowed: 0..{C.NUM_ACTIONS - 1} {C.ACTION_NAMES}")
        return action.long()

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        action = self._check_action(tensordict.get(("agents", "action")))
        state, rewards, done, _ = forward_step(self.game_state, action, self.max_steps)
        self.game_state = state
        out = self._wrap(*self._observations(state))
        terminated = (state["alive"].long().sum(1) <= 1)[:, None]
        out["agents", "reward"] = rewards.to(torch.float32)[..., None]
        out["done"] = done[:, None]
        out["terminated"] = terminated
        out["truncated"] = done[:, None] & ~terminated
        return out
