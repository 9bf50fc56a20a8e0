"""OvercookedEnv: E two-player Overcooked games as one batched TorchRL environment."""
from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .dynamics import RewardParams, step
from .layouts import Layout, get_layout
from .observations import Featurizer, lossless
from .shaping import LinearShapingSchedule, as_schedule
from .state import OvercookedState
from .tables import FEATURIZED_SIZE, LOSSLESS_CHANNELS, NUM_ACTIONS, LayoutTables

OBSERVATIONS = ("featurized", "lossless")


class OvercookedEnv(EnvBase):
    """Two-player Overcooked with the 2019 rules (spec/overcooked.md), ``num_envs`` games stepped together.

    Keys (batch size [E], group "agents" of 2 players):
      ("agents", "observation")   [E, 2, 96] float32 (featurized) or [E, 2, 26, H, W] (lossless), each player's own view;
      ("agents", "action")        [E, 2] int64 in 0..5: up, down, right, left, stay, interact;
      ("agents", "reward")        [E, 2, 1] training reward: team sparse + λ · team shaped (the same for both players);
      ("agents", "sparse_reward") [E, 2, 1] the delivery reward of each player (20 to the one who served);
      ("agents", "shaped_reward") [E, 2, 1] each player's shaped reward, unscaled (3 onion in pot, 3 useful dish
                                  pickup, 5 soup pickup);
      "state"                     [E, S] global state for a centralised critic: player 0's featurized vector (both
                                  blocks and positions), one-hot counter contents, elapsed fraction of the horizon;
      "done", "terminated", "truncated" [E, 1]: the game ends by the horizon only, so done = truncated.
    The shaping coefficient λ follows ``shaping``: a number (constant) or a callable frames -> λ, where frames counts
    env steps taken by this env (E per step). Change it during training with ``set_shaping_coefficient`` or
    ``set_shaping_schedule``. The dynamics have no randomness: a seed changes nothing in the games.
    """

    batch_locked = True

    def __init__(self, layout: str | Layout | list[str] = "cramped_room", num_envs: int = 1, *, device="cpu",
                 seed: int | None = None, horizon: int = 400, observation: str = "featurized",
                 shaping=LinearShapingSchedule(), rewards: RewardParams = RewardParams()):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.layout = get_layout(layout)
        self.tables = LayoutTables(self.layout, self.device)
        self.horizon, self.observation_type, self.rewards = horizon, observation, rewards
        self.shaping_schedule = as_schedule(shaping)
        self.frames = 0
        self.game = OvercookedState.start(self.tables, num_envs)
        self._start = OvercookedState.start(self.tables, num_envs)
        self._featurizer = Featurizer(self.tables, horizon)

        obs_shape = ((2, FEATURIZED_SIZE) if observation == "featurized"
                     else (2, LOSSLESS_CHANNELS, self.layout.height, self.layout.width))
        self.full_observation_spec_unbatched = Composite(
            agents=Composite(observation=Unbounded(shape=obs_shape), shape=(2,)),
            state=Unbounded(shape=(self._featurizer.state_size,)))
        self.full_action_spec_unbatched = Composite(
            agents=Composite(action=Categorical(n=NUM_ACTIONS, shape=(2,), dtype=torch.int64), shape=(2,)))
        self.full_reward_spec_unbatched = Composite(
            agents=Composite(reward=Unbounded(shape=(2, 1)), sparse_reward=Unbounded(shape=(2, 1)),
                             shaped_reward=Unbounded(shape=(2, 1)), shape=(2,)))
        self.full_done_spec_unbatched = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool), terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool))
        if seed is not None:
            self.set_seed(seed)

    # The shaping coefficient -------------------------------------------------------------------------------------
    @property
    def shaping_coefficient(self) -> float:
        """λ now, from the schedule and the frames stepped so far."""
        return float(self.shaping_schedule(self.frames))

    def set_shaping_coefficient(self, value: float) -> None:
        """Fix λ to ``value`` from now on (replaces the schedule)."""
        self.shaping_schedule = as_schedule(float(value))

    def set_shaping_schedule(self, schedule, frames: int | None = None) -> None:
        """Use ``schedule`` (a number or a callable frames -> λ); ``frames`` resets the frame count (e.g. on resume)."""
        self.shaping_schedule = as_schedule(schedule)
        if frames is not None:
            self.frames = int(frames)

    # EnvBase -----------------------------------------------------------------------------------------------------
    def _observe(self) -> dict:
        featurized = self.observation_type == "featurized"
        obs, state = self._featurizer(self.game, with_observation=featurized)
        if not featurized:
            obs = lossless(self.game, self.tables, self.horizon)
        return {"observation": obs, "state": state}

    def _output(self, obs: dict, reward, sparse, shaped, done) -> TensorDict:
        E = self.batch_size[0]
        agents = {"observation": obs["observation"]}
        if reward is not None:
            agents.update(reward=reward, sparse_reward=sparse, shaped_reward=shaped)
        return TensorDict({"agents": TensorDict(agents, [E, 2], device=self.device), "state": obs["state"],
                           "done": done, "terminated": torch.zeros_like(done), "truncated": done.clone()},
                          self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        E = self.batch_size[0]
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        if mask is None:
            self.game = self._start.clone()
        else:
            self.game.assign(mask.reshape(E).to(self.device), self._start)
        done = torch.zeros(E, 1, dtype=torch.bool, device=self.device)
        return self._output(self._observe(), None, None, None, done)

    def _step(self, tensordict: TensorDict) -> TensorDict:
        actions = self._check_actions(tensordict.get(("agents", "action")))
        sparse, shaped = step(self.game, actions, self.tables, self.rewards)
        lam = self.shaping_coefficient
        self.frames += self.batch_size[0]
        team = (sparse.sum(1, keepdim=True) + lam * shaped.sum(1, keepdim=True)).expand(-1, 2)
        done = (self.game.timestep >= self.horizon)[:, None]
        return self._output(self._observe(), team[..., None], sparse[..., None], shaped[..., None], done)

    def _check_actions(self, actions: torch.Tensor) -> torch.Tensor:
        E = self.batch_size[0]
        if actions is None:
            raise KeyError("the input tensordict has no ('agents', 'action') entry")
        if actions.shape != (E, 2):
            raise ValueError(f"('agents', 'action') must have shape ({E}, 2) (num_envs, players), "
                             f"got {tuple(actions.shape)}")
        if actions.dtype != torch.int64:
            raise TypeError(f"('agents', 'action') must be int64 action indices in 0..{NUM_ACTIONS - 1}, "
                            f"got dtype {actions.dtype}")
        lo, hi = actions.aminmax()
        if lo < 0 or hi >= NUM_ACTIONS:
            bad = actions[(actions < 0) | (actions >= NUM_ACTIONS)]
            raise ValueError(f"('agents', 'action') values must be in 0..{NUM_ACTIONS - 1}, got {bad.unique().tolist()}")
        return actions

    def _set_seed(self, seed: int | None) -> None:
        # Nothing to seed: the games are deterministic (fixed start state, deterministic transitions).
        return None

    def __repr__(self) -> str:
        return (f"OvercookedEnv(layout={self.layout.name!r}, num_envs={self.batch_size[0]}, device={self.device}, "
                f"observation={self.observation_type!r}, horizon={self.horizon})")
