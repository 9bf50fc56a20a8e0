"""The loop of Algorithm 1 over a TorchRL collector, for any registered task and representation method.

One iteration: collect ``[E, T]`` with the current pairing and the method's embeddings; anneal the shaped
reward into the training reward; GAE (the critic once on T + 1 states) and PPO epochs over the learner rows laid
out policy-major (``PopulationMAPPOLoss.ppo_data``: one batched matmul per layer); the method learns from the batch
(and, on the table route, hands back a new embedding table); draw a new derangement; checkpoint; log.

A run lives in one directory: ``config.yaml``, ``checkpoint.pt`` and the previous ``checkpoint.prev.pt``
(rotated atomically, loaded with ``weights_only=True``), the CSV logs under ``logs/``, and at the end
``returns.png``, ``final_embeddings.pt``/``.json`` and ``summary.json``. An iteration is logged only after
the checkpoint that covers it, and the checkpoint holds everything the next iteration reads (RNG states,
the method's buffers and schedule, the games in progress), so a run killed at any moment and resumed
writes exactly the rows an uninterrupted run writes (in-process collection; with collector workers the
games in progress restart on resume).
"""
from __future__ import annotations

import concurrent.futures
import json
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from tqdm import tqdm

from torchrl_p2r.checkpoint import CheckpointStore, check_compatible
from torchrl_p2r.collector_state import collector_state, restore_collector
from torchrl_p2r.collector_watch import watched, watched_collector
from torchrl_p2r.config import choice, validate_config
from torchrl_p2r.matmul_precision import MATMUL_DTYPES, resolve_matmul_dtype
from torchrl_p2r.methods import MethodContext, RepresentationMethod, make_method
from torchrl_p2r.objectives.mappo import PopulationMAPPOLoss
from torchrl_p2r.population import NonFiniteError, Population, random_derangement
from torchrl_p2r.run_logger import RunLogger, read_scalar
from torchrl_p2r.tasks import Task, make_task

# a checkpoint must come from a run of the same shape: these options fix every tensor's size
CHECKPOINT_KEYS = ("env", "layout", "method", "population", "num_envs", "steps_per_batch", "opponent",
                   "collector.workers", "model.actor_cells", "model.critic_cells", "model.critic_input",
                   "model.observation")
SNAPSHOTS = "snapshots"  # the run directory's folder of policies kept over training
CRPB_POLICIES = 5  # the paper's protocol: test episodes of 5 randomly chosen agents


def in_process_collector(env, policy, **kwargs) -> Collector:
    """TorchRL's in-process collector, each batch stacked into fresh memory and handed over as it is
    (``use_buffers=False, return_same_td=True``): one copy of the batch fewer than a stack into a reused buffer and
    a clone of it, and still no batch aliasing another."""
    return Collector(env, policy, use_buffers=False, return_same_td=True, **kwargs)


def check_finite(value: torch.Tensor, what: str, iteration: int) -> None:
    # a NaN/inf anywhere makes the sum non-finite: one reduction (~30x cheaper than isfinite().all() on a batch),
    # and the count only when it is (a sum can also overflow on finite values: then nothing is raised)
    if value.is_floating_point() and not torch.isfinite(value.sum()):
        bad = (~torch.isfinite(value)).sum().item()
        if bad:
            raise NonFiniteError(f"iteration {iteration}: {what} has {bad} NaN/inf value(s); stopping the run")


