"""SimpleAgent's strength: 1,000 games against uniform-random play and 1,000 in self-play, in one batch each.

    python benchmarks/simple_agent_strength.py [--games 1000]

The reference (spec §6): 97% wins against random in about 25 steps; self-play 42% / 40.5% / 17.5% in 224 steps.
"""
from __future__ import annotations

import argparse

import torch

from envs.pommerman import SimpleAgent
from envs.pommerman.match import UniformRandomPolicy, play_games


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--games", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    uniform, simple = UniformRandomPolicy(1), SimpleAgent(slot=0, seed=0)
    matches = {
        "SimpleAgent vs uniform random": play_games(args.games, lambda td: simple(uniform(td)), seed=0),
        "SimpleAgent self-play": play_games(args.games, SimpleAgent(slot=(0, 1), seed=1), seed=1),
    }
    print(f"{'match':32s} {'agent 0 wins':>12s} {'agent 1 wins':>12s} {'ties':>6s} {'mean length':>12s}")
    for name, r in matches.items():
        print(f"{name:32s} {r.wins0:12d} {r.wins1:12d} {r.ties:6d} {r.mean_length:12.1f}")


if __name__ == "__main__":
    main()
