"""Two ways for TorchRL's in-process collector to hand over a batch, side by side for each method.

    python benchmarks/collector_batches.py                  # none and liam at the recipe's defaults
    python benchmarks/collector_batches.py --methods p2r --batches 20 num_envs=256

- TorchRL's default: each step stacked into a buffer the collector reuses for every batch, then a clone of it
  handed over (so that a kept batch is not overwritten by the next);
- the loop's (``experiment.in_process_collector``): ``use_buffers=False, return_same_td=True``, each batch stacked into
  fresh memory and handed over as it is: one copy of the batch fewer, and still no batch aliasing another.

Median milliseconds per batch over ``--batches``, the two collectors alternating batch by batch on the same policy
(collection only: no update between batches). Extra arguments are recipe options (key=value).
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector

from torchrl_p2r.config import compose, for_method
from torchrl_p2r.experiment import build_experiment, in_process_collector
from torchrl_p2r.matmul_precision import cpu_summary
from torchrl_p2r.methods import METHODS

WAYS = {"TorchRL's default: reused buffer + clone": Collector,
        "fresh stack, handed over (the loop's)": in_process_collector}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=["none", "liam"], choices=list(METHODS))
    parser.add_argument("--batches", type=int, default=12, help="timed batches per way (after 2 warm-up ones)")
    args, overrides = parser.parse_known_args()
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; torch threads 1\n")
    print("| method | " + " | ".join(WAYS) + " |\n|---|" + "---|" * len(WAYS))
    for method in args.methods:
        # no step stream: it is armed by the loop batch by batch, and two collectors cannot share one
        cfg = compose([f"method={method}", *for_method([*overrides, "overlap_representation=false"], method, METHODS)])
        torch.set_num_threads(cfg.threads)
        cfg.frames = cfg.num_envs * cfg.steps_per_batch * (args.batches + 2)
        exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-collector-")))
        common = dict(frames_per_batch=exp.frames_per_batch, total_frames=cfg.frames, device="cpu",
                      storing_device="cpu", auto_register_policy_transforms=False)
        collectors = {name: make(exp.make_env(cfg.num_envs, cfg.seed), exp.collection_policy(), **common)
                      for name, make in WAYS.items()}
        batches = {name: iter(c) for name, c in collectors.items()}
        times: dict[str, list[float]] = {name: [] for name in WAYS}
        for i in range(args.batches + 2):
            for name, it in batches.items():
                start = time.perf_counter()
                next(it)
                if i >= 2:
                    times[name].append(time.perf_counter() - start)
        print(f"| {method} | " + " | ".join(f"{1e3 * statistics.median(t):.1f}" for t in times.values()) + " |")
        for collector in collectors.values():
            collector.shutdown()


if __name__ == "__main__":
    main()
