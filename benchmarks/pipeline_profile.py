"""Where one training iteration's time goes: env, policy network, collector overhead, GAE, PPO, P2R.

    python benchmarks/pipeline_profile.py                  # the recipe's defaults (Overcooked, 128 envs x 400 steps)
    python benchmarks/pipeline_profile.py --repeats 5 num_envs=256

Each row is the median over ``--repeats`` of one iteration's worth of that component, measured apart:
the env stepped with random actions; the collection policy called on the env's outputs; a full
``Collector`` batch (the overhead row is collector minus env minus policy); GAE; the PPO epochs
(without GAE); the representation step (P2R loss steps and the embedding refresh). Extra arguments
are recipe options (key=value).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_p2r.experiment import build_experiment

CONFIG = Path(__file__).resolve().parents[1] / "recipes" / "config" / "mappo_p2r.yaml"


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    args, overrides = parser.parse_known_args()
    cfg = OmegaConf.load(CONFIG)
    for key in ("defaults", "hydra"):
        cfg.pop(key)
    cfg.merge_with(OmegaConf.from_dotlist(overrides))
    cfg.frames = cfg.num_envs * cfg.steps_per_batch * (3 * args.repeats + 2)
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-profile-")))
    steps = cfg.steps_per_batch
    env = exp.make_env(num_envs=cfg.num_envs, seed=0)
    policy = exp.population.collection_policy()
    action_spec = env.full_action_spec[env.action_key]

    def env_only():
        td = env.reset()
        for _ in range(steps):
            td.set(env.action_key, action_spec.rand())
            _, td = env.step_and_maybe_reset(td)

    obs = env.reset()

    def policy_only():
        with torch.no_grad():
            for _ in range(steps):
                policy(obs.clone(False))

    collector = exp._make_collector(cfg.frames)
    batches = iter(collector)
    next(batches)  # warm-up
    held = {}

    def collect():
        held["batch"] = next(batches).reshape(cfg.num_envs, -1)

    rows = {"env step (random actions)": timed(env_only, args.repeats),
            "policy network (collection forward)": timed(policy_only, args.repeats)}
    rows["collector, total"] = timed(collect, args.repeats)
    rows["collector overhead (total - env - policy)"] = (
        rows["collector, total"] - rows["env step (random actions)"] - rows["policy network (collection forward)"])
    batch = held["batch"]
    exp.iteration = 1
    exp._prepare(batch, 0)
    rows["GAE (critic on T and T+1)"] = timed(lambda: exp.loss.compute_advantage(batch.clone()), args.repeats)
    ppo = timed(lambda: exp._ppo(batch.clone()), args.repeats)
    rows[f"PPO {cfg.ppo.epochs} epochs x {cfg.ppo.minibatches} minibatches"] = ppo - rows["GAE (critic on T and T+1)"]
    if exp.repr_buffer is not None:
        def representation():
            exp.repr_buffer.extend(batch)
            exp._representation_step()

        rows[f"P2R step ({cfg.p2r.steps} loss steps + embedding refresh)"] = timed(representation, args.repeats)
    collector.shutdown()
    total = rows["collector, total"] + ppo + rows.get(next((k for k in rows if k.startswith("P2R")), ""), 0.0)
    frames = cfg.num_envs * steps
    print(f"one iteration = {cfg.num_envs} envs x {steps} steps = {frames} frames; torch threads {torch.get_num_threads()}; "
          f"median of {args.repeats}")
    print(f"{'component':50s} {'s / iteration':>14s} {'share':>7s}")
    for name, seconds in rows.items():
        share = "" if name == "collector, total" else f"{100 * seconds / total:6.1f}%"
        print(f"{name:50s} {seconds:14.3f} {share:>7s}")
    print(f"{'iteration total (collector + GAE + PPO + P2R)':50s} {total:14.3f}   ({frames / total:.0f} frames/s)")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
