"""The loop of Algorithm 1 over a TorchRL collector, shared by the recipe and the benchmarks.

One iteration: collect ``[E, T]`` with the current pairing and embedding table; anneal the shaped
reward into the training reward; add the batch's per-policy trajectories to the representation
buffer; GAE and PPO epochs over a replay buffer; every U iterations (U adaptive: short first, longer
later) step the representation loss on the buffered trajectories, recompute every policy's embedding
and clear the buffer; draw a new derangement; log; checkpoint.

A run lives in one directory: ``config.yaml``, ``checkpoint.pt`` (written atomically, loaded with
``weights_only=True``), the CSV logs under ``logs/``, and at the end ``returns.png`` and
``final_embeddings.pt``/``final_embeddings.json``. Resuming truncates the logs to the checkpointed
iteration, so a run killed at any moment and resumed has every iteration's row exactly once.
"""
from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.record.loggers import get_logger
from tqdm import tqdm

from torchrl_p2r.config import POMMERMAN_SHAPING, validate_config
from torchrl_p2r.data import RepresentationBuffer, agent_segments, by_policy
from torchrl_p2r.encoders.p2r import P2REncoder
from torchrl_p2r.metrics import crpb
from torchrl_p2r.objectives.mappo import PopulationMAPPOLoss
from torchrl_p2r.objectives.p2r import P2RLoss
from torchrl_p2r.optim import riemannian_optimizer
from torchrl_p2r.population import NonFiniteError, Population, random_derangement

CHECKPOINT = "checkpoint.pt"
# what a PPO minibatch needs once advantages are computed
PPO_KEYS = (
    ("agents", "observation"),
    ("agents", "partner_embedding"),
    ("agents", "policy_id"),
    ("agents", "action"),
    ("agents", "action_log_prob"),
    ("agents", "state_value"),
    ("agents", "learner"),
    "advantage",
    "value_target",
)
LOG_NAME = "logs"


@dataclass
class EnvInfo:
    """What the loop needs to know about an env family, beyond its specs."""

    observation_dim: int
    num_actions: int
    horizon: int
    # per-agent parts of the reward; the team's is their sum over agents, shared by both for training
    sparse_reward_key: tuple = ("agents", "sparse_reward")
    shaped_reward_key: tuple | None = ("agents", "shaped_reward")  # None: the env reward is used as is
    cooperative: bool = True  # False: zero-sum, each agent trains on its own reward and is scored by wins
    scripted_opponent: Callable | None = None  # seed -> a module writing slot 1's action (Pommerman's SimpleAgent)
    observation_scale: torch.Tensor | float = 1.0  # per-feature factor that brings the env's observation to ~[0, 1]
    # the game ends at the horizon by its rules (a payoff, not a cut): value estimation does not bootstrap there
    horizon_ends_game: bool = False
    # (batch, cfg) -> the training reward ("next", "agents", "reward"); None: the env's (or Overcooked's shaping)
    training_reward: Callable | None = None
    # model.observation -> a module re-reading the observation for the networks (with its own scale); flat: none
    features: dict = field(default_factory=lambda: {"flat": None})


def check_finite(value: torch.Tensor, what: str, iteration: int) -> None:
    if not torch.isfinite(value).all():
        bad = (~torch.isfinite(value)).sum().item()
        raise NonFiniteError(f"iteration {iteration}: {what} has {bad} NaN/inf value(s); stopping the run")


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class RepresentationSchedule:
    """Iterations at which the representation loss is stepped: intervals start short and grow."""

    def __init__(self, start: int, growth: float, maximum: int):
        self.interval, self.growth, self.maximum = start, growth, maximum
        self.next_update = start

    def due(self, iteration: int) -> bool:
        if iteration < self.next_update:
            return False
        self.interval = min(self.maximum, max(self.interval + 1, int(round(self.interval * self.growth))))
        self.next_update = iteration + self.interval
        return True

    def state_dict(self):
        return {"interval": self.interval, "next_update": self.next_update}

    def load_state_dict(self, state):
        self.interval, self.next_update = state["interval"], state["next_update"]


