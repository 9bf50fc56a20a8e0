"""Steps/s of the reference overcooked-ai 1.1.0 with the 2019 pot rule; runs inside benchmarks/.reference_venv.

Called by benchmarks/env_speed.py; prints one JSON line per batch size. A batch of E reference games is E
OvercookedEnv objects stepped in a Python loop (the reference has no batched form). Each step is the gym wrapper's
work: OvercookedEnv.step on a uniformly random joint action, then the observation of both players; a game is
reset (OvercookedEnv.reset, as the wrapper does) when it is done at the horizon.
"""
import argparse
import gzip
import json
import time

import numpy as np
from overcooked_ai_py.mdp.actions import Action
from overcooked_ai_py.mdp.overcooked_env import OvercookedEnv
from overcooked_ai_py.mdp.overcooked_mdp import OvercookedGridworld

LAYOUT_FILES = {"cramped_room": "cramped_room", "asymmetric_advantages": "asymmetric_advantages",
                "coordination_ring": "coordination_ring", "forced_coordination": "forced_coordination",
                "counter_circuit": "counter_circuit_o_1order"}
SHAPING = {"PLACEMENT_IN_POT_REW": 3, "DISH_PICKUP_REWARD": 3, "SOUP_PICKUP_REWARD": 5,
           "DISH_DISP_DISTANCE_REW": 0, "POT_DISTANCE_REW": 0, "SOUP_DISTANCE_REW": 0}


class OldDynamicsGridworld(OvercookedGridworld):
    """Spec §3.4: no cooking by INTERACT; a pot with 3 ingredients starts cooking by itself. A module-level class,
    so that the planner can pickle the MDP."""

    def soup_to_be_cooked_at_location(self, state, pos):
        return False

    def step_environment_effects(self, state):
        state.timestep += 1
        for obj in state.objects.values():
            if obj.name == "soup":
                if not obj.is_cooking and not obj.is_ready and len(obj.ingredients) == 3:
                    obj.begin_cooking()
                if obj.is_cooking:
                    obj.cook()


def make_env(layout):
    mdp = OvercookedGridworld.from_layout_name(LAYOUT_FILES[layout], rew_shaping_params=SHAPING)
    mdp.__class__ = OldDynamicsGridworld
    env = OvercookedEnv.from_mdp(mdp, horizon=400, info_level=0)
    env.mlam  # build (or load) the planner once, outside the timing
    return env


def run(layout, batch, observation, seconds, seed):
    rng = np.random.default_rng(seed)
    envs = [make_env(layout) for _ in range(batch)]
    observe = {"featurized": lambda env: env.featurize_state_mdp(env.state),
               "lossless": lambda env: env.lossless_state_encoding_mdp(env.state)}[observation]
    steps, start = 0, time.perf_counter()
    while True:
        actions = rng.integers(0, 6, size=(batch, 2))
        for env, (a0, a1) in zip(envs, actions):
            _, _, done, _ = env.step((Action.INDEX_TO_ACTION[a0], Action.INDEX_TO_ACTION[a1]))
            observe(env)
            if done:
                env.reset()
                observe(env)
        steps += batch
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed, steps, elapsed


def verify(path):
    """Replay the first episode of a conformance recording (spec §11) in this reference setup; returns the number of
    steps whose featurized observations or shaped rewards differ, or whose episode return differs (0 = the same)."""
    with gzip.open(path, "rt") as f:
        lines = [json.loads(line) for line in f]
    header = lines[0]
    env = make_env(header["layout"])
    bad, sparse_return = 0, 0
    for rec in lines[1:1 + header["horizon"]]:
        features = [list(map(int, x)) for x in env.featurize_state_mdp(env.state)]
        _, sparse, _, info = env.step(tuple(Action.INDEX_TO_ACTION[a] for a in rec["action"]))
        sparse_return += sparse
        bad += features != rec["obs"]["featurize"] or list(info["shaped_r_by_agent"]) != rec["shaped_by_agent"]
    final = lines[1 + header["horizon"]]
    return bad + (sparse_return != final["return_sparse"])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--verify", help="a conformance recording to replay first; exits 1 if this setup differs")
    parser.add_argument("--layout", default="cramped_room")
    parser.add_argument("--batch", type=int, nargs="+", default=[1])
    parser.add_argument("--observation", choices=["featurized", "lossless"], default="featurized")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.verify:
        mismatches = verify(args.verify)
        print(json.dumps({"verify": args.verify, "mismatches": mismatches}), flush=True)
        if mismatches:
            raise SystemExit(1)
    for batch in args.batch:
        rates = [run(args.layout, batch, args.observation, args.seconds, seed)[0] for seed in range(args.repeats)]
        print(json.dumps({"batch": batch, "observation": args.observation, "rates": rates}), flush=True)


if __name__ == "__main__":
    main()
