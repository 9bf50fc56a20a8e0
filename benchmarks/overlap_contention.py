"""What LIAM's update costs the collection running beside it: in a thread of the same process, or in another process.

    python benchmarks/overlap_contention.py
    python benchmarks/overlap_contention.py num_envs=64

One default batch of LIAM's collection (median of ``--repeats``) timed alone, then beside LIAM's update running
over and over on a collected batch (``liam_update``, the authors' schedule: 10 chunks of 5 steps, an Adam step
each), first in a thread of this process, then in a second process; the collection is pinned to one core and the
update to the other either way. Also beside a thread of plain float32 matrix products (1280 x 512 x 512), which
hold the GIL for microseconds each. The update's ~1,000 small ops per chunk each take and give back the GIL, and
the collection's own small ops wait for it: that is why LIAM's update runs in a second process
(``torchrl_p2r/methods/liam_process.py``). Extra arguments are recipe options (key=value).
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
from torchrl_p2r.matmul_precision import cpu_summary
from torchrl_p2r.methods import METHODS
from torchrl_p2r.objectives.liam import liam_update

CHILD = """
import os, sys, torch
from torchrl_p2r.objectives.liam import liam_update
os.sched_setaffinity(0, {{{core}}})
torch.set_num_threads(1)
build, batch = torch.load({path!r}, weights_only=False)
loss, optimizer = build()
print("ready", flush=True)
while True:
    liam_update(loss, optimizer, batch)
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    args, overrides = parser.parse_known_args()
    cfg = compose(["method=liam", *for_method(overrides, "liam", METHODS)])
    torch.set_num_threads(cfg.threads)
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit(f"needs two cores, this process may use {cores}")
    os.sched_setaffinity(0, {cores[0]})  # this thread (and the threads it starts, unless they move)
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-contention-")))
    collector = exp._make_collector(cfg.num_envs * cfg.steps_per_batch * (4 * args.repeats + 2))
    batch = next(collector).reshape(cfg.num_envs, -1)

    def collect() -> float:
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            next(collector)
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    def beside_thread(work) -> float:
        stop = threading.Event()

        def loop():
            os.sched_setaffinity(0, {cores[1]})  # this thread only (Linux): the other core
            state = work()
            while not stop.is_set():
                state()

        thread = threading.Thread(target=loop)
        thread.start()
        time.sleep(0.5)
        try:
            return collect()
        finally:
            stop.set()
            thread.join()

    def update():
        loss, optimizer = exp.method.build()
        return lambda: liam_update(loss, optimizer, batch)

    def products():
        a, b = torch.randn(1280, 512), torch.randn(512, 512)
        return lambda: a @ b

    start = time.perf_counter()
    update()()
    update_s = time.perf_counter() - start
    rows = {"alone": collect(),
            "beside LIAM's update in a thread": beside_thread(update),
            "beside matrix products in a thread": beside_thread(products)}
    path = Path(tempfile.mkdtemp(prefix="p2r-contention-")) / "work.pt"
    torch.save((exp.method.build, batch), path)
    child = subprocess.Popen([sys.executable, "-c", CHILD.format(core=cores[1], path=str(path))], stdout=subprocess.PIPE,
                             text=True)
    try:
        child.stdout.readline()
        time.sleep(0.5)
        rows["beside LIAM's update in a second process"] = collect()
    finally:
        child.kill()
        child.wait()
    collector.shutdown()
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; collection on core "
          f"{cores[0]}, the work beside it on core {cores[1]}; {cfg.num_envs} envs x {cfg.steps_per_batch} steps; "
          f"median of {args.repeats}; "
          f"one LIAM update alone {update_s:.3f} s")
    print("\n| LIAM's collection of one batch | s | vs alone |\n|---|---|---|")
    for name, seconds in rows.items():
        print(f"| {name} | {seconds:.3f} | {seconds / rows['alone']:.2f}x |")


if __name__ == "__main__":
    main()