class EpisodeTracker:
    """Each agent's sparse return over every finished episode, with the two policies that played it."""

    def __init__(self, num_envs: int):
        self.running = torch.zeros(num_envs, 2)

    def update(self, reward: torch.Tensor, done: torch.Tensor, policy_id: torch.Tensor):
        """``reward [E, T, 2]``, ``done [E, T]``, ``policy_id [E, 2]`` → (returns [n, 2], policies [n, 2])."""
        returns, policies = [], []
        for t in range(reward.shape[1]):
            self.running += reward[:, t]
            ended = done[:, t]
            if ended.any():
                returns.append(self.running[ended].clone())
                policies.append(policy_id[ended])
                self.running[ended] = 0
        if not returns:
            return torch.zeros(0, 2), torch.zeros(0, 2, dtype=torch.long)
        return torch.cat(returns), torch.cat(policies)


def per_policy_mean(values: torch.Tensor, policies: torch.Tensor, num_policies: int) -> list[float]:
    """Mean of ``values [n, 2]`` over each policy's agent-episodes (``policies [n, 2]``)."""
    total = torch.zeros(num_policies).index_add_(0, policies.flatten(), values.flatten().float())
    return (total / torch.bincount(policies.flatten(), minlength=num_policies).clamp_min(1)).tolist()


def truncate_logs(log_dir: Path, last_step: int) -> None:
    """Drop CSV rows of iterations after ``last_step``: they were not checkpointed and will be redone."""
    for path in log_dir.rglob("*.csv"):
        rows = [r for r in csv.reader(path.open()) if r and int(float(r[0])) <= last_step]
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows(rows)
        os.replace(tmp, path)


def read_scalar(log_dir: Path, name: str) -> list[tuple[int, float]]:
    path = log_dir / "scalars" / f"{name}.csv"
    if not path.exists():
        return []
    return [(int(float(s)), float(v)) for s, v in csv.reader(path.open()) if s]


