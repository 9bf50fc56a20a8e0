"""Representation quality against training steps: a method's encoder trained from scratch on a frozen population.

    python benchmarks/representation_quality.py --run runs/rq-cramped-none-seed100
    python benchmarks/representation_quality.py --run DIR --methods p2r p2r:mode=con p2r:mode=dis amf carl liam \\
        --steps 0 10 30 100 300 1000 --seeds 0 1 --out benchmarks/results/representation_quality.md
    python benchmarks/representation_quality.py --run DIR --embedding-use --heldout-batches 4   # a P2R/AMF/CARL run

The policies of a trained run (its latest checkpoint, or ``--snapshot``) are frozen. They play fresh games with
the run's own pairing scheme (a random derangement per batch, the run's ``num_envs`` x ``steps_per_batch``):
``--train-batches`` batches make the training pool, and ``--heldout-batches`` batches of test episodes, played
as ``Experiment.evaluate`` plays them (``population x eval.episodes_per_policy`` envs, one episode each, a fresh
derangement, other env seeds), are never trained on. For every method, a FRESH method object is built from the
run's config with ``method=`` changed (``torchrl_p2r.methods.make_method``; the method's section from
``recipes/config/method/<name>.yaml`` unless the run has it, then ``name:key=value,...`` overrides and
``--segment-len``/``--trajectories``/``--lr``), and its encoder is trained for N steps, measured at each N of
``--steps``:

- table route (P2R, AMF, CARL): a step is the loop's representation step (``PeriodicMethod.update``'s inner
  loop): ``K = trajectories`` segments of ``segment_len`` steps per policy, sampled from the pool (a
  ``RepresentationBuffer``; ``--pool-items`` keeps only the newest items, as the loop's ``buffer_capacity``
  does), ``method.loss``, its optimiser.
- online route (LIAM): a step is one of ``liam_update``'s gradient steps, a ``bptt_steps`` chunk of a whole
  training batch, from the recurrent state the current weights give at that batch's start (as recorded at
  collection in the loop); ``--trajectories`` does not apply.

Columns (mean ± sample std over ``--seeds``; the seed sets the method's initialisation and sampling, the
data are the same for every seed and method):

- ``ratio``: the held-out intra/inter cluster ratio in the method's own space (``method.cluster_ratio``:
  CRPB in the ball for P2R, Euclidean for AMF and LIAM, cosine for CARL) over the embeddings of the test
  episodes of 5 randomly chosen policies (the paper's protocol, as ``Experiment.evaluate``: each policy's
  ``2 x episodes_per_policy`` agent-episodes, one embedding per whole episode; LIAM: its z at the episode's
  last step, labelled by the partner), averaged over 20 draws of the 5 policies and over held-out batches.
  Lower is better; about 1 means no clustering; NaN (shown ``-``) when every embedding coincides.
- ``probe``: a linear probe's test accuracy at naming the embedded policy (the partner whose embedding the
  policy would read) from one held-out episode's embedding: multinomial logistic regression (L-BFGS, L2 1e-3,
  standardised inputs) fitted on half of each policy's held-out embeddings, tested on the other half, in the
  coordinates the policy reads (P2R: ``logmap0``; CARL: unit vectors). Chance is 1/population.
- ``nc``: nearest-centroid accuracy on the same split and coordinates (Euclidean).
- ``table nn``: the table the loop would hand the policies (``method.table`` of ``trajectories`` held-out
  segments per policy; LIAM: the mean last-step z per partner) built twice from disjoint held-out segments:
  the fraction of rows whose nearest row of the other table is the same policy's. What the policies can rely on.
  ``--table-capacity N``: each table from one held-out batch's newest N segments per policy, as the loop's
  ``buffer_capacity`` keeps them, the two tables from two batches (two pairings).
- ``‖z‖ ball``: P2R only, the mean √c‖z‖ of the held-out episodes' points (1 is the boundary).
- ``norm``, ``angle``, ``top sv``, ``abs cos``: the table's rows (``repr/embedding_norm``, the mean pairwise
  angle ``repr/embedding_angle`` in radians, the first singular direction's share of their spread about the
  mean ``repr/embedding_top_sv_share``, the mean |cos| between rows): do they collapse onto a line?
- ``s/step``: wall seconds per training step on this machine (shared; a rough guide).

``--embedding-use`` measures something else, on a run conditioned on a table: the test episodes' team return
with the run's own embedding table, with its rows deranged (each policy reads another policy's embedding for
its partner), with every row the rows' mean, and with zeros. A population that uses the embedding loses return
when it is wrong.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
import yaml
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import InitTracker

from torchrl_p2r import geometry
from torchrl_p2r.config import CONFIG_DIR, ConfigError
from torchrl_p2r.data import RepresentationBuffer, agent_segments, by_policy
from torchrl_p2r.experiment import CRPB_POLICIES, Experiment, collection_env
from torchrl_p2r.methods import METHODS, MethodContext, make_method
from torchrl_p2r.methods.periodic import PeriodicMethod, embedding_stats
from torchrl_p2r.objectives.liam import _state_along, liam_step
from torchrl_p2r.population import PARTNER_ID, random_derangement

DRAWS = 20  # random choices of the CRPB_POLICIES policies the held-out ratio is averaged over
TRAIN_SEED, HELDOUT_SEED = 50_000, 70_000  # env seeds of the benchmark's games, away from the run's own
COLUMNS = ("ratio", "probe", "nc", "table_nn", "ball_norm", "norm", "angle", "top_sv", "abs_cos")


# ----- data ---------------------------------------------------------------------------------------------------
def play(exp: Experiment, num_envs: int, steps: int, seed: int, partner_of: torch.Tensor,
         table: torch.Tensor | None = None) -> TensorDictBase:
    """One batch ``[num_envs, steps]`` of the frozen population's games, block ``b`` paired with ``partner_of[b]``,
    with the run's own conditioning (its embedding table, or ``table [A, d]``; its online modules) and an
    ``is_init`` flag."""
    conditioning = exp.population.conditioning.resized(num_envs)
    conditioning.repair(partner_of)
    if table is not None:
        conditioning.set_embeddings(table)
    transforms = list(exp.method.env_transforms())
    if not any(isinstance(t, InitTracker) for t in transforms):
        transforms.append(InitTracker())  # LIAM's encoder resets on it; harmless for the others
    env = collection_env(exp.task.make_env, transforms, num_envs, seed)
    collector = Collector(env, exp.population.collection_policy(conditioning, *exp.method.collection_modules()),
                          frames_per_batch=num_envs * steps, total_frames=num_envs * steps, device=exp.cfg.device,
                          auto_register_policy_transforms=False)
    with torch.no_grad():
        batch = next(iter(collector)).reshape(num_envs, -1)
    collector.shutdown()
    return batch


def collect(exp: Experiment, train_batches: int, heldout_batches: int, data_seed: int, log=print):
    """The training pool's batches (the run's num_envs x steps_per_batch) and the held-out test-episode batches."""
    cfg, task, A = exp.cfg, exp.task, exp.cfg.population
    generator = torch.Generator().manual_seed(data_seed)
    torch.manual_seed(data_seed)  # the policies' action draws: the same games whatever was built before
    train, heldout = [], []
    for i in range(train_batches):
        t0 = time.perf_counter()
        train.append(play(exp, cfg.num_envs, cfg.steps_per_batch, TRAIN_SEED + 1000 * data_seed + i,
                          random_derangement(A, generator)))
        log(f"  training batch {i + 1}/{train_batches}: {cfg.num_envs} envs x {cfg.steps_per_batch} steps "
            f"({time.perf_counter() - t0:.1f}s)")
    for i in range(heldout_batches):
        t0 = time.perf_counter()
        heldout.append(play(exp, A * cfg.eval.episodes_per_policy, task.horizon, HELDOUT_SEED + 1000 * data_seed + i,
                            random_derangement(A, generator)))
        log(f"  held-out batch {i + 1}/{heldout_batches}: {A * cfg.eval.episodes_per_policy} test episodes "
            f"({time.perf_counter() - t0:.1f}s)")
    return train, heldout


def team_return(exp: Experiment, batch: TensorDictBase) -> float:
    reward = batch.get(("next", *exp.task.sparse_reward_key)).squeeze(-1)
    return reward.sum((1, 2)).mean().item()


def embedding_use(exp: Experiment, batches: int, data_seed: int, log=print) -> dict[str, list[float]]:
    """Does the population use its partner embedding? Test episodes (as ``Experiment.evaluate`` plays them) with
    the run's table (``own``), with each policy's row replaced by another policy's (``permuted``: a fixed
    derangement of the rows), every row the rows' mean (``mean``) and the origin (``zero``); the same env seeds
    and pairings for every variant. Returns each variant's team return per episode, one value per batch."""
    A, task = exp.cfg.population, exp.task
    own = exp.population.conditioning.embedding_table[:A].clone()
    if exp.method.route != "table" or not own.shape[1]:
        raise ConfigError(f"--embedding-use needs a table-route run with embeddings (method {exp.cfg.method})")
    generator = torch.Generator().manual_seed(data_seed)
    swap = random_derangement(A, generator)
    variants = {"own": own, "permuted": own[swap], "mean": own.mean(0, keepdim=True).expand_as(own),
                "zero": torch.zeros_like(own)}
    out = {name: [] for name in variants}
    for i in range(batches):
        partner_of = random_derangement(A, generator)
        for name, table in variants.items():
            torch.manual_seed(1000 * data_seed + i)  # the same action draws where the policies agree
            batch = play(exp, A * exp.cfg.eval.episodes_per_policy, task.horizon,
                         HELDOUT_SEED + 1000 * data_seed + i, partner_of, table)
            out[name].append(team_return(exp, batch))
        log(f"  batch {i + 1}/{batches}: " + ", ".join(f"{k} {v[-1]:.1f}" for k, v in out.items()))
    return out


