"""The PettingZoo face of one game."""
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from envs.overcooked import OvercookedParallelEnv
from envs.overcooked.conformance import read_episodes
from test_overcooked_env import CONFORMANCE


@pytest.mark.parametrize("observation", ["featurized", "lossless"])
def test_parallel_api_test_passes(observation):
    parallel_api_test(OvercookedParallelEnv("asymmetric_advantages", observation=observation), num_cycles=500)


def test_a_recorded_game_through_pettingzoo():
    ep = read_episodes(CONFORMANCE / "greedy" / "cramped_room.jsonl.gz")[0]
    env = OvercookedParallelEnv("cramped_room", shaping=0.0)
    obs, infos = env.reset(seed=0)
    assert obs["player_0"].dtype == np.float32 and obs["player_0"].shape == (96,)
    sparse_return = 0.0
    for t, s in enumerate(ep.steps):
        assert [obs[a].tolist() for a in env.possible_agents] == s["obs"]["featurize"], t
        obs, rew, term, trunc, info = env.step({"player_0": s["action"][0], "player_1": s["action"][1]})
        assert [info[a]["shaped_reward"] for a in env.possible_agents] == s["shaped_by_agent"]
        assert rew["player_0"] == rew["player_1"] == s["sparse"]  # shaping 0: the team's sparse reward
        sparse_return += rew["player_0"]
        assert all(trunc.values()) == (t == len(ep.steps) - 1) and not any(term.values())
    assert sparse_return == ep.final["return_sparse"] and env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"player_0": 0, "player_1": 0})


def test_bad_actions_and_render_modes():
    env = OvercookedParallelEnv("cramped_room")
    env.reset()
    with pytest.raises(ValueError, match="missing \\['player_1'\\]"):
        env.step({"player_0": 0})
    with pytest.raises(ValueError, match="0..5, got \\[7\\]"):
        env.step({"player_0": 0, "player_1": 7})
    with pytest.raises(ValueError, match="render_mode must be one of"):
        OvercookedParallelEnv("cramped_room", render_mode="human")
