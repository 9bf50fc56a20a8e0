"""Does P2R's encoder survive training? The headline run's early iterations per seed and per non-linearity φ.

    python benchmarks/encoder_collapse.py                                   # relu and leaky_relu, seeds 0-7
    python benchmarks/encoder_collapse.py --activations relu leaky_relu elu --seeds 0 1 2 --iterations 200

Each run is the recipe with its defaults (Cramped Room, population 2, P2R-ENS) but ``p2r.activation`` and a
shorter budget (``--iterations`` x 6,400 frames; the schedules are in frames, so the first iterations are those of
the full run). While the two policies still play alike, the CON term of eq. 13 shrinks every embedding towards
one point; with ReLU the encoder can get there by switching off every unit of its first hidden layer on every
input, and then no gradient reaches that layer again: the embeddings stay at one point for the rest of the run.
A run counts as collapsed when the mean inter-policy distance of its last representation update
(``repr/distance_inter``, geodesic) is below ``--threshold``. Columns per run: that distance and the intra-policy
one, the first iteration at which the inter distance fell below the threshold, the CRPB of the test episodes
(eq. 15; ``-`` where every embedding coincides) and their sparse return. Runs go to ``runs/encoder_collapse/``
(git-ignored).
"""
from __future__ import annotations

import argparse
import math
import multiprocessing
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from torchrl_p2r.config import compose
from torchrl_p2r.experiment import build_experiment
from torchrl_p2r.matmul_precision import cpu_summary
from torchrl_p2r.methods.p2r import ACTIVATIONS
from torchrl_p2r.run_logger import read_scalar

ROOT = Path(__file__).resolve().parents[1]


def run_one(job) -> dict:
    activation, seed, iterations, threshold, runs, extra = job
    run_dir = runs / f"{activation}-seed{seed}"
    shutil.rmtree(run_dir, ignore_errors=True)
    shape = compose(extra)
    frames = iterations * shape.num_envs * shape.steps_per_batch
    cfg = compose([f"p2r.activation={activation}", f"seed={seed}", f"frames={frames}", *extra])
    start = time.perf_counter()
    summary = build_experiment(cfg, run_dir).run()
    logs = run_dir / "logs"
    inter = read_scalar(logs, "repr/distance_inter")  # [(iteration, value)] per representation update
    intra = read_scalar(logs, "repr/distance_intra")
    if not inter:
        raise RuntimeError(f"{run_dir}: no representation update in {iterations} iterations; give more --iterations")
    below = [it for it, value in inter if value < threshold]
    return {
        "activation": activation, "seed": seed, "inter": inter[-1][1], "intra": intra[-1][1],
        "collapsed": inter[-1][1] < threshold, "first_below": below[0] if below else None,
        "crpb": summary.get("cluster_ratio"), "return": summary.get("eval_sparse_return"),
        "wall_s": time.perf_counter() - start,
    }


def fmt(value, digits=4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--activations", nargs="+", default=["relu", "leaky_relu"], choices=sorted(ACTIVATIONS))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(8)))
    parser.add_argument("--iterations", type=int, default=128, help="per run (the full headline run has 480)")
    parser.add_argument("--threshold", type=float, default=1e-5, help="inter-policy distance below which: collapsed")
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side (processes)")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs" / "encoder_collapse", help="run directories")
    parser.add_argument("--override", nargs="*", default=[], help="extra recipe options, key=value")
    args = parser.parse_args()
    if args.iterations < 1:
        parser.error(f"--iterations must be >= 1, got {args.iterations}")
    jobs = [(a, s, args.iterations, args.threshold, args.runs, list(args.override))
            for a in args.activations for s in args.seeds]
    print(cpu_summary(), flush=True)
    # each run uses one torch thread (the recipe default), so runs side by side fill the cores
    with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        rows = list(pool.map(run_one, jobs))
    print(f"\n{args.iterations} iterations per run; collapsed: inter-policy distance < {args.threshold:g} at the "
          f"last update\n")
    print("| φ | seed | inter | intra | collapsed | first below (iteration) | test CRPB | test return | wall s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['activation']} | {r['seed']} | {fmt(r['inter'])} | {fmt(r['intra'])} | "
              f"{'yes' if r['collapsed'] else 'no'} | {r['first_below'] or '-'} | {fmt(r['crpb'])} | "
              f"{fmt(r['return'], 1)} | {r['wall_s']:.0f} |")
    print()
    for activation in args.activations:
        mine = [r for r in rows if r["activation"] == activation]
        print(f"{activation}: {sum(r['collapsed'] for r in mine)} of {len(mine)} collapsed")


if __name__ == "__main__":
    main()
