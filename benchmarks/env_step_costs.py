"""Why the same env steps slower inside LIAM's collection than inside none's: TorchRL's wrappers and the work between steps.

    python benchmarks/env_step_costs.py                 # the recipe's env at its defaults (128 envs), 50 steps
    python benchmarks/env_step_costs.py --repeats 15 num_envs=256

Milliseconds for 50 calls of ``step_and_maybe_reset`` with random actions (the time of those calls only), median
of ``--repeats`` (after a warm-up round); every variant runs once per repeat, in turn, so that this VM's drift spreads over all of them.

Part 1, the wrappers, nothing between steps: the task's env; inside ``TransformedEnv(Compose())``; with
``InitTracker``; with ``InitTracker`` and LIAM's state primer (LIAM's env, ``method.env_transforms()``); and that env
given the next state the way LIAM's online module hands it over, under ``("next", "agents", ...)`` (TorchRL merges
these presets into the env's output at every step).

Part 2, the task's env with work between its steps, as a collection policy runs there: nothing; a 0.5 ms busy wait
(time alone); an L1-resident matrix product (64 x 64, the same time: floating-point work alone); a pass over a 12 MB
tensor (the L2 cache flushed); LIAM's online step on the env's observations (``LIAMEncoder.step``, 256 rows at the
defaults). A row above "nothing" beyond what time alone explains is the env's own data evicted by the work between.
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_p2r.config import compose, for_method
from torchrl_p2r.experiment import build_experiment
from torchrl_p2r.matmul_precision import cpu_summary
from torchrl_p2r.methods import METHODS

STEPS = 50


def steps_ms(env, between=None, presets=None) -> float:
    """``STEPS`` env steps with random actions; ``between()`` runs before each (untimed), ``presets`` is written as the
    next state (a TensorDict under "next")."""
    spec = env.full_action_spec[env.action_key]
    td = env.reset()
    spent = 0.0
    for _ in range(STEPS):
        if between is not None:
            between(td)
        td.set(env.action_key, spec.rand())
        if presets is not None:
            td.set("next", presets.clone())
        start = time.perf_counter()
        _, td = env.step_and_maybe_reset(td)
        spent += time.perf_counter() - start
    return 1e3 * spent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=9, help="runs of every variant (median)")
    args, overrides = parser.parse_known_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be a positive int, got {args.repeats}")
    torch.set_num_threads(1)
    cfg = compose(["method=liam", *for_method(overrides, "liam", METHODS)])
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-env-costs-")))
    task, online, n = exp.task, exp.method.online, cfg.num_envs
    bare = task.make_env(n, 0)
    liam_env = exp.make_env(n, 0)  # the task's env with LIAM's transforms, as its collector steps it
    state = liam_env.reset().select(*[("agents", k) for k in ("liam_h", "liam_c", "liam_prev_action")])
    wrappers = {
        "the task's env": (bare, None),
        "TransformedEnv(Compose())": (TransformedEnv(task.make_env(n, 0), Compose()), None),
        "  + InitTracker": (TransformedEnv(task.make_env(n, 0), Compose(InitTracker())), None),
        "  + LIAM's state primer (LIAM's env)": (liam_env, None),
        "  + the next state handed over as presets": (liam_env, state),
    }
    a, b = torch.randn(64, 64), torch.randn(64, 64)
    sweep = torch.zeros(3 * 1024 * 1024)  # 12 MB

    def busy(_):
        start = time.perf_counter()
        while time.perf_counter() - start < 5e-4:
            pass

    def small_products(_):
        start = time.perf_counter()
        while time.perf_counter() - start < 5e-4:
            torch.mm(a, b)

    held = {}

    @torch.no_grad()
    def liam_step(td):
        obs = td.get(online.observation_key)
        rows = obs.shape[0] * obs.shape[1]
        h = held.get("h", torch.zeros(rows, online.encoder.hidden))
        _, held["h"], held["c"] = online.encoder.step(obs.reshape(rows, -1), torch.zeros(rows, dtype=torch.long), h,
                                                      held.get("c", torch.zeros_like(h)))

    neighbours = {
        "nothing": None,
        "a 0.5 ms busy wait": busy,
        "0.5 ms of 64 x 64 matrix products (L1-resident)": small_products,
        "a pass over 12 MB (sweep.add_(0))": lambda _: sweep.add_(0.0),
        "LIAM's online step on the observations": liam_step,
    }
    times: dict[str, list[float]] = {}
    for repeat in range(args.repeats + 1):  # the first round warms up (compiled kernels, caches) and is not kept
        for name, (env, presets) in wrappers.items():
            times.setdefault(f"1|{name}", []).append(steps_ms(env, presets=presets))
        for name, fn in neighbours.items():
            times.setdefault(f"2|{name}", []).append(steps_ms(bare, between=fn))
        if repeat == 0:
            times.clear()
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; torch threads 1; {cfg.env} "
          f"{cfg.get('layout', '')}, {n} envs; ms per {STEPS} env steps, median of {args.repeats}")
    for part, title in (("1", "TorchRL's wrappers, nothing between steps"), ("2", "the task's env, work between steps")):
        print(f"\n| {title} | ms | vs the first row |\n|---|---|---|")
        rows = {k[2:]: statistics.median(v) for k, v in times.items() if k.startswith(part)}
        first = next(iter(rows.values()))
        for name, ms in rows.items():
            print(f"| {name} | {ms:.1f} | {ms - first:+.1f} |")


if __name__ == "__main__":
    main()
