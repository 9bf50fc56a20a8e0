"""Where one training iteration's time goes, and what each representation method adds to it.

    python benchmarks/pipeline_profile.py                         # the recipe's defaults, every registered method
    python benchmarks/pipeline_profile.py --methods none p2r --iterations 8 num_envs=256
    python benchmarks/pipeline_profile.py --methods liam none --profile-update 20   # LIAM's update, op by op
    python benchmarks/pipeline_profile.py --methods none liam --rounds 7 --no-components  # the ratio's spread

Part 1, per method (side by side, one run): the recipe's loop itself for ``--iterations`` iterations at the
given options; per iteration, collection and training wall time (``time/collect_s``, ``time/train_s`` from the
run's logs), the first iteration left out (compilation, warm-up). The ratio column is the median iteration
time over ``none``'s; with ``--rounds N``, every method's loop runs N times, in reversed order every other round,
and the ratio is the median of the N rounds' ratios (each listed). A table-route method updates its
representation only every so many frames, so its median iteration is a PPO iteration; its ``mean`` column
spreads the updates over the window and ``repr s`` is the mean cost of one update (train minus PPO on the
iterations that had one).

Part 2, for the first method (and for ``none`` beside it, in the same run, when ``none`` is among the methods
and not the first: each row's difference is what the method adds): the components of one iteration measured
apart (median of ``--repeats``): the
env stepped with random actions, the collection policy on the env's outputs, a full collector batch as the loop
collects it (with the method's step stream, if any; overhead = collector - env - policy), and inside that batch
the mean time of each module of the collection policy and of the env step where the collector runs them, GAE,
the PPO epochs, and one representation update on that batch alone (made due for a table method); the total puts
that update beside PPO's epochs when ``overlap_representation`` is on (its time beyond PPO's is what it adds),
beside the collection and PPO for a method whose update is streamed to a second process while its batch is
collected (LIAM), after PPO otherwise. Extra arguments are recipe options (key=value).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrl_p2r.config import compose, for_method
from torchrl_p2r.experiment import build_experiment
from torchrl_p2r.matmul_precision import cpu_summary
from torchrl_p2r.methods import METHODS
from torchrl_p2r.run_logger import read_scalar


TOTAL = "iteration total with an update (collector, GAE, PPO, update)"


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run_loop(method: str, iterations: int, overrides: list[str]) -> dict:
    """The recipe's loop for ``iterations`` (+ a warm-up one) iterations; its per-iteration times from its logs."""
    cfg = compose([f"method={method}", *for_method(overrides, method, METHODS)])
    cfg.frames = cfg.num_envs * cfg.steps_per_batch * (iterations + 1)
    cfg.eval.episodes_per_policy = 2  # the end's test episodes are not what is timed here
    run_dir = Path(tempfile.mkdtemp(prefix=f"p2r-profile-{method}-"))
    build_experiment(cfg, run_dir).run()
    log = run_dir / "logs"
    collect = [v for _, v in read_scalar(log, "time/collect_s")][1:]
    train = [v for _, v in read_scalar(log, "time/train_s")][1:]
    ppo = [v for _, v in read_scalar(log, "time/ppo_s")][1:]
    return {"collect": collect, "train": train, "ppo": ppo, "frames": cfg.num_envs * cfg.steps_per_batch}


def method_rows(methods: list[str], iterations: int, overrides: list[str], rounds: int = 1) -> list[dict]:
    """Each method's loop, ``rounds`` times, the order reversed every other round (this VM drifts within minutes):
    the iterations of all rounds pooled, and each round's ratio to ``none``'s median iteration in that round."""
    runs: dict[str, list[dict]] = {m: [] for m in methods}
    for r in range(rounds):
        for method in (methods if r % 2 == 0 else methods[::-1]):
            runs[method].append(run_loop(method, iterations, overrides))
    reference = "none" if "none" in methods else methods[0]
    round_median = lambda run: statistics.median(c + t for c, t in zip(run["collect"], run["train"]))  # noqa: E731
    rows = []
    for method in methods:
        collect = [v for run in runs[method] for v in run["collect"]]
        train = [v for run in runs[method] for v in run["train"]]
        ppo = [v for run in runs[method] for v in run["ppo"]]
        total = [c + t for c, t in zip(collect, train)]
        extra = [t - p for t, p in zip(train, ppo)]
        updates = [e for e in extra if e > 0.02]  # iterations with a representation update
        ratios = [round_median(a) / round_median(b) for a, b in zip(runs[method], runs[reference])]
        rows.append({"method": method, "collect": statistics.median(collect), "train": statistics.median(train),
                     "median": statistics.median(total), "mean": statistics.fmean(total),
                     "repr": statistics.fmean(updates) if updates else 0.0, "updates": len(updates),
                     "frames_per_s": runs[method][0]["frames"] / statistics.median(total), "ratios": ratios})
    return rows