class EpisodeTracker:
    """Each agent's sparse return over every finished episode, with the two policies that played it."""

    def __init__(self, num_envs: int):
        self.running = torch.zeros(num_envs, 2)

    def update(self, reward: torch.Tensor, done: torch.Tensor, policy_id: torch.Tensor):
        """``reward [E, T, 2]``, ``done [E, T]``, ``policy_id [E, 2]`` → (returns [n, 2], policies [n, 2]), the
        episodes in the order they ended (by step, then env). One segmented sum: step ``t`` of env ``e`` belongs
        to that env's episode number ``(dones before t)``; the first continues the running return."""
        num_envs, steps = done.shape
        done = done.bool()
        episode = torch.cumsum(done, 1) - done.long()  # [E, T]: episodes of the env finished before step t
        slot = (torch.arange(num_envs, device=done.device)[:, None] * (steps + 1) + episode).flatten()
        sums = torch.zeros(num_envs * (steps + 1), reward.shape[-1], dtype=self.running.dtype, device=reward.device)
        sums = sums.index_add_(0, slot, reward.reshape(num_envs * steps, -1).to(sums.dtype)).view(num_envs, steps + 1, -1)
        sums[:, 0] += self.running
        t, e = torch.nonzero(done.T, as_tuple=True)
        returns, policies = sums[e, episode[e, t]], policy_id[e]
        self.running.copy_(sums[torch.arange(num_envs, device=done.device), done.sum(1)])
        return returns, policies


def per_policy_mean(values: torch.Tensor, policies: torch.Tensor, num_policies: int) -> list[float]:
    """Mean of ``values [n, 2]`` over each policy's agent-episodes (``policies [n, 2]``)."""
    total = torch.zeros(num_policies).index_add_(0, policies.flatten(), values.flatten().float())
    return (total / torch.bincount(policies.flatten(), minlength=num_policies).clamp_min(1)).tolist()


