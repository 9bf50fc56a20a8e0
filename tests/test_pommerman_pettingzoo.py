"""The PettingZoo face passes parallel_api_test; ASCII and RGB renders show the board."""
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from envs.pommerman import PommermanEnv, PommermanParallelEnv
from envs.pommerman.render import render_ascii, render_rgb


def test_parallel_api():
    parallel_api_test(PommermanParallelEnv(), num_cycles=300)


def test_parallel_env_plays_to_the_end_with_reference_rewards():
    env = PommermanParallelEnv()
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(800):
        assert all(env.observation_space(a).contains(o) for a, o in obs.items())
        obs, rewards, terms, truncs, infos = env.step({a: int(rng.integers(6)) for a in env.agents})
        if not env.agents:
            break
    assert not env.agents
    assert sorted(rewards.values()) in ([-1.0, 1.0], [0.0, 0.0], [-1.0, -1.0])
    assert {i["result"] for i in infos.values()} <= {"Win", "Tie"}
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"agent_0": 0, "agent_1": 0})


def test_parallel_env_rejects_bad_actions():
    env = PommermanParallelEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="allowed: integers 0..5"):
        env.step({"agent_0": 7, "agent_1": 0})
    with pytest.raises(ValueError, match="lack"):
        env.step({"agent_0": 0})


def test_renders():
    env = PommermanEnv(num_envs=2, seed=0)
    text = render_ascii(env.game_state, 1)
    rows = text.splitlines()[:8]
    assert len(rows) == 8 and all(len(r) == 8 for r in rows)
    assert rows[1][1] == "0" and rows[6][6] == "1" and sum(r.count("#") for r in rows) == 16
    image = render_rgb(env.game_state, 0, cell_pixels=4)
    assert image.shape == (32, 32, 3) and image.dtype == np.uint8
    assert not np.array_equal(image[4:8, 4:8], image[24:28, 24:28])  # the two agents have their own colours
    with pytest.raises(IndexError, match="out of range"):
        render_ascii(env.game_state, 2)
    pz = PommermanParallelEnv(render_mode="rgb_array")
    pz.reset(seed=0)
    assert pz.render().shape == (128, 128, 3)