# ----- methods ------------------------------------------------------------------------------------------------
def parse_spec(spec: str) -> tuple[str, dict]:
    """``"p2r:mode=con,lr=0.003"`` -> ``("p2r", {"mode": "con", "lr": 0.003})``."""
    name, _, rest = spec.partition(":")
    if name not in METHODS or name == "none":
        raise ConfigError(f"--methods {spec!r}: the method must be one of {', '.join(m for m in METHODS if m != 'none')}")
    options = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise ConfigError(f"--methods {spec!r}: {item!r} is not key=value")
        number = _number(value)
        options[key] = yaml.safe_load(value) if number is None else number
    return name, options


def _number(text: str):
    for kind in (int, float):
        try:
            return kind(text.replace("_", ""))
        except ValueError:
            pass
    return None


def method_config(run_cfg: DictConfig, name: str, options: dict, segment_len=None, trajectories=None,
                  lr=None) -> DictConfig:
    """The run's config with ``method=name``: the method's section from the run (if it has one) or its yaml,
    then ``options`` and the global overrides that the method has."""
    cfg = OmegaConf.create(OmegaConf.to_container(run_cfg, resolve=True))
    cfg.method = name
    if OmegaConf.select(cfg, name) is None:
        defaults = OmegaConf.load(CONFIG_DIR / "method" / f"{name}.yaml")
        cfg[name] = defaults[name]
    section = cfg[name]
    for key, value in {"segment_len": segment_len, "trajectories": trajectories, "lr": lr}.items():
        if value is not None and key in section:
            section[key] = value
    for key, value in options.items():
        if key not in section:
            raise ConfigError(f"{name}.{key} is no option of method {name}; it has {', '.join(section.keys())}")
        section[key] = value
    return cfg