class Experiment:
    """Algorithm 1 for one config and one run directory.

    Args:
        cfg: the recipe's config (see ``recipes/config/mappo_p2r.yaml``).
        run_dir: where config, logs, checkpoints and results go.
        make_env: a picklable ``(num_envs, seed) -> EnvBase`` factory.
        env_info: the env family's dimensions and reward keys.
        make_representation: ``() -> (encoder, representation_loss)``, or ``None`` for ``encoder=none``.
    """

    def __init__(
        self,
        cfg: DictConfig,
        run_dir: Path,
        make_env: Callable[..., EnvBase],
        env_info: EnvInfo,
        make_representation: Callable | None,
    ):
        self.cfg, self.run_dir, self.make_env, self.info = cfg, Path(run_dir), make_env, env_info
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Small batched ops dominate: one intra-op thread avoids the thread barriers that stall when
        # the cores are busy (measured 20x slower collection with 2 threads on a loaded 2-core box).
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        workers = max(1, cfg.collector.workers)
        self.envs_per_worker = cfg.num_envs // workers
        self.frames_per_batch = cfg.num_envs * cfg.steps_per_batch
        self.iterations = cfg.frames // self.frames_per_batch

        encoder, repr_loss = make_representation() if make_representation is not None else (None, None)
        embedding_dim = encoder.embedding_dim if encoder is not None else 0
        probe = make_env(num_envs=self.envs_per_worker, seed=cfg.seed)
        features = env_info.features.get(cfg.model.get("observation", "flat"))
        observation_dim = env_info.observation_dim if features is None else features.out_features
        observation_scale = env_info.observation_scale if features is None else features.scale
        self.population = Population(
            cfg.population,
            self.envs_per_worker,
            observation_dim,
            env_info.num_actions,
            embedding_dim,
            actor_cells=tuple(cfg.model.actor_cells),
            critic_cells=tuple(cfg.model.critic_cells),
            obs_scale=cfg.model.obs_scale * observation_scale,
            features=features,
            action_spec=probe.full_action_spec_unbatched[probe.action_key],
            scripted_opponent=env_info.scripted_opponent(seed=cfg.seed) if cfg.opponent == "simple_agent" else None,
            critic_input=cfg.model.get("critic_input", "joint"),
        ).to(cfg.device)
        # Against a scripted opponent slot 1 takes no part in PPO; with an own-observation critic nothing needs
        # its rows either, so GAE and PPO run on slot 0 alone (half the work) instead of masking slot 1.
        self.learner_slot_only = cfg.opponent == "simple_agent" and cfg.model.get("critic_input", "joint") == "own"
        probe.close()
        self.loss = PopulationMAPPOLoss(
            self.population,
            encoder,
            repr_loss,
            clip_epsilon=cfg.ppo.clip_epsilon,
            entropy_coeff=cfg.ppo.entropy_coeff,
            critic_coeff=cfg.ppo.critic_coeff,
            gamma=cfg.ppo.gamma,
            lmbda=cfg.ppo.lmbda,
            curvature=encoder.c if encoder is not None else 1.0,
        ).to(cfg.device)
        self.rl_optimizer = torch.optim.Adam(self.loss.rl_parameters(), lr=cfg.ppo.lr)
        self.repr_optimizer = None
        self.repr_buffer = None
        if encoder is not None:
            self.repr_optimizer = riemannian_optimizer(self.loss.representation_parameters(), lr=cfg.p2r.lr)
            self.repr_buffer = RepresentationBuffer(
                cfg.population, cfg.p2r.buffer_capacity, cfg.p2r.segment_len, env_info.num_actions, self.generator,
                env_info.observation_scale,
            )
        self.schedule = RepresentationSchedule(cfg.p2r.interval_start, cfg.p2r.interval_growth, cfg.p2r.interval_max)
        self.tracker = EpisodeTracker(cfg.num_envs)
        items = self.frames_per_batch // cfg.population
        self.ppo_buffer = TensorDictReplayBuffer(  # one iteration's frames, one epoch = cfg.ppo.minibatches samples
            storage=LazyTensorStorage(items, device=cfg.device),
            sampler=SamplerWithoutReplacement(),
            batch_size=items // cfg.ppo.minibatches,
        )
        self.iteration = 0
        self.elapsed_s = 0.0  # wall time of the iterations done, over every session of the run
        self.log_dir = self.run_dir / LOG_NAME
        if (self.run_dir / CHECKPOINT).exists():
            self._load(self.run_dir / CHECKPOINT)
            truncate_logs(self.log_dir, self.iteration)
        self.logger = self._make_logger()

    # ----- setup -------------------------------------------------------------------------------
    def _make_logger(self):
        if self.cfg.logger == "csv":
            return get_logger("csv", logger_name=str(self.run_dir), experiment_name=LOG_NAME)
        return get_logger(
            "wandb",
            logger_name=str(self.run_dir),
            experiment_name=self.run_dir.name,
            wandb_kwargs={"offline": bool(self.cfg.wandb.offline), "project": self.cfg.wandb.project, "save_dir": str(self.run_dir)},
        )

    def _make_collector(self, total_frames: int):
        cfg = self.cfg
        policy = self.population.collection_policy()
        seed = cfg.seed + 1000 * self.iteration  # fresh episodes after a resume, still reproducible
        kwargs = dict(
            frames_per_batch=self.frames_per_batch,
            total_frames=total_frames,
            device=cfg.device,
            storing_device=cfg.device,
            auto_register_policy_transforms=False,
        )
        if cfg.collector.workers <= 1:
            return Collector(self.make_env(num_envs=self.envs_per_worker, seed=seed), policy, **kwargs)
        env_fns = [partial(self.make_env, num_envs=self.envs_per_worker, seed=seed + w) for w in range(cfg.collector.workers)]
        return Collector(env_fns, policy, num_collectors=cfg.collector.workers, sync=True, **kwargs)

    # ----- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {
            "iteration": self.iteration,
            "elapsed_s": self.elapsed_s,
            "population": self.population.state_dict(),
            "rl_optimizer": self.rl_optimizer.state_dict(),
            "schedule": self.schedule.state_dict(),
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }
        if self.loss.encoder is not None:
            state["encoder"] = self.loss.encoder.state_dict()
            state["representation"] = self.loss.representation.state_dict()
            state["repr_optimizer"] = self.repr_optimizer.state_dict()
            storage = self.repr_buffer.buffer
            state["repr_buffer"] = storage[: len(storage)].to_dict() if len(storage) else None
        return state

    def _load(self, path: Path) -> None:
        state = torch.load(path, weights_only=True, map_location=self.cfg.device)
        saved = state["config"]
        for key in ("env", "layout", "encoder", "population", "num_envs", "steps_per_batch"):
            if saved.get(key) != self.cfg.get(key):
                raise ValueError(
                    f"checkpoint {path} was written with {key}={saved.get(key)!r}, this config has "
                    f"{key}={self.cfg.get(key)!r}; resume with the run's own config"
                )
        self.iteration = state["iteration"]
        self.elapsed_s = state.get("elapsed_s", 0.0)  # absent from checkpoints written before it was logged
        self.population.load_state_dict(state["population"])
        self.rl_optimizer.load_state_dict(state["rl_optimizer"])
        self.schedule.load_state_dict(state["schedule"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        if self.loss.encoder is not None:
            self.loss.encoder.load_state_dict(state["encoder"])
            self.loss.representation.load_state_dict(state["representation"])
            self.repr_optimizer.load_state_dict(state["repr_optimizer"])
            if state["repr_buffer"] is not None:
                items = TensorDict(state["repr_buffer"])
                self.repr_buffer.buffer.extend(items.auto_batch_size_(batch_dims=2))

    def save(self) -> None:
        atomic_save(self.state_dict(), self.run_dir / CHECKPOINT)

    # ----- one iteration -----------------------------------------------------------------------
    def shaping_coefficient(self, frames_done: int) -> float:
        horizon = self.cfg.shaping.horizon_frames
        return max(0.0, 1.0 - frames_done / horizon) if horizon > 0 else 0.0

    def _prepare(self, batch: TensorDictBase, frames_done: int) -> dict:
        it, info = self.iteration, self.info
        check_finite(batch.get(("agents", "observation")), "the observation", it)
        check_finite(batch.get(("next", "agents", "observation")), "the next observation", it)
        agent_reward = batch.get(("next", *info.sparse_reward_key)).squeeze(-1)  # [E, T, 2], before any shaping
        sparse = batch.get(("next", *info.sparse_reward_key)).sum(-2, keepdim=True)  # the team's, [E, T, 1, 1]
        stats = {}
        if info.horizon_ends_game:
            batch.set(("next", "terminated"), batch.get(("next", "done")).clone())
        if info.training_reward is not None:
            reward = info.training_reward(batch, self.cfg)
            stats["train/training_return_per_env_step"] = reward[..., 0, 0].mean().item()
            batch.set(("next", "agents", "reward"), reward)
        if info.cooperative and info.shaped_reward_key is not None:
            shaped = batch.get(("next", *info.shaped_reward_key)).sum(-2, keepdim=True)
            lam = self.shaping_coefficient(frames_done)
            batch.set(("next", "agents", "reward"), (sparse + lam * shaped).expand(*batch.shape, 2, 1))
            stats["train/shaping_coefficient"] = lam
            stats["train/shaped_return_per_env_step"] = shaped.mean().item()
        done = batch.get(("next", "done")).squeeze(-1)
        returns, policies = self.tracker.update(agent_reward, done, batch.get(("agents", "policy_id"))[:, 0])
        if not returns.shape[0]:
            return stats
        stats["train/episodes"] = returns.shape[0]
        if info.cooperative:
            team = returns.sum(-1, keepdim=True).expand(-1, 2)
            stats["train/sparse_return"] = team[:, 0].mean().item()
            per_policy, name = per_policy_mean(team, policies, self.cfg.population), "sparse_return"
        else:
            wins = returns > 0
            stats["train/sparse_return"] = returns[:, 0].mean().item()  # slot 0 is a learner in either mode
            stats["train/draw_rate"] = (~wins.any(-1)).float().mean().item()
            if self.cfg.opponent == "simple_agent":  # slot 1 is SimpleAgent, policy ids there mean nothing
                stats["train/win_rate_vs_simple_agent"] = wins[:, 0].float().mean().item()
                wins, policies = wins[:, :1], policies[:, :1]
            per_policy, name = per_policy_mean(wins, policies, self.cfg.population), "win_rate"
        for a, value in enumerate(per_policy):
            stats[f"policy/{name}_{a}"] = value
        return stats

    def _block_major(self, batch: TensorDictBase) -> TensorDictBase:
        """``[E, T]`` → ``[E * T / A, A]``: item ``i`` holds one env-step of every pairing block.

        Each block has the same policies in every row, so a minibatch of items gives every policy
        the same number of rows and the population's forward needs no padding.
        """
        workers, blocks = max(1, self.cfg.collector.workers), self.cfg.population
        steps = batch.shape[-1]
        grouped = batch.reshape(workers, blocks, -1, steps)  # worker, block, env in block, time
        return grouped.transpose(1, 3).reshape(-1, blocks)

    def _learner_view(self, batch: TensorDictBase) -> TensorDictBase:
        """The batch GAE and PPO read: slot 0's rows alone when ``learner_slot_only``, else all of it (no copy)."""
        if not self.learner_slot_only:
            return batch
        view = batch.exclude("agents", ("next", "agents"))
        view.set("agents", batch.get("agents")[..., :1])
        view.set(("next", "agents"), batch.get(("next", "agents"))[..., :1])
        return view

    def _ppo(self, batch: TensorDictBase) -> dict:
        cfg, it = self.cfg, self.iteration
        batch = self._learner_view(batch)
        self.loss.compute_advantage(batch)
        rb = self.ppo_buffer
        rb.empty()
        rb.extend(self._block_major(batch.select(*PPO_KEYS)))
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(cfg.ppo.epochs):
            for minibatch in rb:
                loss, losses = self.loss.rl_loss(minibatch.reshape(-1))
                check_finite(loss.detach(), "the PPO loss", it)
                self.rl_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                # actor and critic clipped apart, so a large value gradient cannot shrink the policy's step
                for net in (self.population.actor, self.population.critic):
                    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.ppo.max_grad_norm)
                self.rl_optimizer.step()
                for k in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx", "clip_fraction"):
                    if k in losses.keys():
                        sums[k] = sums.get(k, 0.0) + losses[k].detach().float().mean().item()
                steps += 1
        return {f"ppo/{k}": v / steps for k, v in sums.items()}

    def _representation_step(self) -> dict:
        cfg, it = self.cfg, self.iteration
        stats = {}
        for _ in range(cfg.p2r.steps):
            trajectories = self.repr_buffer.sample(cfg.p2r.trajectories).to(cfg.device)
            loss, losses, _ = self.loss.representation_loss(trajectories)
            check_finite(loss.detach(), "the representation loss", it)
            self.repr_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.repr_optimizer.step()
            stats["repr/loss"] = loss.item()
        with torch.no_grad():
            z = self.loss.embed(self.repr_buffer.sample(cfg.p2r.trajectories).to(cfg.device))
            check_finite(z, "the policy embeddings", it)
            self.population.conditioning.set_embeddings(self.loss.policy_embeddings(z))
        self.repr_buffer.clear()
        stats["repr/embedding_norm"] = self.population.conditioning.embedding_table.norm(dim=-1).mean().item()
        return stats

    def run(self) -> dict:
        cfg = self.cfg
        remaining = (self.iterations - self.iteration) * self.frames_per_batch
        if remaining <= 0:
            return self.finish()
        self.population.conditioning.repair(random_derangement(cfg.population, self.generator))
        collector = self._make_collector(remaining)
        bar = tqdm(total=self.iterations, initial=self.iteration, desc="iterations", unit="it", dynamic_ncols=True)
        last_return = float("nan")
        t0 = time.perf_counter()
        session_start, elapsed_before = t0, self.elapsed_s
        batches = iter(collector)
        try:
            while True:
                try:
                    batch = next(batches)
                except StopIteration:
                    break
                except NonFiniteError as err:  # raised by the policy while collecting
                    raise NonFiniteError(f"iteration {self.iteration + 1}: {err}; stopping the run") from None
                self.iteration += 1
                frames_done = (self.iteration - 1) * self.frames_per_batch
                t_collect = time.perf_counter() - t0
                batch = batch.reshape(-1, batch.shape[-1])
                stats = self._prepare(batch, frames_done)
                if self.repr_buffer is not None:
                    self.repr_buffer.extend(batch)
                t1 = time.perf_counter()
                stats.update(self._ppo(batch))
                if self.repr_buffer is not None and self.schedule.due(self.iteration):
                    stats.update(self._representation_step())
                t_train = time.perf_counter() - t1
                self.population.conditioning.repair(random_derangement(cfg.population, self.generator))
                collector.update_policy_weights_()
                stats.update(
                    {
                        "train/frames": self.iteration * self.frames_per_batch,
                        "time/collect_s": t_collect,
                        "time/train_s": t_train,
                        "time/fps": self.frames_per_batch / max(t_collect + t_train, 1e-9),
                        "time/elapsed_s": elapsed_before + time.perf_counter() - session_start,
                    }
                )
                self.elapsed_s = stats["time/elapsed_s"]
                self.logger.log_metrics(stats, step=self.iteration)
                last_return = stats.get("train/sparse_return", last_return)
                bar.set_postfix(sparse_return=f"{last_return:.1f}", refresh=False)
                bar.update(1)
                if self.iteration % cfg.checkpoint_every == 0 or self.iteration == self.iterations:
                    self.save()
                t0 = time.perf_counter()
        finally:
            bar.close()
            collector.shutdown()
        return self.finish()

    # ----- the end -----------------------------------------------------------------------------
    def finish(self) -> dict:
        self.save()
        summary = {"iterations": self.iteration, "frames": self.iteration * self.frames_per_batch}
        curve = read_scalar(self.log_dir, "train/sparse_return")
        if curve:
            tail = [v for _, v in curve[-max(1, len(curve) // 10):]]
            summary["final_sparse_return"] = sum(tail) / len(tail)  # mean over the last tenth of the run
        self.plot_returns(curve)
        summary.update(self.evaluate())
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary

    def plot_returns(self, curve) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        if curve:
            steps, values = zip(*curve)
            ax.plot([s * self.frames_per_batch / 1e6 for s in steps], values)
        else:
            ax.text(0.5, 0.5, "no episode has finished yet", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("env frames (millions)")
        ax.set_ylabel("sparse return per episode")
        ax.set_title(f"{self.cfg.env} {self.cfg.layout}, population {self.cfg.population}, encoder {self.cfg.encoder}")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(self.run_dir / "returns.png", dpi=120)
        plt.close(fig)

    @torch.no_grad()
    def evaluate(self) -> dict:
        """A few test episodes per policy with a fresh pairing: their returns and, with an encoder,
        their embeddings and CRPB (written to ``final_embeddings.pt``/``.json``)."""
        cfg, info = self.cfg, self.info
        num_envs = cfg.population * cfg.eval.episodes_per_policy
        conditioning = self.population.conditioning.resized(num_envs)
        conditioning.repair(random_derangement(cfg.population, self.generator))
        collector = Collector(
            self.make_env(num_envs=num_envs, seed=cfg.seed + 999_983),
            self.population.collection_policy(conditioning),
            frames_per_batch=num_envs * info.horizon,
            total_frames=num_envs * info.horizon,
            device=cfg.device,
            auto_register_policy_transforms=False,
        )
        batch = next(iter(collector)).reshape(num_envs, -1)
        collector.shutdown()
        reward = batch.get(("next", *info.sparse_reward_key)).squeeze(-1)  # [E, T, 2]
        first_episode = batch.get(("collector", "traj_ids")) == batch.get(("collector", "traj_ids"))[:, :1]
        returns = (reward * first_episode[..., None]).sum(1)  # [E, 2], each env's first test episode
        if info.cooperative:
            result = {"eval_sparse_return": returns.sum(-1).mean().item()}
        elif cfg.opponent == "simple_agent":
            result = {"eval_win_rate_vs_simple_agent": (returns[:, 0] > 0).float().mean().item()}
        else:
            result = {"eval_win_rate": (returns > 0).float().mean().item()}
        if self.loss.encoder is not None:
            segments = by_policy(agent_segments(batch, info.horizon, info.num_actions, info.observation_scale),
                                 cfg.population)
            z = self.loss.embed(segments.transpose(0, 1).to(cfg.device))  # [A, K, d]
            labels = torch.arange(cfg.population)[:, None].expand(z.shape[:2])
            value = None  # CRPB's intra-policy term needs two test trajectories per policy
            if z.shape[1] >= 2:
                value = float(crpb(z.flatten(0, 1).double(), labels.flatten(), c=self.loss.curvature))
                result["crpb"] = value
            torch.save({"embedding": z.cpu(), "policy_id": labels, "crpb": value}, self.run_dir / "final_embeddings.pt")
            (self.run_dir / "final_embeddings.json").write_text(
                json.dumps({"crpb": value, "embedding": z.cpu().tolist(), "policy_id": labels.tolist()})
            )
        return result


def p2r_representation(cfg: DictConfig, feature_dim: int):
    """``() -> (P2REncoder, P2RLoss)`` for the config's P2R options."""

    def make():
        encoder = P2REncoder(
            feature_dim,
            cfg.p2r.window,
            tuple(cfg.p2r.hidden),
            cfg.p2r.embedding_dim,
            c=cfg.p2r.curvature,
        )
        loss = P2RLoss(mode=cfg.p2r.mode, beta=cfg.p2r.beta, epsilon=cfg.p2r.epsilon, mu=cfg.p2r.mu, c=cfg.p2r.curvature)
        return encoder, loss

    return make


# The env families are imported inside these functions so that a run loads only its own.
def overcooked_env(num_envs: int, seed: int, *, layout: str, horizon: int, device: str) -> EnvBase:
    """Featurized Overcooked; shaping is applied by the loop from the reward parts, so the env's is off."""
    from envs.overcooked import OvercookedEnv

    return OvercookedEnv(layout, num_envs, device=device, seed=seed, horizon=horizon, observation="featurized", shaping=0.0)


def pommerman_env(num_envs: int, seed: int, *, device: str) -> EnvBase:
    from envs.pommerman import PommermanEnv

    return PommermanEnv(num_envs, device=device, seed=seed, observation="featurized")


def env_setup(cfg: DictConfig) -> tuple[Callable[..., EnvBase], EnvInfo]:
    """The env factory (picklable, for collector workers) and what the loop needs to know about it."""
    if cfg.env == "overcooked":
        from envs.overcooked.tables import FEATURIZED_SIZE, NUM_ACTIONS

        horizon = 400
        make = partial(overcooked_env, layout=cfg.layout, horizon=horizon, device=cfg.device)
        return make, EnvInfo(FEATURIZED_SIZE, NUM_ACTIONS, horizon)
    from envs.pommerman.constants import MAX_STEPS, NUM_ACTIONS
    from envs.pommerman.observations import FEATURIZED_DIM, FEATURIZED_SCALE
    from envs.pommerman.simple_agent import SimpleAgent
    from torchrl_p2r.egocentric import EgocentricView

    shaped = any(pommerman_option(cfg, name) != default for name, default in POMMERMAN_SHAPING.items())
    make = partial(pommerman_env, device=cfg.device)
    return make, EnvInfo(FEATURIZED_DIM, NUM_ACTIONS, MAX_STEPS, ("agents", "reward"), None, cooperative=False,
                         scripted_opponent=partial(SimpleAgent, 1), observation_scale=FEATURIZED_SCALE,
                         horizon_ends_game=True, training_reward=pommerman_training_reward if shaped else None,
                         features={"flat": None, "egocentric": EgocentricView()})


def pommerman_option(cfg: DictConfig, name: str):
    """``cfg.pommerman.<name>``, or the env's own value for configs written before the option existed."""
    return OmegaConf.select(cfg, f"pommerman.{name}", default=POMMERMAN_SHAPING[name])


def pommerman_training_reward(batch: TensorDictBase, cfg: DictConfig) -> torch.Tensor:
    from torchrl_p2r.shaping import training_reward

    return training_reward(batch, pommerman_option(cfg, "timeout_reward"), pommerman_option(cfg, "powerup_reward"))


def build_experiment(cfg: DictConfig, run_dir: Path) -> Experiment:
    validate_config(cfg)
    make_env, info = env_setup(cfg)
    representation = p2r_representation(cfg, info.observation_dim + info.num_actions) if cfg.encoder == "p2r" else None
    return Experiment(cfg, run_dir, make_env, info, representation)
