"""What LIAM's update costs the collection running beside it (in a thread or in another process), and whether the
collection can hand part of its own online step to the second core.

    python benchmarks/overlap_contention.py
    python benchmarks/overlap_contention.py num_envs=64
    python benchmarks/overlap_contention.py --loop 5    # the two designs below in the recipe's loop, against none

One default batch of LIAM's collection (median of ``--repeats``) timed alone, then beside LIAM's update running
over and over on a collected batch (``liam_update``, the authors' schedule: 10 chunks of 5 steps, an Adam step
each), first in a thread of this process, then in a second process; the collection is pinned to one core and the
update to the other either way. Also beside a thread of plain float32 matrix products (1280 x 512 x 512), which
hold the GIL for microseconds each. The update's ~1,000 small ops per chunk each take and give back the GIL, and
the collection's own small ops wait for it: that is why LIAM's update runs in a second process
(``torchrl_p2r/methods/liam_process.py``). Every thread started here sets one intra-op thread itself: a thread
started later does not inherit ``torch.set_num_threads``, and its sgemm would use one OpenMP thread per core.

Then the other way round: can the collection hand part of its own online LSTM step to the second core? Two designs
that were tried, each timed alone and beside the update's second process (the loop's situation): the step's rows
in two halves, one half computed by a thread on the other core (``encoder.step`` on each half, bit-identical
here), and the next step's recurrent product (b + W_hh h) started on such a thread as soon as h is known, so that
it runs beside the actor and the env step (the same cell, summed in another order: not bit-identical to the
package's step). With ``--loop N``, instead of the table: the recipe's loop (``pipeline_profile.run_loop``, nothing
pinned, as the package runs it) for ``none``, LIAM with the package's step and LIAM with each design, N rounds in
alternating order, each LIAM variant's median iteration over that round's ``none``. Extra arguments are recipe
options (key=value).
"""
from __future__ import annotations

import argparse
import concurrent.futures
import functools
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
from torchrl_p2r.encoders.liam import LIAMOnlineEncoder, _set_next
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


def one_intra_op_thread(core: int | None = None) -> None:
    """A new thread's set-up: one intra-op thread (``torch.set_num_threads`` in the main thread does not reach a
    thread started later, where MKL's sgemm would use one OpenMP thread per core), pinned to ``core`` if given."""
    torch.set_num_threads(1)
    if core is not None:
        os.sched_setaffinity(0, {core})  # this thread only (Linux)


def pinned_pool(core: int | None) -> concurrent.futures.ThreadPoolExecutor:
    return concurrent.futures.ThreadPoolExecutor(1, initializer=one_intra_op_thread, initargs=(core,))


def halves_on_a_thread(online: LIAMOnlineEncoder, core: int | None):
    """``online.encoder.step`` with its rows in two halves, the second computed by a thread on ``core`` (None: any)."""
    pool, step = pinned_pool(core), online.encoder.step
    other_step = torch.no_grad()(step)  # grad mode is per thread

    def split(obs, prev, h, c):
        m = obs.shape[0] // 2
        other = pool.submit(other_step, obs[m:], prev[m:], h[m:], c[m:])
        first = step(obs[:m], prev[:m], h[:m], c[:m])
        return tuple(torch.cat(pair) for pair in zip(first, other.result()))
    return split


def recurrent_ahead_on_a_thread(online: LIAMOnlineEncoder, core: int | None):
    """``online._forward_step`` that starts the next step's ``b + W_hh h`` on a thread on ``core`` (kept only while
    the state handed back is the one it was started on: same storage, no write since)."""
    pool, enc, pending = pinned_pool(core), online.encoder, {}
    recurrent = torch.no_grad()(torch.addmm)

    def forward(tensordict):
        E, A, H = tensordict.shape, online.n_agents, enc.hidden
        n = E.numel()
        obs = tensordict.get(online.observation_key).reshape(n * A, -1)
        h = tensordict.get(online.hidden_key).reshape(n * A, H)
        c = tensordict.get(online.cell_key).reshape(n * A, H)
        prev = tensordict.get(online.prev_action_key).reshape(n * A)
        w, b = enc.lstm.weight_hh_l0, enc.lstm.bias_ih_l0 + enc.lstm.bias_hh_l0
        ahead = pending.pop("ahead", None)
        gates_h = ahead[0].result() if ahead is not None and ahead[1] == (h.data_ptr(), h._version) else torch.addmm(b, h, w.t())
        is_init = tensordict.get(online.is_init_key)
        if is_init.any():
            reset = is_init.reshape(n, -1).any(-1).repeat_interleave(A)
            keep = (~reset).unsqueeze(-1)
            gates_h, c, prev = torch.where(keep, gates_h, b), torch.where(keep, c, 0.0), torch.where(reset, -1, prev)
        gates = torch.addmm(gates_h, enc.features(obs, prev, 1), enc.lstm.weight_ih_l0.t())
        i, f, g, o = gates.chunk(4, -1)
        c = torch.addcmul(f.sigmoid() * c, i.sigmoid(), g.tanh())
        h = o.sigmoid() * c.tanh()
        pending["ahead"] = (pool.submit(recurrent, b, h, w.t()), (h.data_ptr(), h._version))
        tensordict.set(online.embedding_key, enc.head(h).reshape(*E, A, -1))
        _set_next(tensordict, online.hidden_key, h.reshape(*E, A, H))
        _set_next(tensordict, online.cell_key, c.reshape(*E, A, H))
        return tensordict
    forward.pending = pending  # cleared between runs: a freed state's storage can be reused by the next one
    return forward


