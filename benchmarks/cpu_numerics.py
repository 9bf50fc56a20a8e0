"""What this CPU does to the loop's numbers and speed: bfloat16 products, the activations, MKL's reproducibility.

    python benchmarks/cpu_numerics.py
    python benchmarks/cpu_numerics.py --repeats 9 --skip-ratio   # the timings only (the ratio part takes ~30 s)

Three tables, one intra-op thread:

1. Pommerman's first layer (population 10: ``[10, 400, 1641] x [10, 1641, 64]``, ``torch.baddbmm``) in float32 and
   in bfloat16, milliseconds, median of ``--repeats``: bfloat16 pays only on bfloat16 units (AVX512-BF16, AMX), which
   is why ``model.matmul_dtype=bfloat16`` resolves to float32 without them (``torchrl_p2r/matmul_precision.py``).
2. The activations of the policies and of LIAM's LSTM cell on a ``[256, 128]`` float32 tensor, nanoseconds per
   element, median of ``--repeats``.
3. PPO's first epoch at the recipe's defaults (``method=none``, population 2, and population 10 at 120 envs): the
   largest ``|log-prob recomputed on PPO's minibatches - log-prob collected|``, each in a fresh process with
   ``MKL_CBWR`` unset (MKL's default) and with ``AUTO,STRICT`` (what importing the package sets). 0 means the first
   epoch's ratio is exactly 1.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RATIO_CHILD = """
import sys, tempfile, torch
from pathlib import Path
from torchrl_p2r.config import compose
from torchrl_p2r.experiment import build_experiment

def main():
    torch.set_num_threads(1)
    cfg = compose(sys.argv[1:])
    cfg.frames = cfg.num_envs * cfg.steps_per_batch
    exp = build_experiment(cfg, Path(tempfile.mkdtemp(prefix="p2r-numerics-")))
    collector = exp._make_collector(cfg.frames)
    batch = next(collector).reshape(cfg.num_envs, -1)
    collector.shutdown()
    exp.iteration = 1
    data = exp._ppo_data(batch)
    size = data.rows_per_policy // cfg.ppo.minibatches
    order = torch.randperm(data.rows_per_policy, generator=torch.Generator().manual_seed(0))
    worst = 0.0
    with torch.no_grad():
        for m in range(cfg.ppo.minibatches):
            index = order[m * size:(m + 1) * size]
            gap = exp.loss.action_log_probs(data, index) - data.log_prob.index_select(1, index)
            worst = max(worst, gap.abs().max().item())
    print(worst)

if __name__ == "__main__":
    main()
"""
RATIO_CASES = {"population 2 (defaults)": ["method=none"],
               "population 10, 120 envs": ["method=none", "population=10", "num_envs=120"]}


def median_of(fn, repeats: int, inner: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - start) / inner)
    return statistics.median(times)


def first_epoch_gap(overrides: list[str], cbwr: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    env["MKL_CBWR"] = "" if cbwr is None else cbwr  # an empty value: MKL's default, and the package keeps it
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "ratio.py"
        script.write_text(RATIO_CHILD)
        proc = subprocess.run([sys.executable, str(script), *overrides], env=env, capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    if proc.returncode != 0:
        return f"failed: {proc.stderr.strip().splitlines()[-1]}"
    return f"{float(proc.stdout.split()[-1]):.3g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per row (the median is printed)")
    parser.add_argument("--skip-ratio", action="store_true", help="leave out table 3 (two runs of a batch per case)")
    args = parser.parse_args()

    import torch

    from torchrl_p2r.matmul_precision import cpu_summary

    torch.set_num_threads(1)
    print(f"machine: {cpu_summary()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; torch threads 1\n")

    x, w, b = torch.randn(10, 400, 1641), torch.randn(10, 1641, 64), torch.randn(10, 1, 64)
    f32 = median_of(lambda: torch.baddbmm(b, x, w), args.repeats, 5)
    xb, wb, bb = x.bfloat16(), w.bfloat16(), b.bfloat16()
    bf16 = median_of(lambda: torch.baddbmm(bb, xb, wb), args.repeats, 1)
    print("| Pommerman's first layer | ms |\n|---|---|")
    print(f"| float32 | {1e3 * f32:.1f} |\n| bfloat16 | {1e3 * bf16:.1f} ({bf16 / f32:.1f}x) |\n")

    t = torch.randn(256, 128)
    print("| activation on [256, 128] float32 | ns per element |\n|---|---|")
    for name, fn in (("tanh", torch.tanh), ("sigmoid", torch.sigmoid), ("exp", torch.exp), ("relu", torch.relu)):
        print(f"| {name} | {1e9 * median_of(lambda: fn(t), args.repeats, 2000) / t.numel():.2f} |")

    if not args.skip_ratio:
        print("\n| PPO's first epoch, max abs log-ratio | MKL_CBWR unset | MKL_CBWR=AUTO,STRICT |\n|---|---|---|")
        for name, overrides in RATIO_CASES.items():
            print(f"| {name} | {first_epoch_gap(overrides, None)} | {first_epoch_gap(overrides, 'AUTO,STRICT')} |",
                  flush=True)


if __name__ == "__main__":
    main()