class Trainer:
    """A fresh method trained step by step on the training pool, and its held-out embeddings."""

    def __init__(self, exp: Experiment, cfg: DictConfig, train: list, seed: int, pool_items: int | None = None,
                 table_capacity: int | None = None):
        torch.manual_seed(seed)
        self.table_capacity = table_capacity
        self.exp, self.cfg, self.A = exp, cfg, cfg.population
        self.method = make_method(MethodContext(cfg, exp.task, self.A, torch.Generator().manual_seed(seed)))
        self.method.train()
        self.steps = 0
        self.sampler = torch.Generator().manual_seed(10_000 + seed)
        self.train_batches = train
        if self.online:
            self.chunks = self._liam_chunks()
        else:
            m = self.method
            items = len(train) * self._items_per_batch(train[0])
            self.pool = RepresentationBuffer(self.A, pool_items or items, m.segment_len, exp.task.num_actions,
                                             self.sampler, exp.task.observation_scale, with_partner=m.with_partner)
            for batch in train:
                self.pool.extend(batch)

    @property
    def online(self) -> bool:
        return self.method.route == "online"

    def _items_per_batch(self, batch) -> int:
        m = self.method
        seg = agent_segments(batch[:1], m.segment_len, self.exp.task.num_actions)
        return batch.shape[0] * seg.shape[0] // self.A

    def _liam_chunks(self):
        """Endless (batch, chunk start) pairs; a batch's recurrent states are recomputed with the current
        weights when its first chunk comes up (the loop records them at collection, once per iteration)."""
        T, step = self.train_batches[0].shape[1], self.method.options.bptt_steps
        while True:
            for batch in self.train_batches:
                with torch.no_grad():
                    stated = _state_along(self.method.loss_module, batch)
                for start in range(0, T, step):
                    yield stated[:, start:start + step]

    def step(self) -> None:
        m = self.method
        if self.online:
            loss = m.loss_module
            chunk = next(self.chunks)
            while not loss.valid_steps(chunk).any():
                chunk = next(self.chunks)
            liam_step(loss, m.optimizer, chunk, m.options.max_grad_norm)
        else:
            m.step(self.pool.sample(m.options.trajectories), f"step {self.steps + 1}")
        self.steps += 1

    @torch.no_grad()
    def heldout_embeddings(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        """One embedding per held-out agent-episode: ``[A, K, d]`` and the embedded (partner) policy ``[A, K]``."""
        if not self.online:
            out = self.method.evaluate(batch)
            return out["embedding"], out["policy_id"]
        enc = self.method.encoder
        E, T = batch.shape
        obs = batch.get(("agents", "observation")).flatten(3)
        is_init = batch.get("is_init").reshape(E, T)
        action = batch.get(("agents", "action"))
        prev = torch.cat([torch.full_like(action[:, :1], -1), action[:, :-1]], 1)
        flat = lambda x: x.transpose(1, 2).reshape(E * 2, T, *x.shape[3:])  # noqa: E731
        z = enc.sequence(flat(obs), flat(prev), is_init.repeat_interleave(2, 0))  # [E*2, T, d]
        first = batch.get(("collector", "traj_ids")) == batch.get(("collector", "traj_ids"))[:, :1]
        last = (first.long().sum(1) - 1).repeat_interleave(2)
        z = z[torch.arange(E * 2), last].reshape(E, 2, -1)
        partner = batch.get(PARTNER_ID)[:, 0]
        learner = batch.get(("agents", "learner"))[:, 0]
        z, partner = z[learner], partner[learner]
        order = torch.argsort(partner, stable=True)
        return z[order].reshape(self.A, -1, z.shape[-1]), partner[order].reshape(self.A, -1)

    def readable(self, z: torch.Tensor) -> torch.Tensor:
        """Per-episode embeddings in the coordinates the policy reads (the table's)."""
        if getattr(self.method, "space", None) == "poincare":
            return geometry.logmap0(z, self.method.c)
        if self.method.space == "cosine":
            return F.normalize(z, dim=-1)
        return z

    @torch.no_grad()
    def tables(self, heldout: list, generator: torch.Generator, pairs: int = 5) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Pairs of tables ``[A, d]`` built as the loop builds them, from disjoint held-out data."""
        if self.online:
            z = torch.cat([self.heldout_embeddings(b)[0] for b in heldout], 1)  # [A, K, d]
            out = []
            for _ in range(pairs):
                perm = torch.randperm(z.shape[1], generator=generator)
                half = z.shape[1] // 2
                out.append((z[:, perm[:half]].mean(1), z[:, perm[half:2 * half]].mean(1)))
            return out
        m = self.method
        per_batch = [by_policy(agent_segments(b, m.segment_len, self.exp.task.num_actions,
                                              self.exp.task.observation_scale, m.with_partner), self.A)
                     for b in heldout]  # [M_i, A] each
        out = []
        if self.table_capacity is not None and len(per_batch) >= 2:
            # as the loop's buffer: one batch's newest ``table_capacity`` items, K of them sampled; consecutive
            # tables come from consecutive batches (another pairing)
            for i in range(pairs):
                two = [per_batch[(i + j) % len(per_batch)][-self.table_capacity:] for j in (0, 1)]
                k = min(m.options.trajectories, two[0].shape[0])
                a, b = (items[torch.randperm(items.shape[0], generator=generator)[:k]].transpose(0, 1) for items in two)
                out.append((m.table(m.embed(a)), m.table(m.embed(b))))
            return out
        items = torch.cat(per_batch)
        k = min(m.options.trajectories, items.shape[0] // 2)
        for _ in range(pairs):
            perm = torch.randperm(items.shape[0], generator=generator)
            a, b = items[perm[:k]].transpose(0, 1), items[perm[k:2 * k]].transpose(0, 1)
            out.append((m.table(m.embed(a)), m.table(m.embed(b))))
        return out


# ----- measures -----------------------------------------------------------------------------------------------
def probe(x: torch.Tensor, y: torch.Tensor, generator: torch.Generator) -> tuple[float, float]:
    """Logistic-regression and nearest-centroid test accuracy, half of each class's rows to fit, half to test."""
    x, y = x.double(), y.long()
    classes = int(y.max()) + 1
    fit = torch.zeros_like(y, dtype=torch.bool)
    for c in range(classes):
        rows = torch.nonzero(y == c).flatten()
        rows = rows[torch.randperm(rows.numel(), generator=generator)]
        fit[rows[: rows.numel() // 2]] = True
    mean, std = x[fit].mean(0), x[fit].std(0).clamp_min(1e-8)
    x = (x - mean) / std
    w = torch.zeros(x.shape[1], classes, dtype=torch.double, requires_grad=True)
    b = torch.zeros(classes, dtype=torch.double, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=1.0, max_iter=300, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = F.cross_entropy(x[fit] @ w + b, y[fit]) + 1e-3 * w.pow(2).sum()
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    with torch.no_grad():
        lr_acc = ((x[~fit] @ w + b).argmax(-1) == y[~fit]).double().mean().item()
        centroids = torch.stack([x[fit & (y == c)].mean(0) for c in range(classes)])
        nc_acc = (torch.cdist(x[~fit], centroids).argmin(-1) == y[~fit]).double().mean().item()
    return lr_acc, nc_acc


def table_nn(pairs: list) -> float:
    hits = []
    for a, b in pairs:
        d = torch.cdist(a.double(), b.double())
        target = torch.arange(a.shape[0])
        hits += [(d.argmin(1) == target).double().mean().item(), (d.argmin(0) == target).double().mean().item()]
    return statistics.fmean(hits)


def measure(trainer: Trainer, heldout: list, seed: int) -> dict:
    generator = torch.Generator().manual_seed(20_000 + seed)
    m, A = trainer.method, trainer.A
    m.eval()
    ratios, zs, ys = [], [], []
    for batch in heldout:
        z, labels = trainer.heldout_embeddings(batch)
        for _ in range(DRAWS):  # the paper's protocol: the test episodes of 5 random policies
            chosen = torch.randperm(A, generator=generator)[:CRPB_POLICIES].sort().values
            try:
                ratios.append(float(m.cluster_ratio(z[chosen], labels[chosen])))
            except ValueError:  # every policy's embeddings coincide (e.g. all at the origin): no ratio
                ratios.append(float("nan"))
        zs.append(z.flatten(0, 1))
        ys.append(labels.flatten())
    z, y = torch.cat(zs), torch.cat(ys)
    lr_acc, nc_acc = probe(trainer.readable(z), y, generator)
    pairs = trainer.tables(heldout, generator)
    stats = embedding_stats(pairs[0][0])
    unit = F.normalize(pairs[0][0].double(), dim=-1)
    off = ~torch.eye(A, dtype=torch.bool)
    row = {
        "ratio": statistics.fmean(ratios), "probe": lr_acc, "nc": nc_acc, "table_nn": table_nn(pairs),
        "ball_norm": (z.double().norm(dim=-1) * math.sqrt(m.c)).mean().item() if m.space == "poincare" else float("nan"),
        "norm": stats["repr/embedding_norm"], "angle": stats.get("repr/embedding_angle", float("nan")),
        "top_sv": stats.get("repr/embedding_top_sv_share", float("nan")),
        "abs_cos": (unit @ unit.T)[off].abs().mean().item(),
    }
    m.train()
    return row


def curve(exp: Experiment, cfg: DictConfig, train: list, heldout: list, steps: list[int], seed: int,
          pool_items: int | None = None, table_capacity: int | None = None, log=print) -> list[dict]:
    """The method's measures after each number of training steps in ``steps`` (from scratch, one seed)."""
    trainer = Trainer(exp, cfg, train, seed, pool_items, table_capacity)
    rows, spent = [], 0.0
    for target in sorted(steps):
        t0 = time.perf_counter()
        while trainer.steps < target:
            trainer.step()
        spent += time.perf_counter() - t0
        row = measure(trainer, heldout, seed)
        row.update(steps=target, s_per_step=spent / max(trainer.steps, 1))
        rows.append(row)
        log(f"    seed {seed} step {target}: ratio {row['ratio']:.3f} probe {row['probe']:.2f} nc {row['nc']:.2f} "
            f"table_nn {row['table_nn']:.2f} norm {row['norm']:.3f} angle {row['angle']:.2f} "
            f"top_sv {row['top_sv']:.2f} abs_cos {row['abs_cos']:.2f}")
    return rows


# ----- the table ----------------------------------------------------------------------------------------------
def spread(values: list[float], digits: int = 2) -> str:
    """Mean ± sample std; NaN values (an undefined ratio, no ball norm) are left out and counted."""
    finite = [v for v in values if not math.isnan(v)]
    missing = f" ({len(values) - len(finite)}/{len(values)} undefined)" if finite and len(finite) < len(values) else ""
    if not finite:
        return "-"
    if len(finite) == 1:
        return f"{finite[0]:.{digits}f}{missing}"
    return f"{statistics.fmean(finite):.{digits}f} ± {statistics.stdev(finite):.{digits}f}{missing}"


def markdown(results: dict[str, list[list[dict]]], space: dict[str, str]) -> str:
    head = ["method", "space", "steps", "ratio ↓", "probe ↑", "nc ↑", "table nn ↑", "‖z‖ ball", "norm",
            "angle", "top sv", "abs cos", "s/step"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, per_seed in results.items():
        for i, first in enumerate(per_seed[0]):
            rows = [seed_rows[i] for seed_rows in per_seed]
            cells = [label, space[label], str(first["steps"])]
            cells += [spread([r[c] for r in rows]) for c in COLUMNS]
            cells.append(f"{statistics.fmean(r['s_per_step'] for r in rows):.3f}" if first["steps"] else "-")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", required=True, type=Path, help="a run directory (config.yaml, checkpoint.pt)")
    parser.add_argument("--snapshot", type=Path, default=None, help="a snapshot of that run instead of its checkpoint")
    parser.add_argument("--methods", nargs="+", default=None,
                        help="name[:key=value,...] each (default: the run's method), e.g. p2r p2r:mode=con amf carl liam")
    parser.add_argument("--steps", type=int, nargs="+", default=[0, 10, 30, 100, 300, 1000])
    parser.add_argument("--trajectories", type=int, default=None, help="K per policy per step (default: the method's)")
    parser.add_argument("--segment-len", type=int, default=None, help="steps per segment (default: the method's)")
    parser.add_argument("--lr", type=float, default=None, help="the representation's learning rate (default: the method's)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--train-batches", type=int, default=2, help="collector batches in the training pool")
    parser.add_argument("--pool-items", type=int, default=None,
                        help="keep only the newest N segments per policy (the loop's buffer_capacity); default: all")
    parser.add_argument("--table-capacity", type=int, default=None,
                        help="build the tables of `table nn` as the loop's buffer does: one held-out batch's newest N "
                             "segments per policy (default: any held-out segments)")
    parser.add_argument("--heldout-batches", type=int, default=2, help="batches of test episodes (never trained on)")
    parser.add_argument("--num-envs", type=int, default=None, help="envs of a training batch (default: the run's)")
    parser.add_argument("--data-seed", type=int, default=0, help="seeds the games and their derangements")
    parser.add_argument("--out", type=Path, default=None, help="write the markdown table (with the command) here")
    parser.add_argument("--embedding-use", action="store_true",
                        help="only the embedding-use probe: test returns with the run's table, a derangement of its "
                             "rows, their mean and zeros (--heldout-batches batches)")
    args = parser.parse_args(argv)

    overrides = {"logger": "csv"}
    if args.num_envs is not None:
        overrides["num_envs"] = args.num_envs
    exp = Experiment.from_run(args.run, snapshot=args.snapshot, **overrides)
    exp.population.eval()
    for p in exp.population.parameters():
        p.requires_grad_(False)
    if args.embedding_use:
        print(f"run {args.run} (method {exp.cfg.method}, iteration {exp.iteration}): embedding-use probe", flush=True)
        use = embedding_use(exp, args.heldout_batches, args.data_seed)
        line = " | ".join(f"{k} {spread(v, 1)}" for k, v in use.items())
        print(f"team return per episode (mean ± std over {args.heldout_batches} batches): {line}")
        return line
    specs = args.methods or [exp.cfg.method]
    parsed = [(spec, *parse_spec(spec)) for spec in specs]  # fail on a bad spec before any game is played
    configs = {spec: method_config(exp.cfg, name, options, args.segment_len, args.trajectories, args.lr)
               for spec, name, options in parsed}
    space = {spec: make_method(MethodContext(cfg, exp.task, cfg.population, torch.Generator())).space
             for spec, cfg in configs.items()}  # fails on a config a method refuses, before any game is played
    print(f"run {args.run} (method {exp.cfg.method}, population {exp.cfg.population}, iteration {exp.iteration}"
          f"{', snapshot ' + str(args.snapshot) if args.snapshot else ''}): collecting", flush=True)
    train, heldout = collect(exp, args.train_batches, args.heldout_batches, args.data_seed)
    returns = [team_return(exp, b) for b in heldout]
    print(f"  held-out team return per episode: {statistics.fmean(returns):.1f}", flush=True)

    results = {}
    for spec, _, _ in parsed:
        cfg = configs[spec]
        print(f"{spec}:", flush=True)
        results[spec] = [curve(exp, cfg, train, heldout, args.steps, seed, args.pool_items, args.table_capacity)
                         for seed in args.seeds]
    table = markdown(results, space)
    print(table)
    if args.out is not None:
        command = "python benchmarks/representation_quality.py " + " ".join(sys.argv[1:] if argv is None else argv)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            f"# Representation quality against training steps\n\n`{command}`\n\n"
            f"Frozen population: `{args.run}` (method {exp.cfg.method}, iteration {exp.iteration}"
            f"{', snapshot ' + str(args.snapshot) if args.snapshot else ''}), held-out team return per episode "
            f"{statistics.fmean(returns):.1f}; training pool {args.train_batches} x {exp.cfg.num_envs} envs x "
            f"{exp.cfg.steps_per_batch} steps{f', newest {args.pool_items} segments per policy' if args.pool_items else ''}; "
            f"held-out {args.heldout_batches} x {exp.cfg.population * exp.cfg.eval.episodes_per_policy} test episodes; "
            f"seeds {args.seeds}. Columns: see the benchmark's docstring.\n\n{table}\n")
    return table


if __name__ == "__main__":
    main()
