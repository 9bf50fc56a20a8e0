"""What work beside the collection costs it: in a thread of the same process, or in another process.

    python benchmarks/overlap_contention.py                 # the recipe's defaults (LIAM's collection policy)
    python benchmarks/overlap_contention.py method=none

One default batch collected (median of ``--repeats``) alone, then beside a loop of float32 matrix products
(1280 x 512 x 512, about LIAM's update's sizes) run first in a thread of this process, then in a second process
pinned to another core. A product releases the GIL while it runs, so the thread's Python holds it for
microseconds per product; what the thread still costs the collection is every small torch op of the collection
handing the GIL over and back. This is why LIAM's update runs in a second process
(``torchrl_p2r/methods/liam_process.py``) and not in a thread. Extra arguments are recipe options (key=value).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import torch

from torchrl_p2r.config import compose, for_method
from torchrl_p2r.experiment import build_experiment
from torchrl_p2r.methods import METHODS

PRODUCTS = ("import torch\ntorch.set_num_threads(1)\na, b = torch.randn(1280, 512), torch.randn(512, 512)\n"
            "while True:\n    a @ b\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    args, overrides = parser.parse_known_args()
    method = next((o.split("=", 1)[1] for o in overrides if o.startswith("method=")), "liam")
    cfg = compose([f"method={method}", *for_method([o for o in overrides if not o.startswith("method=")], method, METHODS)])
    torch.set_num_threads(cfg.threads)
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit(f"needs two cores, this process may use {cores}")
    os.sched_setaffinity(0, {cores[0]})
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-contention-")))
    collector = exp._make_collector(cfg.num_envs * cfg.steps_per_batch * (3 * args.repeats + 2))
    next(collector)  # warm-up

    def collect() -> float:
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            next(collector)
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    rows = {"alone": collect()}
    stop = threading.Event()

    def products():
        a, b = torch.randn(1280, 512), torch.randn(512, 512)
        while not stop.is_set():
            a @ b

    thread = threading.Thread(target=products)
    thread.start()
    rows["beside a thread of matrix products"] = collect()
    stop.set()
    thread.join()
    other = subprocess.Popen(["taskset", "-c", str(cores[1]), sys.executable, "-c", PRODUCTS])
    time.sleep(2.0)  # its imports
    try:
        rows["beside a process of the same products (other core)"] = collect()
    finally:
        other.kill()
        other.wait()
    collector.shutdown()
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; collection pinned to core {cores[0]}; "
          f"method {method}, {cfg.num_envs} envs x {cfg.steps_per_batch} steps; median of {args.repeats}")
    print("\n| collection of one batch | s | vs alone |\n|---|---|---|")
    for name, seconds in rows.items():
        print(f"| {name} | {seconds:.3f} | {seconds / rows['alone']:.2f}x |")


if __name__ == "__main__":
    main()