def components(method: str, repeats: int, overrides: list[str], profile_ops: int = 0) -> dict[str, float]:
    cfg = compose([f"method={method}", *for_method(overrides, method, METHODS)])
    cfg.frames = cfg.num_envs * cfg.steps_per_batch * (3 * repeats + 2)
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-profile-")))
    steps = cfg.steps_per_batch
    env = exp.make_env(cfg.num_envs, seed=0)
    policy = exp.collection_policy()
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

    stream = exp.step_stream()  # the loop's collection: with the method's step stream, if it has one
    collector = exp._make_collector(cfg.frames, stream)
    held = {}

    def collect():
        if stream is not None:
            stream.expect(steps)
        held["batch"] = next(collector).reshape(cfg.num_envs, -1)

    def take_stream():  # the streamed update's results are taken by the method's update, untimed here
        if stream is not None:
            exp.method.update(held["batch"].copy(), 1, 0)

    collect()  # warm-up
    take_stream()
    # each module of the collection policy and the env step, timed where the collector runs them
    spent: dict[str, float] = {}

    def clocked(name, fn):
        def run(*args, **kwargs):
            start = time.perf_counter()
            out = fn(*args, **kwargs)
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - start
            return out
        return run

    for module in collector.policy.module:
        module.forward = clocked(f"  inside: {type(module).__name__}", module.forward)
    env_step = collector.env.step_and_maybe_reset
    collector.env.step_and_maybe_reset = clocked("  inside: env step_and_maybe_reset", env_step)

    def collect_and_take():
        collect()
        start = time.perf_counter()
        take_stream()
        return time.perf_counter() - start

    rows = {"env step (random actions)": timed(env_only, repeats),
            "policy network (collection forward)": timed(policy_only, repeats)}
    totals, untimed = [], 0.0
    spent.clear()
    for _ in range(repeats):
        start = time.perf_counter()
        untimed_now = collect_and_take()
        totals.append(time.perf_counter() - start - untimed_now)
        untimed += untimed_now
    rows["collector, total"] = statistics.median(totals)
    rows["collector overhead (total - env - policy)"] = (
        rows["collector, total"] - rows["env step (random actions)"] - rows["policy network (collection forward)"])
    inside = {name: seconds / repeats for name, seconds in spent.items()}
    own = statistics.fmean(totals) - sum(inside.values())
    inside["  inside: the collector's own work (mean total - the above)"] = own
    rows.update(inside)
    batch = held["batch"]
    exp.iteration = 1
    exp._prepare(batch, 0)
    gae = "GAE (critic once on T+1 states, PPO's rows)"
    rows[gae] = timed(lambda: exp.loss.ppo_data(exp._learner_view(batch), exp.method.next_embedding), repeats)
    ppo = timed(lambda: exp._ppo(batch.clone()), repeats)
    epochs = f"PPO {cfg.ppo.epochs} epochs x {cfg.ppo.minibatches} minibatches"
    rows[epochs] = ppo - rows[gae]
    update = 0.0
    if exp.method.embedding_dim:
        def update_now():  # a table method updates only every so many frames: its next update's frame count
            schedule = getattr(exp.method, "schedule", None)
            exp.method.update(batch.copy(), 1, schedule.next_update if schedule else 0)

        update = timed(update_now, repeats)
        rows["representation update (alone, one due)"] = update
        if profile_ops:  # where one update's time goes, op by op (torch.profiler, self time)
            with torch.profiler.profile() as prof:
                update_now()
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=profile_ops))
    collector.shutdown()
    if stream is not None:
        stream.close()
    main_thread = rows["collector, total"] + rows[gae] + rows[epochs]
    if exp.step_stream() is not None:  # the update runs in its own process, beside the collection and PPO
        rows[TOTAL] = max(main_thread, update)
    elif cfg.overlap_representation:  # in a second thread beside PPO's epochs
        rows[TOTAL] = rows["collector, total"] + rows[gae] + max(rows[epochs], update)
    else:
        rows[TOTAL] = main_thread + update
    return rows


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive number of rounds, got {value}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=["none", *[m for m in METHODS if m != "none"]],
                        choices=list(METHODS))
    parser.add_argument("--iterations", type=int, default=6, help="timed iterations per method (after a warm-up one)")
    parser.add_argument("--rounds", type=positive_int, default=1,
                        help="runs of every method's loop, the order reversed every other round; the ratio column "
                             "is then the median of the rounds' ratios, each round's listed")
    parser.add_argument("--repeats", type=int, default=3, help="repeats of each component in part 2")
    parser.add_argument("--no-components", action="store_true", help="skip part 2")
    parser.add_argument("--profile-update", type=int, default=0, metavar="N",
                        help="part 2 also prints torch.profiler's N costliest ops of one representation update")
    args, overrides = parser.parse_known_args()
    cfg = compose([f"method={args.methods[0]}", *for_method(overrides, args.methods[0], METHODS)])
    frames = cfg.num_envs * cfg.steps_per_batch
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; torch threads {cfg.threads}; "
          f"{cfg.env} {cfg.get('layout', '')}, population {cfg.population}, {cfg.num_envs} envs x "
          f"{cfg.steps_per_batch} steps = {frames} frames per iteration; options: {' '.join(overrides) or 'defaults'}")
    rows = method_rows(args.methods, args.iterations, overrides, args.rounds)
    spread = args.rounds > 1
    print(f"\n| method | collect s | train s | iteration s (median) | iteration s (mean) | repr s per update "
          f"(updates) | frames/s | vs none{' (median of rounds)' if spread else ''} |{' rounds |' if spread else ''}")
    print("|---|---|---|---|---|---|---|---|" + ("---|" if spread else ""))
    for r in rows:
        each = f" {', '.join(f'{x:.2f}' for x in r['ratios'])} |" if spread else ""
        print(f"| {r['method']} | {r['collect']:.2f} | {r['train']:.2f} | {r['median']:.2f} | {r['mean']:.2f} | "
              f"{r['repr']:.2f} ({r['updates']}) | {r['frames_per_s']:,.0f} | {statistics.median(r['ratios']):.2f}x |"
              + each)
    print(f"load at the end {os.getloadavg()[0]:.1f}")
    if not args.no_components:
        first = args.methods[0]
        parts = components(first, args.repeats, overrides, args.profile_update)
        # none's components right after, in the same run, when it is among the methods: what the first one adds
        reference = components("none", args.repeats, overrides) if first != "none" and "none" in args.methods else None
        print(f"\ncomponents of one iteration, method {first}, median of {args.repeats}"
              + (", beside none's" if reference else ""))
        total = parts[TOTAL]
        width = max(map(len, [*parts, *(reference or {})]))
        for name, seconds in parts.items():
            share = "" if name.startswith(("collector, total", "iteration")) else f"{100 * seconds / total:6.1f}%"
            line = f"{name:{width}s} {seconds:8.3f} s {share:>7s}"
            if reference is not None:
                theirs = reference.get(name)
                line += (f"   none {theirs:8.3f} s   {first} - none {seconds - theirs:+8.3f} s" if theirs is not None
                         else "   none        -")
            print(line)
        if reference is not None:
            for name in [n for n in reference if n not in parts]:  # in none's order, as printed above
                print(f"{name:{width}s}        - {'':>9s}   none {reference[name]:8.3f} s")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
