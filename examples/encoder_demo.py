"""P2R in a few seconds: embed trajectories of random policies and watch them separate.

A small random MDP (states, actions, random transitions) is played by a few random stochastic
policies. Each trajectory is a sequence of (one-hot state ⊕ one-hot action) steps. P2REncoder is
trained with P2RLoss and a Riemannian optimiser on fresh trajectories each step; CRPB (eq. 15) is
measured on held-out trajectories before and after (lower is better; < 1 means the embedding
identifies the policy).

    python examples/encoder_demo.py [--policies 5] [--seconds 10] [--mode ens]
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl_p2r import P2REncoder, P2RLoss, crpb, riemannian_optimizer
from torchrl_p2r.synthetic import random_mdp, sample_trajectories


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policies", type=int, default=5)
    parser.add_argument("--states", type=int, default=6)
    parser.add_argument("--actions", type=int, default=4)
    parser.add_argument("--steps", type=int, default=24, help="trajectory length T")
    parser.add_argument("--window", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=10.0, help="training time budget")
    parser.add_argument("--mode", choices=["con", "dis", "ens"], default="ens")
    parser.add_argument("--lr", type=float, default=1e-2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)  # the tensors are small: extra threads only add synchronisation

    gen = torch.Generator().manual_seed(args.seed)
    torch.manual_seed(args.seed)
    transitions, policies = random_mdp(args.states, args.actions, args.policies, gen)
    encoder = P2REncoder(args.states + args.actions, args.window, hidden=(32, 32), embedding_dim=4)
    loss = P2RLoss(encoder, mode=args.mode)
    optimizer = riemannian_optimizer(encoder, lr=args.lr)
    held_out = sample_trajectories(transitions, policies, 20, args.steps, torch.Generator().manual_seed(args.seed + 1000))

    def measure():
        with torch.no_grad():
            return crpb(encoder(held_out)["embedding"], held_out["policy_id"], encoder.c)

    print(f"{args.policies} policies, trajectories of {args.steps} steps, mode={args.mode}")
    print(f"held-out CRPB before training: {measure():.3f}")
    start, iteration = time.monotonic(), 0
    while time.monotonic() - start < args.seconds:
        out = loss(sample_trajectories(transitions, policies, 8, args.steps, gen))
        objective = sum(v for k, v in out.items() if k.startswith("loss_"))
        optimizer.zero_grad()
        objective.backward()
        optimizer.step()
        iteration += 1
        if iteration % 50 == 0:
            print(
                f"  step {iteration:4d}  loss {float(objective.detach()):7.3f}  "
                f"intra {float(out['distance_intra']):.2f}  inter {float(out['distance_inter']):.2f}"
            )
    try:
        after = f"{measure():.3f}"
    except ValueError as err:  # "con" alone can collapse every embedding onto one point
        after = f"undefined ({err})"
    print(f"held-out CRPB after {iteration} steps ({time.monotonic() - start:.1f} s): {after}")


if __name__ == "__main__":
    main()
