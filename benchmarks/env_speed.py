"""Simulator speed: env steps per second, observations and resets included, side by side with the references.

    python benchmarks/env_speed.py [--env overcooked|pommerman|all] [--quick]

One env step = one game advanced by one joint action. Our rows go through the TorchRL interface a collector
uses (``env.step_and_maybe_reset`` with uniformly random actions drawn beforehand), in windows of one full episode
(400 steps, so every window holds one reset of every game); the figure is the median over the windows. The
"simulator core" rows time the batched step plus observations without TensorDict plumbing. The reference
overcooked-ai 1.1.0 (2019 pot rule) runs in its own virtual environment, benchmarks/.reference_venv, created here
on first use (it needs numpy<2 and scipy, so it cannot share this project's environment).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from torchrl_p2r.matmul_precision import cpu_summary

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
BENCH = Path(__file__).resolve().parent
REFERENCE_VENV = BENCH / ".reference_venv"
REFERENCE = "overcooked-ai==1.1.0"  # installed without its declared extras (pygame, ipython, ipywidgets: unused here)
REFERENCE_NEEDS = ["numpy<2", "scipy", "gym", "tqdm"]  # what it imports; scipy is used but not declared
BATCHES = (1, 64, 1024, 4096)
# The Pommerman reference (playground's Python forward model) is no longer installable from a package index, so
# it cannot run here; its rate with observations on this machine, as measured when the issue was filed, was 4-5k
# steps/s. Ratios use the upper end.
POMMERMAN_REFERENCE_RATE = 5_000


def median_rate(step_fn, batch: int, steps: int, repeats: int) -> float:
    """Median over ``repeats`` windows of ``steps`` calls of env steps per second; one warm-up window first."""
    for _ in range(min(steps, 20)):
        step_fn()
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            step_fn()
        rates.append(batch * steps / (time.perf_counter() - start))
    return statistics.median(rates)


def torchrl_step_fn(env, steps: int, seed: int = 0):
    """A closure that advances ``env`` one step through step_and_maybe_reset, with pre-drawn random actions."""
    spec = env.full_action_spec[env.action_key]
    gen = torch.Generator().manual_seed(seed)
    actions = torch.randint(0, int(spec.space.n), (steps + 20, *spec.shape), generator=gen).to(env.device)
    state = {"td": env.reset(), "t": 0}

    def step():
        td = state["td"]
        td.set(env.action_key, actions[state["t"] % len(actions)])
        state["t"] += 1
        _, state["td"] = env.step_and_maybe_reset(td)

    return step


def overcooked_rows(batches, quick: bool, layout: str):
    from envs.overcooked import OvercookedEnv
    from envs.overcooked.dynamics import step as core_step

    rows = []
    for observation in ("featurized", "lossless"):
        for batch in batches:
            steps = 400
            repeats = 1 if quick else 3
            env = OvercookedEnv(layout, num_envs=batch, observation=observation)
            rate = median_rate(torchrl_step_fn(env, steps), batch, steps, repeats)
            rows.append(("ours (TorchRL env)", f"overcooked/{layout}", observation, batch, rate))
    for batch in batches:  # the simulator core: step + featurized observations and global state, no TensorDict
        env = OvercookedEnv(layout, num_envs=batch)
        gen = torch.Generator().manual_seed(0)
        actions = torch.randint(0, 6, (420, batch, 2), generator=gen)
        t = {"i": 0}

        def core():
            core_step(env.game, actions[t["i"] % 420], env.tables)
            t["i"] += 1
            done = env.game.timestep >= env.horizon
            if bool(done.any()):
                env.game.assign(done, env._start)
            env._observe()

        rate = median_rate(core, batch, 400, 1 if quick else 3)
        rows.append(("ours (simulator core)", f"overcooked/{layout}", "featurized", batch, rate))
    return rows


def ensure_reference_venv() -> Path:
    python = REFERENCE_VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {REFERENCE_VENV} with {REFERENCE} and {' '.join(REFERENCE_NEEDS)} ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(REFERENCE_VENV)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", REFERENCE], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *REFERENCE_NEEDS], check=True)
    return python


def reference_rows(batches, quick: bool, layout: str):
    """The reference steps its games one at a time, so its rate hardly depends on the batch; building thousands of
    reference games (each loads its planner) takes minutes, hence ``--reference-batches`` defaults to 1 and 64."""
    python = ensure_reference_venv()
    rows = []
    seconds, repeats = (2.0, 1) if quick else (5.0, 3)
    recording = ROOT / ".." / "shared" / "conformance" / "overcooked" / "greedy" / f"{layout}.jsonl.gz"
    for observation, obs_batches in (("featurized", batches), ("lossless", batches[:1])):
        # First replay a recorded game in the reference, so the timed setup is shown to be the recorded rules.
        verify = ["--verify", str(recording)] if observation == "featurized" and recording.exists() else []
        cmd = [str(python), "-W", "ignore", str(BENCH / "_overcooked_reference.py"), "--layout", layout, *verify,
               "--observation", observation, "--seconds", str(seconds), "--repeats", str(repeats),
               "--batch", *map(str, obs_batches)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("{"):
                r = json.loads(line)
                if "verify" in r:
                    print(f"reference replays {Path(r['verify']).name} with {r['mismatches']} mismatches")
                    continue
                rows.append(("reference overcooked-ai 1.1.0", f"overcooked/{layout}", observation, r["batch"],
                             statistics.median(r["rates"])))
    return rows


def pommerman_rows(batches, quick: bool, backends):
    """PommermanEnv through the TorchRL interface, then its simulator core (step, observations and resets of
    finished games, no TensorDict), for each backend: "numba" (compiled loops, CPU) and "torch" (tensor step)."""
    from envs.pommerman import PommermanEnv

    rows = []
    repeats = 1 if quick else 3
    for backend in backends:
        for batch in batches:
            env = PommermanEnv(num_envs=batch, device="cpu", seed=0, backend=backend)
            rate = median_rate(torchrl_step_fn(env, 200), batch, 200, repeats)
            rows.append((f"ours (TorchRL env, {backend})", "pommerman", "featurized", batch, rate))
        for batch in batches:
            env = PommermanEnv(num_envs=batch, device="cpu", seed=0, backend=backend)
            actions = torch.randint(0, 6, (220, batch, 2), generator=torch.Generator().manual_seed(0))
            t = {"i": 0}

            def core():
                _, done, _ = env._forward_step(env.game_state, actions[t["i"] % 220], env.max_steps)
                t["i"] += 1
                env._observations(env.game_state)
                if bool(done.any()):
                    env._fresh_games(done.nonzero(as_tuple=True)[0])

            rate = median_rate(core, batch, 200, repeats)
            rows.append((f"ours (simulator core, {backend})", "pommerman", "featurized", batch, rate))
    return rows


def print_table(rows, reference_single: dict):
    print(f"\n{'implementation':<30} {'env':<26} {'observation':<11} {'batch':>6} {'steps/s':>12} {'vs ref. 1 env':>14}")
    for impl, env, obs, batch, rate in rows:
        ref = reference_single.get((env, obs))
        ratio = f"{rate / ref:,.1f}x" if ref else ""
        print(f"{impl:<30} {env:<26} {obs:<11} {batch:>6} {rate:>12,.0f} {ratio:>14}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", choices=["overcooked", "pommerman", "all"], default="all")
    parser.add_argument("--quick", action="store_true", help="one window per figure, shorter reference runs")
    parser.add_argument("--layout", default="cramped_room")
    parser.add_argument("--no-reference", action="store_true", help="skip the reference implementation")
    parser.add_argument("--reference-batches", type=int, nargs="+", default=[1, 64],
                        help="batch sizes for the reference rows (default: 1 64)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--numba-threads", type=int, default=None,
                        help="threads of the compiled Pommerman kernels (default: numba's, one per core)")
    parser.add_argument("--pommerman-backends", nargs="+", choices=["numba", "torch"], default=["numba", "torch"])
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    threads = f"torch {torch.__version__} with {torch.get_num_threads()} threads"
    if args.env in ("pommerman", "all") and "numba" in args.pommerman_backends:
        import numba

        from envs.pommerman import numba_threads  # noqa: F401  (the layer the env uses)
        if args.numba_threads:
            numba.set_num_threads(args.numba_threads)
        threads += f", numba {numba.__version__} with {numba.get_num_threads()} threads"
    print(f"machine: {cpu_summary()}, {os.cpu_count()} CPUs, {threads}; "
          f"figures are medians over windows ({'quick' if args.quick else 'full'} run)")
    rows = []
    if args.env in ("overcooked", "all"):
        if not args.no_reference:
            rows += reference_rows(args.reference_batches, args.quick, args.layout)
        rows += overcooked_rows(BATCHES, args.quick, args.layout)
    if args.env in ("pommerman", "all"):
        rows += pommerman_rows(BATCHES, args.quick, args.pommerman_backends)
    reference_single = {(env, obs): rate for impl, env, obs, batch, rate in rows
                        if impl.startswith("reference") and batch == 1}
    reference_single[("pommerman", "featurized")] = POMMERMAN_REFERENCE_RATE
    print_table(rows, reference_single)


if __name__ == "__main__":
    main()
