"""Forward+backward throughput of P2REncoder against a Euclidean MLP encoder of the same widths.

Both encoders cut trajectories into the same windows; the Euclidean one runs Linear/ReLU layers
of the same widths on each window and mean-pools the valid windows. Each timed call is a forward
pass, a scalar loss and a backward pass; the two encoders alternate within every repeat so both
see the same machine load. Prints medians (trajectories per second) and the cost ratio.

    python benchmarks/encoder_speed.py [--repeats 30] [--threads 1]

One thread by default: on a shared machine, multi-threaded timings mostly measure how long each
op waits for a preempted worker thread. ``--threads 0`` keeps torch's own choice.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from torchrl_p2r import P2REncoder
from torchrl_p2r.matmul_precision import cpu_summary

# (trajectories N, steps T, features F, window W, hidden, embedding d)
CASES = [
    (64, 32, 16, 4, (32, 32), 4),
    (64, 50, 102, 10, (64, 64), 8),  # the recipe's default representation step: 2 policies x 32 segments of 50 steps
    (256, 64, 102, 4, (64, 64), 8),  # Overcooked featurized obs (96) ⊕ one-hot action (6)
    (80, 400, 102, 8, (64, 64), 8),  # one representation step: 10 policies x 8 Overcooked episodes of 400 steps
    (1024, 100, 102, 10, (128, 128), 16),
]


class EuclideanWindowEncoder(nn.Module):
    """The Euclidean counterpart: same windows, an MLP of the same widths, mean over valid windows."""

    def __init__(self, p2r: P2REncoder, hidden, embedding_dim):
        super().__init__()
        self.windows = p2r.module.windows
        widths = [p2r.window * p2r.feature_dim, *hidden]
        layers = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.mlp = nn.Sequential(*layers, nn.Linear(widths[-1], embedding_dim))

    def forward(self, trajectory, mask):
        flat, valid = self.windows(trajectory, mask)
        w = valid.to(flat.dtype).unsqueeze(-1)
        return (self.mlp(flat) * w).sum(-2) / w.sum(-2)


def time_step(fn, trajectory, mask) -> float:
    start = time.perf_counter()
    fn(trajectory, mask).square().sum().backward()
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {cpu_summary()}, torch {torch.__version__}, {torch.get_num_threads()} threads, CPU float32")
    print(f"median of {args.repeats} forward+backward calls each; the encoders alternate\n")
    header = f"{'N':>5} {'T':>4} {'F':>4} {'W':>3} {'hidden':>10} {'d':>3} | {'P2R traj/s':>11} {'Euclid traj/s':>13} | {'P2R/Euclid time':>15}"
    print(header)
    print("-" * len(header))
    for n, t, f, w, hidden, d in CASES:
        torch.manual_seed(0)
        p2r = P2REncoder(f, w, hidden=hidden, embedding_dim=d)
        euclid = EuclideanWindowEncoder(p2r, hidden, d)
        x = torch.randn(n, t, f)
        mask = torch.ones(n, t, dtype=torch.bool)
        mask[: n // 2, 3 * t // 4 :] = False  # some padding, as in real batches
        fns = {"p2r": p2r.embed, "euclid": euclid}
        for fn in fns.values():  # warm-up
            time_step(fn, x, mask)
        times = {k: [] for k in fns}
        for _ in range(args.repeats):
            for k, fn in fns.items():
                times[k].append(time_step(fn, x, mask))
        med = {k: statistics.median(v) for k, v in times.items()}
        print(
            f"{n:>5} {t:>4} {f:>4} {w:>3} {str(hidden):>10} {d:>3} | {n / med['p2r']:>11.0f} {n / med['euclid']:>13.0f} | "
            f"{med['p2r'] / med['euclid']:>14.2f}x"
        )


if __name__ == "__main__":
    main()