def wilson_interval(wins: int, games: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95% Wilson score interval of a win rate (sound at 0 and 1 wins, unlike the normal approximation)."""
    if games == 0:
        return (0.0, 1.0)
    p = wins / games
    centre = (p + z * z / (2 * games)) / (1 + z * z / games)
    half = z * ((p * (1 - p) / games + z * z / (4 * games * games)) ** 0.5) / (1 + z * z / games)
    return (max(0.0, centre - half), min(1.0, centre + half))


def option(cfg: DictConfig, key: str, default):
    return OmegaConf.select(cfg, key, default=default)


def representation_thread(threads: int) -> concurrent.futures.ThreadPoolExecutor:
    """The one-thread executor for the representation update beside PPO's epochs, with ``threads`` intra-op threads.

    ``torch.set_num_threads`` in the main thread does not reach a thread started later: there MKL's sgemm asks
    OpenMP for as many threads as cores, and on 2 cores its second OpenMP thread spins beside the main thread's PPO
    epochs. Setting the count in the new thread itself keeps ``cfg.threads`` (one OpenMP team per thread).
    """
    return concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="representation",
                                                 initializer=torch.set_num_threads, initargs=(threads,))


class Experiment:
    """Algorithm 1 for one config and one run directory.

    Args:
        cfg: the recipe's config (see ``recipes/config/``).
        run_dir: where config, logs, checkpoints and results go.
        task: the env family (``torchrl_p2r.tasks``).
        build_method: ``MethodContext -> RepresentationMethod`` (default: the registry's, by ``cfg.method``).
    """

    def __init__(self, cfg: DictConfig, run_dir: Path, task: Task,
                 build_method: Callable[[MethodContext], RepresentationMethod] = make_method):
        self.cfg, self.run_dir, self.task = cfg, Path(run_dir), task
        # Small batched ops dominate: one intra-op thread avoids the thread barriers that stall when
        # the cores are busy (measured 20x slower collection with 2 threads on a loaded 2-core box).
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.workers = max(1, cfg.collector.workers)
        self.envs_per_worker = cfg.num_envs // self.workers
        self.frames_per_batch = cfg.num_envs * cfg.steps_per_batch
        self.iterations = cfg.frames // self.frames_per_batch

        self.method = build_method(MethodContext(cfg, task, cfg.population, self.generator)).to(cfg.device)
        probe = task.make_env(num_envs=self.envs_per_worker, seed=cfg.seed)
        action_spec = probe.full_action_spec_unbatched[probe.action_key]
        probe.close()
        self.population = Population(
            cfg.population,
            self.envs_per_worker,
            task.network_input_dim,
            task.num_actions,
            self.method.embedding_dim,
            actor_cells=tuple(cfg.model.actor_cells),
            critic_cells=tuple(cfg.model.critic_cells),
            obs_scale=cfg.model.obs_scale * task.network_input_scale,
            features=task.features,
            action_spec=action_spec,
            scripted_opponent=task.scripted_opponent,
            critic_input=option(cfg, "model.critic_input", "joint"),
            matmul_dtype=resolve_matmul_dtype(choice(cfg, "model.matmul_dtype", tuple(MATMUL_DTYPES), default="float32"),
                                              cfg.device),
        )
        if option(cfg, "init_seeds", None) is not None:
            self.population.initialise_from_seeds(cfg.init_seeds)
        self.population.to(cfg.device)
        # Against a scripted opponent slot 1 takes no part in PPO; with an own-observation critic nothing needs
        # its rows either, so GAE and PPO run on slot 0 alone (half the work) instead of masking slot 1.
        self.learner_slot_only = task.scripted_opponent is not None and option(cfg, "model.critic_input", "joint") == "own"
        self.loss = PopulationMAPPOLoss(
            self.population,
            clip_epsilon=cfg.ppo.clip_epsilon,
            entropy_coeff=cfg.ppo.entropy_coeff,
            critic_coeff=cfg.ppo.critic_coeff,
            gamma=cfg.ppo.gamma,
            lmbda=cfg.ppo.lmbda,
        ).to(cfg.device)
        # fused: one kernel per parameter instead of ~10 ops each (a PPO step's fixed cost drops by ~0.4 ms)
        self.rl_optimizer = torch.optim.Adam(self.loss.rl_parameters(), lr=cfg.ppo.lr, fused=True)
        self.tracker = EpisodeTracker(cfg.num_envs)
        self.iteration = 0
        self.saved_iteration = None
        self.elapsed_s = 0.0  # wall time of the iterations done, over every session of the run
        self.pending_rows: list[tuple[int, dict]] = []  # logged once a checkpoint covers them
        self.resumed_collector = None  # the games in progress at the checkpoint, for the next collector
        self.run_dir.mkdir(parents=True, exist_ok=True)  # only once every option has been accepted
        self.checkpoints = CheckpointStore(self.run_dir)
        self.logger = RunLogger(cfg, self.run_dir)
        self.log_dir = self.logger.log_dir
        if self.checkpoints.exists():
            self._load()

    # ----- collection ------------------------------------------------------------------------------
    def make_env(self, num_envs: int, seed: int):
        """The task's env with the method's transforms (an online method's InitTracker and state primer)."""
        return collection_env(self.task.make_env, self.method.env_transforms(), num_envs, seed)

    def collection_policy(self, conditioning=None, stream=None):
        before, after = self.method.collection_modules()
        return self.population.collection_policy(conditioning, before, after, [stream] if stream is not None else [])

    def step_stream(self):
        """The method's step stream when its update runs beside the loop (``overlap_representation``), the policy runs
        in this process (no collector workers) and on the CPU (the stream's buffer is host shared memory; on a GPU
        the update is no longer the cost it is on a CPU core); else None."""
        cfg = self.cfg
        if (not option(cfg, "overlap_representation", False) or cfg.collector.workers > 1
                or torch.device(cfg.device).type != "cpu"):
            return None
        return self.method.step_stream()

    def _make_collector(self, total_frames: int, stream=None):
        cfg = self.cfg
        policy = self.collection_policy(stream=stream)
        seed = cfg.seed + 1000 * self.iteration  # with workers a resume starts fresh games, still reproducible
        kwargs = dict(
            frames_per_batch=self.frames_per_batch,
            total_frames=total_frames,
            device=cfg.device,
            storing_device=cfg.device,
            auto_register_policy_transforms=False,
        )
        if cfg.collector.workers <= 1:
            collector = in_process_collector(self.make_env(self.envs_per_worker, seed), policy, **kwargs)
            if self.resumed_collector is not None:
                restore_collector(collector, self.resumed_collector)
                torch.set_rng_state(self.resumed_rng)  # building the collector may have drawn from it
            return watched(collector, run_dir=self.run_dir)  # in-process: nothing to watch, the same iterator
        env_fns = [partial(collection_env, self.task.make_env, self.method.env_transforms(), self.envs_per_worker, seed + w)
                   for w in range(cfg.collector.workers)]
        if option(cfg, "collector.backend", "local") == "ray":  # TorchRL's Ray collector: workers as Ray actors
            address = option(cfg, "collector.ray_address", None)
            init = {"address": address} if address else {"num_cpus": cfg.collector.workers, "include_dashboard": False}
            collector = Collector(env_fns, policy, backend="ray", num_collectors=cfg.collector.workers, sync=True,
                                  backend_options={"ray_init_config": init, "remote_configs": {"num_cpus": 1}},
                                  frames_per_batch=self.frames_per_batch, total_frames=total_frames)
            return watched(collector, run_dir=self.run_dir)  # Ray watches its own actors
        # a worker that dies (killed, out of memory, its env raising) ends the run naming it, instead of a hang
        return watched_collector(env_fns, policy, run_dir=self.run_dir, **kwargs)

    # ----- checkpoints -------------------------------------------------------------------------
    def state_dict(self, collector=None) -> dict:
        state = {
            "iteration": self.iteration,
            "elapsed_s": self.elapsed_s,
            "population": self.population.state_dict(),
            "rl_optimizer": self.rl_optimizer.state_dict(),
            "method": self.method.state_dict(),
            "tracker": self.tracker.running.clone(),
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
            "pending_rows": [[step, stats] for step, stats in self.pending_rows],
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }
        if collector is not None and self.cfg.collector.workers <= 1:
            state["collector"] = collector_state(collector)
        return state

    def _load(self) -> None:
        state, path = self.checkpoints.load(map_location=self.cfg.device)
        saved = OmegaConf.create(state["config"])
        check_compatible(saved, self.cfg, CHECKPOINT_KEYS, source=path)
        self.iteration = self.saved_iteration = state["iteration"]
        self.elapsed_s = state["elapsed_s"]
        self.population.load_state_dict(state["population"])
        self.rl_optimizer.load_state_dict(state["rl_optimizer"])
        self.method.load_state_dict(state["method"])
        self.tracker.running.copy_(state["tracker"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.resumed_rng = state["torch_rng"]
        self.resumed_collector = state.get("collector")
        # rows the checkpoint covers but the logs may not have reached before the kill
        # The checkpoint's pending rows were being logged when the run stopped: a kill between two CSV files
        # can leave a row in some files only, so they are cut from every file and logged again whole.
        pending = [(step, stats) for step, stats in state["pending_rows"]]
        self.logger.truncate(pending[0][0] - 1 if pending else self.iteration)
        self.logger.log(pending)

    def snapshot_iterations(self) -> set[int]:
        """The iterations whose policies are kept (``snapshots``: fractions of the run), for curves over training."""
        fractions = option(self.cfg, "snapshots", [])
        return {max(1, round(f * self.iterations)) for f in fractions}

    def write_snapshot(self) -> None:
        """The population's and the method's weights now (not the method's buffers): small, for later matches."""
        method = {k: v for k, v in self.method.state_dict().items() if not k.endswith("_extra_state")}
        store = CheckpointStore(self.run_dir / SNAPSHOTS, name=f"iteration_{self.iteration:06d}.pt")
        store.save({"iteration": self.iteration, "frames": self.iteration * self.frames_per_batch,
                    "population": self.population.state_dict(), "method": method})
        store.prev_path.unlink(missing_ok=True)  # a resumed run rewrites the same snapshot: keep one

    def load_snapshot(self, path: Path) -> int:
        """Put a snapshot's weights into the population and the method; returns its iteration."""
        state = torch.load(path, weights_only=True, map_location=self.cfg.device)
        self.population.load_state_dict(state["population"])
        self.method.load_state_dict(state["method"], strict=False)
        return state["iteration"]

    @classmethod
    def from_run(cls, run_dir: Path, snapshot: Path | None = None, **overrides) -> "Experiment":
        """A finished or running run's experiment, read back from its directory (its latest checkpoint, or
        ``snapshot``), e.g. to play its policies against another run's. ``overrides``: config values to change
        that do not touch the checkpoint's shapes (e.g. ``device``)."""
        cfg = OmegaConf.load(Path(run_dir) / "config.yaml")
        for key, value in overrides.items():
            OmegaConf.update(cfg, key, value)
        experiment = build_experiment(cfg, Path(run_dir))
        if snapshot is not None:
            experiment.load_snapshot(snapshot)
        return experiment

    def save(self, collector=None) -> None:
        """Checkpoint, then log the rows it covers (so no logged row is ever redone)."""
        self.checkpoints.save(self.state_dict(collector))
        self.saved_iteration = self.iteration
        self.logger.log(self.pending_rows)
        self.pending_rows = []

    # ----- one iteration -----------------------------------------------------------------------
    def shaping_coefficient(self, frames_done: int) -> float:
        horizon = self.cfg.shaping.horizon_frames
        return max(0.0, 1.0 - frames_done / horizon) if horizon > 0 else 0.0

    def _prepare(self, batch: TensorDictBase, frames_done: int) -> dict:
        it, task = self.iteration, self.task
        check_finite(batch.get(("agents", "observation")), "the observation", it)
        check_finite(batch.get(("next", "agents", "observation")), "the next observation", it)
        agent_reward = batch.get(("next", *task.sparse_reward_key)).squeeze(-1)  # [E, T, 2], before any shaping
        stats = {}
        if task.horizon_ends_game:
            batch.set(("next", "terminated"), batch.get(("next", "done")).clone())
        if task.training_reward is not None:
            reward = task.training_reward(batch)
            stats["train/training_return_per_env_step"] = reward[..., 0, 0].mean().item()
            batch.set(("next", "agents", "reward"), reward)
        if task.cooperative and task.shaped_reward_key is not None:
            sparse = batch.get(("next", *task.sparse_reward_key)).sum(-2, keepdim=True)  # the team's, [E, T, 1, 1]
            shaped = batch.get(("next", *task.shaped_reward_key)).sum(-2, keepdim=True)
            lam = self.shaping_coefficient(frames_done)
            batch.set(("next", "agents", "reward"), (sparse + lam * shaped).expand(*batch.shape, 2, 1))
            stats["train/shaping_coefficient"] = lam
            stats["train/shaped_return_per_env_step"] = shaped.mean().item()
        done = batch.get(("next", "done")).squeeze(-1)
        returns, policies = self.tracker.update(agent_reward, done, batch.get(("agents", "policy_id"))[:, 0])
        if not returns.shape[0]:
            return stats
        stats["train/episodes"] = returns.shape[0]
        if task.cooperative:
            team = returns.sum(-1, keepdim=True).expand(-1, 2)
            stats["train/sparse_return"] = team[:, 0].mean().item()
            per_policy, name = per_policy_mean(team, policies, self.cfg.population), "sparse_return"
        else:
            wins = returns > 0
            stats["train/sparse_return"] = returns[:, 0].mean().item()  # slot 0 is a learner in either mode
            stats["train/draw_rate"] = (~wins.any(-1)).float().mean().item()
            if task.scripted_opponent is not None:  # slot 1 is scripted, policy ids there mean nothing
                stats[f"train/win_rate_vs_{task.opponent_name}"] = wins[:, 0].float().mean().item()
                wins, policies = wins[:, :1], policies[:, :1]
            per_policy, name = per_policy_mean(wins, policies, self.cfg.population), "win_rate"
        for a, value in enumerate(per_policy):
            stats[f"policy/{name}_{a}"] = value
        return stats

    def _learner_view(self, batch: TensorDictBase) -> TensorDictBase:
        """The batch GAE and PPO read: slot 0's rows alone when ``learner_slot_only``, else all of it (no copy)."""
        if not self.learner_slot_only:
            return batch
        view = batch.exclude("agents", ("next", "agents"))
        view.set("agents", batch.get("agents")[..., :1])
        view.set(("next", "agents"), batch.get(("next", "agents"))[..., :1])
        return view

    def _ppo(self, batch: TensorDictBase) -> dict:
        """GAE, then ``ppo.epochs`` passes over the batch's learner rows in ``ppo.minibatches`` random minibatches;
        every minibatch holds the same number of rows of every policy (one batched matmul per layer)."""
        return self._ppo_epochs(self._ppo_data(batch))

    def _ppo_data(self, batch: TensorDictBase):
        """GAE's inputs and targets; reads the method's ``next_embedding`` (an online encoder), so it comes before
        the method's update."""
        return self.loss.ppo_data(self._learner_view(batch), self.method.next_embedding, shifted=True)

    def _ppo_epochs(self, data) -> dict:
        cfg, it = self.cfg, self.iteration
        lr = self.learning_rate((it - 1) * self.frames_per_batch)
        for group in self.rl_optimizer.param_groups:
            group["lr"] = lr
        size = data.rows_per_policy // cfg.ppo.minibatches
        sums: dict[str, torch.Tensor] = {}
        steps = 0
        for _ in range(cfg.ppo.epochs):
            order = torch.randperm(data.rows_per_policy, device=data.rows.device)
            for m in range(cfg.ppo.minibatches):
                loss, parts = self.loss.ppo_loss(data, order[m * size:(m + 1) * size])
                check_finite(loss.detach(), "the PPO loss", it)
                self.rl_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                # actor and critic clipped apart, so a large value gradient cannot shrink the policy's step
                for net in (self.population.actor, self.population.critic):
                    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.ppo.max_grad_norm)
                self.rl_optimizer.step()
                for k, v in parts.items():
                    sums[k] = sums[k] + v if k in sums else v
                steps += 1
        stats = {f"ppo/{k}": v.item() / steps for k, v in sums.items()}
        if option(cfg, "ppo.lr_anneal_frames", 0):
            stats["ppo/lr"] = lr
        return stats

    def learning_rate(self, frames_done: int) -> float:
        """``ppo.lr``, annealed linearly to ``ppo.lr * ppo.lr_final_fraction`` over ``ppo.lr_anneal_frames`` frames
        (0: constant), from the frames collected before this iteration's batch."""
        cfg = self.cfg
        horizon = option(cfg, "ppo.lr_anneal_frames", 0)
        if not horizon:
            return cfg.ppo.lr
        progress = min(1.0, frames_done / horizon)
        return cfg.ppo.lr * (1.0 - progress * (1.0 - option(cfg, "ppo.lr_final_fraction", 0.0)))

    def _representation(self, batch: TensorDictBase) -> dict:
        frames = self.iteration * self.frames_per_batch
        stats, table = self.method.update(batch, self.iteration, frames)
        if table is not None:
            self.population.conditioning.set_embeddings(table)
        embedding = batch.get(("agents", "partner_embedding"))
        if embedding.shape[-1]:  # what the policy receives: its scale, for the log
            stats["repr/input_rms"] = embedding.float().pow(2).mean().sqrt().item()
        return stats

    def run(self) -> dict:
        cfg = self.cfg
        remaining = (self.iterations - self.iteration) * self.frames_per_batch
        if remaining <= 0:
            return self.finish()
        if self.resumed_collector is None:
            self.population.conditioning.repair(random_derangement(cfg.population, self.generator))
        stream = self.step_stream()  # the method's update of a batch begins while the batch is collected
        collector = self._make_collector(remaining, stream)
        self.resumed_collector = None
        bar = tqdm(total=self.iterations, initial=self.iteration, desc="iterations", unit="it", dynamic_ncols=True)
        # a second thread for the representation update (torch ops release the GIL, numba kernels are nogil): a
        # second core hides its cost; the results are those of the sequential loop (the method draws from the
        # loop's generator only, PPO from torch's global RNG). A method with a step stream (LIAM) has begun its
        # update while the batch was collected, in its own process; this thread then waits for it
        overlap = (representation_thread(cfg.threads)
                   if option(cfg, "overlap_representation", False) and self.method.embedding_dim else None)
        last_return = float("nan")
        t0 = time.perf_counter()
        session_start, elapsed_before = t0, self.elapsed_s
        try:
            while True:
                if stream is not None:
                    stream.expect(cfg.steps_per_batch)
                try:
                    batch = next(collector)
                except StopIteration:
                    break
                except NonFiniteError as err:  # raised by the policy while collecting
                    raise NonFiniteError(f"iteration {self.iteration + 1}: {err}; stopping the run") from None
                self.iteration += 1
                frames_done = (self.iteration - 1) * self.frames_per_batch
                t_collect = time.perf_counter() - t0
                batch = batch.reshape(-1, batch.shape[-1])
                stats = self._prepare(batch, frames_done)
                t1 = time.perf_counter()
                data = self._ppo_data(batch)
                if overlap is None:
                    stats.update(self._ppo_epochs(data))
                    t_ppo = time.perf_counter() - t1
                    stats.update(self._representation(batch))
                else:  # the method's update beside PPO's epochs: they share no parameter and no random stream
                    representation = overlap.submit(self._representation, batch.copy())
                    stats.update(self._ppo_epochs(data))
                    t_ppo = time.perf_counter() - t1
                    stats.update(representation.result())
                t_train = time.perf_counter() - t1
                self.population.conditioning.repair(random_derangement(cfg.population, self.generator))
                collector.update_policy_weights_()
                stats.update(
                    {
                        "train/frames": self.iteration * self.frames_per_batch,
                        "time/collect_s": t_collect,
                        "time/ppo_s": t_ppo,
                        "time/train_s": t_train,
                        "time/fps": self.frames_per_batch / max(t_collect + t_train, 1e-9),
                        "time/elapsed_s": elapsed_before + time.perf_counter() - session_start,
                    }
                )
                self.elapsed_s = stats["time/elapsed_s"]
                self.pending_rows.append((self.iteration, stats))
                last_return = stats.get("train/sparse_return", last_return)
                bar.set_postfix(sparse_return=f"{last_return:.1f}", refresh=False)
                bar.update(1)
                if self.iteration in self.snapshot_iterations():  # before the checkpoint: a resume rewrites it alike
                    self.write_snapshot()
                if self.iteration % cfg.checkpoint_every == 0 or self.iteration == self.iterations:
                    self.save(collector)
                t0 = time.perf_counter()
        finally:
            bar.close()
            if overlap is not None:
                overlap.shutdown(wait=True, cancel_futures=True)
            if stream is not None:
                stream.close()
            collector.shutdown()
        return self.finish()

    # ----- the end -----------------------------------------------------------------------------
    def finish(self) -> dict:
        if self.saved_iteration != self.iteration:  # the last checkpoint (with the games in progress) stays
            self.save()
        summary = {"iterations": self.iteration, "frames": self.iteration * self.frames_per_batch}
        curve = read_scalar(self.log_dir, "train/sparse_return")
        if curve:
            tail = [v for _, v in curve[-max(1, len(curve) // 10):]]
            summary["final_sparse_return"] = sum(tail) / len(tail)  # mean over the last tenth of the run
        self.plot_returns(curve)
        summary.update(self.evaluate())
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        self.logger.close()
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
        ax.set_title(f"{self.task.name}, population {self.cfg.population}, method {self.cfg.method}")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(self.run_dir / "returns.png", dpi=120)
        plt.close(fig)

    @torch.no_grad()
    def evaluate(self) -> dict:
        """Test episodes with a fresh pairing, ``eval.episodes_per_policy`` per policy: their returns and the
        method's embeddings of them; the cluster ratio in the method's space over ``CRPB_POLICIES`` randomly
        chosen policies (the paper's protocol), written to ``final_embeddings.pt``/``.json``."""
        cfg, task = self.cfg, self.task
        num_envs = cfg.population * cfg.eval.episodes_per_policy
        conditioning = self.population.conditioning.resized(num_envs)
        conditioning.repair(random_derangement(cfg.population, self.generator))
        collector = in_process_collector(
            self.make_env(num_envs, cfg.seed + 999_983),
            self.population.collection_policy(conditioning, *self.method.collection_modules()),
            frames_per_batch=num_envs * task.horizon,
            total_frames=num_envs * task.horizon,
            device=cfg.device,
            auto_register_policy_transforms=False,
        )
        batch = next(iter(collector)).reshape(num_envs, -1)
        collector.shutdown()
        reward = batch.get(("next", *task.sparse_reward_key)).squeeze(-1)  # [E, T, 2]
        first_episode = batch.get(("collector", "traj_ids")) == batch.get(("collector", "traj_ids"))[:, :1]
        returns = (reward * first_episode[..., None]).sum(1)  # [E, 2], each env's first test episode
        if task.cooperative:
            result = {"eval_sparse_return": returns.sum(-1).mean().item()}
        else:  # a learner's game is won when its return is positive (it is alive and the other is not)
            wins = returns[:, :1] > 0 if task.scripted_opponent is not None else returns > 0
            name = f"vs_{task.opponent_name}" if task.scripted_opponent is not None else "learned_vs_learned"
            games, won = wins.numel(), int(wins.sum())
            result = {f"eval_win_rate_{name}": won / games, f"eval_wins_{name}": won, f"eval_games_{name}": games,
                      f"eval_win_rate_{name}_ci95": list(wilson_interval(won, games))}
        embeddings = self.method.evaluate(batch)
        if embeddings:
            z, labels = embeddings["embedding"].cpu(), embeddings["policy_id"].cpu()
            chosen = torch.randperm(z.shape[0], generator=self.generator)[:CRPB_POLICIES].sort().values
            value, undefined = None, None  # the intra-policy term needs two test trajectories per policy
            if z.shape[1] >= 2:
                try:
                    value = float(self.method.cluster_ratio(z[chosen], labels[chosen]))
                except ValueError as err:  # e.g. every embedding at one point: a measured collapse, not a crash
                    undefined = str(err)
                result["cluster_ratio"] = value
                result["cluster_space"] = self.method.space
                if undefined:
                    result["cluster_ratio_undefined"] = undefined
            record = {"cluster_ratio": value, "space": self.method.space, "policies_in_ratio": chosen.tolist(),
                      "embedding": z, "policy_id": labels}
            if undefined:
                record["cluster_ratio_undefined"] = undefined
            torch.save(record, self.run_dir / "final_embeddings.pt")
            (self.run_dir / "final_embeddings.json").write_text(json.dumps(
                {**record, "embedding": z.tolist(), "policy_id": labels.tolist()}))
        return result


def collection_env(make_env, transforms, num_envs: int, seed: int):
    """A task's env with transforms in front (picklable, for collector workers)."""
    env = make_env(num_envs=num_envs, seed=seed)
    if not transforms:
        return env
    from torchrl.envs import Compose

    return TransformedEnv(env, Compose(*[t.clone() for t in transforms]))


def build_experiment(cfg: DictConfig, run_dir: Path | None = None) -> Experiment:
    """Check the config, build its task and the experiment; ``run_dir`` defaults to ``runs/<task>-<method>-<time>``."""
    validate_config(cfg)
    task = make_task(cfg)
    if run_dir is None:
        run_dir = Path("runs") / f"{task.name}-{cfg.method}-{time.strftime('%Y%m%d-%H%M%S')}"
    return Experiment(cfg, run_dir, task)