def in_the_loop(rounds: int, iterations: int, overrides: list[str]) -> None:
    """The module docstring's ``--loop``: every LIAM online module the loop builds gets the design on first use."""
    from pipeline_profile import run_loop  # a sibling script

    package = LIAMOnlineEncoder._forward_step

    def install(design) -> None:
        made = {}

        def forward(self, tensordict):
            if id(self) not in made:
                if design is halves_on_a_thread:
                    self.encoder.step = design(self, None)
                    made[id(self)] = functools.partial(package, self)
                else:
                    made[id(self)] = design(self, None)
            return made[id(self)](tensordict)
        LIAMOnlineEncoder._forward_step = package if design is None else forward

    variants = {"none": ("none", None), "liam, the package's step": ("liam", None),
                "liam, rows in two halves, one on a thread": ("liam", halves_on_a_thread),
                "liam, next recurrent product ahead on a thread": ("liam", recurrent_ahead_on_a_thread)}
    seconds = {name: [] for name in variants}
    for r in range(rounds):
        for name in (list(variants) if r % 2 == 0 else list(variants)[::-1]):
            method, design = variants[name]
            install(design)
            try:
                out = run_loop(method, iterations, overrides)
            finally:
                install(None)
            seconds[name].append(statistics.median(a + b for a, b in zip(out["collect"], out["train"])))
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; the recipe's loop, "
          f"{iterations} iterations per run (the first left out), {rounds} rounds; nothing pinned")
    print("\n| variant | iteration s (median of rounds) | vs none (median of rounds) | rounds |\n|---|---|---|---|")
    for name, values in seconds.items():
        ratios = [v / n for v, n in zip(values, seconds["none"])]
        print(f"| {name} | {statistics.median(values):.3f} | {statistics.median(ratios):.2f}x | "
              f"{', '.join(f'{x:.2f}' for x in ratios)} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--loop", type=int, default=0, metavar="ROUNDS",
                        help="instead of the table, the designs in the recipe's loop against none, this many rounds")
    parser.add_argument("--loop-iterations", type=int, default=8)
    args, overrides = parser.parse_known_args()
    if args.loop:
        return in_the_loop(args.loop, args.loop_iterations, overrides)
    cfg = compose(["method=liam", *for_method(overrides, "liam", METHODS)])
    torch.set_num_threads(cfg.threads)
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit(f"needs two cores, this process may use {cores}")
    os.sched_setaffinity(0, {cores[0]})  # this thread (and the threads it starts, unless they move)
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-contention-")))
    collector = exp._make_collector(cfg.num_envs * cfg.steps_per_batch * (8 * args.repeats + 2))  # eight timed rows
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
            one_intra_op_thread(cores[1])  # the other core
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
    online = exp.method.online  # the collection policy's module
    package_step, package_forward = online.encoder.step, online._forward_step
    split, ahead = halves_on_a_thread(online, cores[1]), recurrent_ahead_on_a_thread(online, cores[1])

    def variants(suffix: str) -> dict[str, float]:
        """The package's step, then the two designs of the module docstring, on the same collector."""
        out = {f"rows in two halves, one on a thread on the other core{suffix}": None,
               f"next recurrent product ahead on a thread on the other core{suffix}": None}
        for name, patch in zip(out, ({"step": split}, {"_forward_step": ahead})):
            for attribute, value in patch.items():
                setattr(online.encoder if attribute == "step" else online, attribute, value)
            try:
                out[name] = collect()
            finally:
                online.encoder.step, online._forward_step = package_step, package_forward
                ahead.pending.clear()
        return out

    probe = batch[:, 0].clone()  # one step's input for every env: the halves' result against the package's
    with torch.no_grad():
        whole = LIAMOnlineEncoder._forward_step(online, probe.clone())
        online.encoder.step = split
        halves = LIAMOnlineEncoder._forward_step(online, probe.clone())
        online.encoder.step = package_step
    identical = torch.equal(whole[online.embedding_key], halves[online.embedding_key])
    rows = {"alone": collect(), **variants(", alone"),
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
        rows.update(variants(", beside LIAM's update in a second process"))
    finally:
        child.kill()
        child.wait()
    collector.shutdown()
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; collection on core "
          f"{cores[0]}, the work beside it on core {cores[1]}; {cfg.num_envs} envs x {cfg.steps_per_batch} steps; "
          f"median of {args.repeats}; "
          f"one LIAM update alone {update_s:.3f} s; the halves' embeddings bit-identical to one step's: {identical}")
    print("\n| LIAM's collection of one batch | s | vs alone |\n|---|---|---|")
    for name, seconds in rows.items():
        print(f"| {name} | {seconds:.3f} | {seconds / rows['alone']:.2f}x |")


if __name__ == "__main__":
    main()
