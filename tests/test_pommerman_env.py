"""PommermanEnv: specs, partial resets, a collector, observations and clear errors on bad input."""
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs

from torchrl.data import Categorical, OneHot

from envs.pommerman import PommermanEnv, PommermanParallelEnv
from envs.pommerman import constants as C
from envs.pommerman.board_generator import CORNER_BLOCKS, agent_cells
from envs.pommerman.forward_model import step
from envs.pommerman.observations import (FEATURIZED_DIM, FEATURIZED_SCALE, STATE_DIM, STATE_SCALE, bomb_maps,
                                        decode_state, featurized, global_state)
from envs.pommerman import numba_observations
from envs.pommerman.numba_observations import observe
from envs.pommerman.state import MalformedStateError, load_records, to_records

DATA = Path(__file__).resolve().parent / "data" / "pommerman"


def _recorded_states():
    lines = (DATA / "simple2_seed1.jsonl").read_text().splitlines()
    return [json.loads(line)["state"] for line in lines[::25]]


@pytest.mark.parametrize("categorical_actions", [True, False])
@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("observation", ["featurized", "planes"])
def test_check_env_specs(observation, backend, categorical_actions):
    env = PommermanEnv(num_envs=6, seed=0, observation=observation, backend=backend,
                       categorical_actions=categorical_actions)
    check_env_specs(env, break_when_any_done="both")
    spec = env.full_action_spec_unbatched[env.action_key]
    assert isinstance(spec, Categorical if categorical_actions else OneHot)
    assert spec.shape == ((2,) if categorical_actions else (2, 6))


def test_multi_agent_conventions_as_torchrl_wrappers_have_them():
    env = PommermanEnv(num_envs=3, seed=0)
    assert env.group_map == {"agents": ["agent_0", "agent_1"]} and env.n_agents == 2
    assert env.reward_key == ("agents", "reward")
    assert PommermanParallelEnv().possible_agents == env.group_map["agents"]


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_one_hot_actions_play_the_same_games(backend):
    indices, one_hot = (PommermanEnv(num_envs=8, seed=2, backend=backend, categorical_actions=c) for c in (True, False))
    gen = torch.Generator().manual_seed(0)
    td_i, td_o = indices.reset(), one_hot.reset()
    for _ in range(100):
        a = torch.randint(0, 6, (8, 2), generator=gen)
        td_i["agents", "action"] = a
        td_o["agents", "action"] = torch.nn.functional.one_hot(a, 6)
        step_i, td_i = indices.step_and_maybe_reset(td_i)
        step_o, td_o = one_hot.step_and_maybe_reset(td_o)
        assert (step_i["next"] == step_o["next"]).all()
    td_o["agents", "action"] = torch.zeros(8, 2, 6, dtype=torch.long)
    with pytest.raises(ValueError, match="one-hot rows.*env 0, agent 'agent_0'"):
        one_hot.step(td_o)


def test_constructor_seed_equals_set_seed():
    """PommermanEnv(seed=s).reset() starts the games that set_seed(s) then reset() start (before: the constructor
    took the first boards, so its first reset played the second ones)."""
    first = PommermanEnv(num_envs=2, seed=5).reset()
    env = PommermanEnv(num_envs=2, seed=5)
    env.set_seed(5)
    assert (env.reset() == first).all()
    other = PommermanEnv(num_envs=2, seed=1)
    other.set_seed(5)
    assert (other.reset() == first).all()


def _play_in_lockstep(envs, steps: int):
    """Two envs of as many games played with the same random actions, asserting equal transitions and game states at
    every step (resets included); returns the games finished and the first env's last output."""
    tds = [env.reset() for env in envs]
    gen = torch.Generator().manual_seed(1)
    done = 0
    for t in range(steps):
        action = torch.randint(0, 6, (envs[0].batch_size[0], 2), generator=gen)
        transitions = []
        for i, env in enumerate(envs):
            tds[i]["agents", "action"] = action
            transition, tds[i] = env.step_and_maybe_reset(tds[i])
            transitions.append(transition)
        assert (transitions[0] == transitions[1]).all(), f"step {t}: the transitions differ"
        assert (envs[0].game_state == envs[1].game_state).all(), f"step {t}: the game states differ"
        done += int(transitions[0]["next", "done"].sum())
    return done, tds[0]


@pytest.mark.parametrize("observation", ["featurized", "planes"])
def test_backends_play_identical_games(observation):
    """The compiled CPU backend and the tensor step give the same transitions, resets included, bit for bit."""
    envs = [PommermanEnv(num_envs=48, seed=5, observation=observation, backend=b) for b in ("numba", "torch")]
    done, td = _play_in_lockstep(envs, 300)
    assert done > 48  # games ended and restarted along the way
    assert (td["agents", "observation"].flatten(2)[..., 8 * 64:9 * 64] > 0).any()  # with bombs on the boards


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_numba_backend_rejects_other_devices():
    with pytest.raises(ValueError, match="CPU only"):
        PommermanEnv(num_envs=2, device="cuda", backend="numba")


def test_unknown_backends_are_refused():
    with pytest.raises(ValueError, match="allowed"):
        PommermanEnv(num_envs=2, backend="jax")


def test_keys_and_shapes():
    env = PommermanEnv(num_envs=5, seed=0)
    td = env.reset()
    assert td["agents", "observation"].shape == (5, 2, FEATURIZED_DIM)
    assert td["state"].shape == (5, STATE_DIM)
    spec = env.full_action_spec[env.action_key]
    assert spec.shape == (5, 2) and spec.dtype == torch.int64 and spec.n == 6
    td["agents", "action"] = torch.zeros(5, 2, dtype=torch.long)
    out = env.step(td)["next"]
    assert out["agents", "reward"].shape == (5, 2, 1)
    for key in ("done", "terminated", "truncated"):
        assert out[key].shape == (5, 1) and out[key].dtype == torch.bool


def test_seeded_rollouts_are_deterministic():
    rollouts = []
    for _ in range(2):
        env = PommermanEnv(num_envs=8, seed=3)
        torch.manual_seed(0)
        rollouts.append(env.rollout(60, break_when_any_done=False))
    assert torch.equal(rollouts[0]["next", "state"], rollouts[1]["next", "state"])
    other = PommermanEnv(num_envs=8, seed=4).reset()
    assert not torch.equal(rollouts[0][:, 0]["state"], other["state"])


def test_partial_reset_changes_only_masked_games():
    env = PommermanEnv(num_envs=4, seed=0)
    td = env.reset()
    for _ in range(3):
        td["agents", "action"] = torch.randint(0, 6, (4, 2))
        td = env.step(td)["next"]
    before = env.game_state.clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    td = env.reset(td.set("_reset", mask))
    after = env.game_state
    assert torch.equal(after[1]["board"], before[1]["board"]) and torch.equal(after[3]["board"], before[3]["board"])
    assert (after["step_count"][[0, 2]] == 0).all() and (after["step_count"][[1, 3]] == 3).all()
    assert torch.equal(td["state"], global_state(after))


class _TorchRLReset(PommermanEnv):
    """The env with EnvBase's own partial reset (a whole-batch TensorDict.where), the reference for ours."""
    maybe_reset = EnvBase.maybe_reset


@pytest.mark.parametrize("observation", ["featurized", "planes"])
def test_row_wise_partial_reset_equals_torchrl_merge(observation):
    ours, reference = (cls(num_envs=32, seed=1, observation=observation) for cls in (PommermanEnv, _TorchRLReset))
    td_ours, td_ref = ours.reset(), reference.reset()
    gen = torch.Generator().manual_seed(0)
    resets = 0
    for t in range(150):
        action = torch.randint(0, 6, (32, 2), generator=gen)
        for td in (td_ours, td_ref):
            td["agents", "action"] = action
            td["policy_extra"] = torch.full((32, 3), float(t + 1))  # an entry the reset does not write
        step_ours, td_ours = ours.step_and_maybe_reset(td_ours)
        step_ref, td_ref = reference.step_and_maybe_reset(td_ref)
        resets += int(step_ours["next", "done"].sum())
        assert set(td_ours.keys(True, True)) == set(td_ref.keys(True, True))
        assert (step_ours == step_ref).all(), f"step {t}: the transition (and its 'next' view) differs"
        assert (td_ours == td_ref).all(), f"step {t}: the data after the partial reset differs"
    assert 0 < resets < 32 * 150 / 2  # partial resets did happen, and not only whole-batch ones


def test_games_end_with_the_reference_rewards():
    env = PommermanEnv(num_envs=64, seed=1)
    r = env.rollout(400, break_when_any_done=False)
    done = r["next", "done"][..., 0]
    reward = r["next", "agents", "reward"][..., 0]
    assert done.sum() > 64  # random play ends quickly; envs were reset by rollout
    assert (reward[~done] == 0).all()
    finished = reward[done]
    assert set(map(tuple, finished.tolist())) <= {(1.0, -1.0), (-1.0, 1.0), (0.0, 0.0), (-1.0, -1.0)}
    assert (r["next", "terminated"] | r["next", "truncated"]).eq(r["next", "done"]).all()


def test_step_limit_truncates_with_minus_one_each():
    env = PommermanEnv(num_envs=3, seed=0, max_steps=5)
    td = env.reset()
    for _ in range(5):
        td["agents", "action"] = torch.zeros(3, 2, dtype=torch.long)  # everybody stands still
        out = env.step(td)["next"]
        td = out
    assert out["done"].all() and out["truncated"].all() and not out["terminated"].any()
    assert (out["agents", "reward"] == -1).all()


def test_collector_runs_10k_frames():
    collector = Collector(lambda: PommermanEnv(num_envs=50, seed=0), None, frames_per_batch=2500,
                          total_frames=10_000, auto_register_policy_transforms=False)
    frames, episodes = 0, 0
    for batch in collector:
        frames += batch.numel()
        episodes += int(batch["next", "done"].sum())
    collector.shutdown()
    assert frames == 10_000 and episodes > 100


def test_featurized_observation_matches_the_state():
    state = load_records(_recorded_states())
    obs = featurized(state).view(len(state), 2, -1)
    assert obs.dtype == torch.uint8
    planes = obs[..., :14 * 64].view(len(state), 2, 14, 64).long()
    board = state["board"]
    for k, value in enumerate((C.PASSAGE, C.RIGID, C.WOOD, C.BOMB, C.FLAMES, C.EXTRA_BOMB, C.INCR_RANGE, C.KICK)):
        assert torch.equal(planes[:, 0, k] == 1, board == value)
    life, blast, direction = bomb_maps(state)
    assert life.any() and blast.any()
    for cell_of in (planes[:, 1, 8], life), (planes[:, 1, 9], blast), (planes[:, 0, 10], direction):
        assert torch.equal(*cell_of)
    for e in range(len(state)):  # the maps against the bomb list itself
        for j in (state["bomb_life"][e] > 0).nonzero().flatten().tolist():
            cell = state["bomb_pos"][e, j]
            assert (life[e, cell], blast[e, cell]) == (state["bomb_life"][e, j], state["bomb_blast"][e, j])
    assert torch.equal(planes[:, 0, 11], state["flame_max"].long())
    for i in range(2):
        own = planes[:, i, 12].argmax(1)
        assert torch.equal(own, state["agent_pos"][:, i])
        assert torch.equal(planes[:, i, 13] == 1, board == C.AGENT0 + 1 - i)
        assert torch.equal(obs[:, i, -4].long(), state["ammo"][:, i])
        assert torch.equal(obs[:, i, -3].long(), state["blast"][:, i])
    assert torch.equal(obs[:, 0, -1].long(), state["step_count"] * 255 // 800)


@pytest.mark.parametrize("parallel_from", [0, 10**9])  # games shared out over numba's threads, or not
def test_compiled_observations_equal_the_tensor_ones(parallel_from, monkeypatch):
    monkeypatch.setattr(numba_observations, "PARALLEL_FROM", parallel_from)
    state = load_records(_recorded_states())
    for max_steps in (800, 37):  # the progress byte, also past max_steps
        state["step_count"] = torch.arange(len(state)) * 13
        flat, critic = observe(state, max_steps)
        assert torch.equal(flat, featurized(state, max_steps)) and torch.equal(critic, global_state(state, max_steps))


def test_scaled_observation_lies_in_the_unit_interval():
    """FEATURIZED_SCALE / STATE_SCALE bring every byte the env can emit into [0, 1], and the specs bound them."""
    env = PommermanEnv(num_envs=64, seed=1)
    td = env.rollout(60, break_when_any_done=False)
    obs = td["next", "agents", "observation"].float() * FEATURIZED_SCALE
    state = td["next", "state"].float() * STATE_SCALE
    assert 0 <= obs.min() and obs.max() <= 1 and 0 <= state.min() and state.max() <= 1
    assert (obs[..., 8 * 64:9 * 64] > 0).any()  # bombs were laid, and their life is scaled
    assert env.observation_spec["agents", "observation"].is_in(td["next", "agents", "observation"][:, 0])


def test_decode_state_inverts_global_state():
    state = load_records(_recorded_states())
    view = decode_state(global_state(state))
    assert torch.equal(view["board"], state["board"])
    assert torch.equal(view["bomb_blast_strength"], bomb_maps(state)[1])
    for key, ref in (("position", "agent_pos"), ("ammo", "ammo"), ("blast_strength", "blast"),
                     ("can_kick", "can_kick"), ("alive", "alive")):
        assert torch.equal(view[key], state[ref]), key


def test_state_records_round_trip():
    records = _recorded_states()
    back = to_records(load_records(records))
    for rec, got in zip(records, back):
        for key in ("board", "bomb_life", "bomb_blast_strength", "bomb_moving_direction", "flame_life", "agents",
                    "bombs", "items", "step_count"):
            assert got[key] == rec[key], key


@pytest.mark.parametrize("action, error, match", [
    (torch.zeros(4, 3, dtype=torch.long), ValueError, r"shape \(4, 2\)"),
    (torch.zeros(4, dtype=torch.long), ValueError, r"shape \(4, 2\)"),
    (torch.zeros(4, 2), TypeError, "integers 0..5 .*got dtype torch.float32"),
    (torch.zeros(4, 2, dtype=torch.bool), TypeError, "integers 0..5 .*got dtype torch.bool"),
    (torch.full((4, 2), 6), ValueError, r"0..5 \(0 stop, .*5 bomb\).*got \[6\] \(first at env 0, agent 'agent_0'\)"),
    (torch.full((4, 2), -1), ValueError, r"got \[-1\]"),
    (torch.full((4, 2), 200, dtype=torch.uint8), ValueError, r"got \[200\]"),
])
def test_bad_actions_raise(action, error, match):
    env = PommermanEnv(num_envs=4, seed=0)
    env.reset()
    td = TensorDict({"agents": TensorDict({"action": action}, [4])}, [4])
    with pytest.raises(error, match=match):
        env.step(td)


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("dtype", [torch.int8, torch.uint8, torch.int16, torch.int32, torch.int64])
def test_every_integer_action_dtype_plays_the_same_games(dtype, backend):
    env, ref = (PommermanEnv(num_envs=4, seed=0, backend=backend) for _ in range(2))
    td, td_ref = env.reset(), ref.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):
        a = torch.randint(0, 6, (4, 2), generator=gen)
        td["agents", "action"], td_ref["agents", "action"] = a.to(dtype), a
        step, td = env.step_and_maybe_reset(td)
        step_ref, td_ref = ref.step_and_maybe_reset(td_ref)
        assert (step["next"] == step_ref["next"]).all()


@pytest.mark.parametrize("kwargs, match", [
    (dict(num_envs=0), "num_envs must be a positive int"),
    (dict(num_envs=True), "num_envs must be a positive int, got True"),  # was a batch of 1
    (dict(num_envs=2.0), "num_envs must be a positive int, got 2.0"),
    (dict(observation="pixels"), "observation='pixels'"),
    (dict(device="meta"), "'meta' holds no data"),  # was accepted, then crashed deep in torch
    (dict(device="cpu:1"), "'cpu:1'.*no device index"),  # was reported as the device while the data sat on cpu
    (dict(max_steps=True), "max_steps must be a positive int"),
    (dict(categorical_actions=1), "categorical_actions must be True or False"),
])
def test_bad_constructor_arguments_raise(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        PommermanEnv(**{"num_envs": 2, **kwargs})


def test_device_is_where_the_data_is():
    env = PommermanEnv(num_envs=2, device="cpu:0", seed=0)
    assert env.device == torch.device("cpu") == env.reset()["agents", "observation"].device


def _edited(**changes):
    rec = json.loads(json.dumps(_recorded_states()[3]))
    for path, value in changes.items():
        target = rec
        keys = path.split(".")
        for k in keys[:-1]:
            target = target[int(k)] if isinstance(target, list) else target[k]
        target[int(keys[-1]) if isinstance(target, list) else keys[-1]] = value
    return rec


@pytest.mark.parametrize("changes, match", [
    ({"board.0.0": 13}, "board holds"),
    ({"board": [[0] * 8] * 7}, "8x8"),
    ({"agents.0.position": [8, 1]}, "off the 8x8 board"),
    ({"agents.1.ammo": 11}, "ammo = 11"),
    ({"agents.0.id": 1}, "ids 0 and 1"),
    ({"items": [[0, 0, 5]]}, "hidden item"),
    ({"step_count": -1}, "step_count"),
    ({"flame_life.0.0": 2}, "flame_life"),
])
def test_malformed_states_raise(changes, match):
    with pytest.raises(MalformedStateError, match=match):
        load_records([_edited(**changes)])


def test_malformed_bomb_raises():
    rec = json.loads(json.dumps(_recorded_states()[2]))
    assert rec["bombs"], "the chosen record should hold a bomb"
    rec["bombs"][0]["life"] = 0
    with pytest.raises(MalformedStateError, match="bomb 0 life = 0"):
        load_records([rec])
    rec["bombs"][0]["life"] = rec["bomb_life"][rec["bombs"][0]["position"][0]][rec["bombs"][0]["position"][1]]
    rec["bombs"][0]["moving_direction"] = 7
    with pytest.raises(MalformedStateError, match="moving_direction = 7"):
        load_records([rec])


def test_forward_model_runs_on_loaded_and_generated_states_alike():
    """A loaded recorded state steps the same inside a batch of fresh games as alone."""
    rec = _recorded_states()[4]
    env = PommermanEnv(num_envs=3, seed=0)
    alone = load_records([rec])
    mixed = torch.cat([env.game_state[:1], load_records([rec], bomb_slots=env.game_state["bomb_life"].shape[1]),
                       env.game_state[1:]], 0)
    a = torch.tensor([[4, 5]])
    s1, r1, d1, _ = step(alone, a)
    s2, r2, d2, _ = step(mixed, torch.cat([torch.zeros(1, 2, dtype=torch.long), a, torch.zeros(2, 2, dtype=torch.long)]))
    assert to_records(s1)[0] == to_records(s2[1:2])[0] and torch.equal(r1[0], r2[1])


# Exact resume: the live state through state_dict / load_state_dict -------------------------------------------------

def _play(env, td, actions):
    steps = []
    for a in actions:
        td["agents", "action"] = a
        step, td = env.step_and_maybe_reset(td)
        steps.append(step)
    return steps, td


@pytest.mark.parametrize("saved_on, loaded_on", [("numba", "numba"), ("torch", "torch"), ("numba", "torch")])
def test_state_dict_round_trip_continues_bit_identically(saved_on, loaded_on, tmp_path):
    """N steps, save, M more recorded; a fresh env (another seed) loads the save and plays the same M steps:
    observations, rewards, dones, partial resets and the boards they draw, identical. With max_steps 4 the games
    restart so often that the board stock runs out within the M steps and the generator draws new boards."""
    E, N, M = 16, 20, 60
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 6, (N + M, E, 2), generator=gen)
    env = PommermanEnv(num_envs=E, seed=7, max_steps=4, backend=saved_on)
    _, td = _play(env, env.reset(), actions[:N])
    state = env.state_dict()
    torch.save(state, tmp_path / "env.pt")
    carried, rng_at_save = td.clone(), env.rng.get_state()
    recorded, _ = _play(env, td, actions[N:])
    assert not torch.equal(env.rng.get_state(), rng_at_save)  # the generator drew boards after the save
    for loaded in (torch.load(tmp_path / "env.pt", weights_only=True), state):  # the in-memory dict is a snapshot
        fresh = PommermanEnv(num_envs=E, seed=123, max_steps=4, backend=loaded_on)
        fresh.load_state_dict(loaded)
        replayed, _ = _play(fresh, carried.clone(), actions[N:])
        for t, (a, b) in enumerate(zip(recorded, replayed)):
            assert (a == b).all(), f"step {t} after the restore differs"
        assert (fresh.game_state == env.game_state).all()


def test_state_dict_round_trip_with_a_full_reset():
    """A whole-batch reset after the restore starts the same games as in the saved env."""
    env = PommermanEnv(num_envs=3, seed=0)
    env.reset()
    fresh = PommermanEnv(num_envs=3, seed=1)
    fresh.load_state_dict(env.state_dict())
    assert (fresh.reset() == env.reset()).all()


def test_a_state_dict_from_another_config_is_refused_and_changes_nothing():
    env = PommermanEnv(num_envs=2, seed=0)
    before = env.state_dict()
    for other, message in [(PommermanEnv(num_envs=3, seed=0), r"'game.board' has shape \(3, 64\).*holds \(2, 64\)"),
                           (PommermanEnv(num_envs=2, seed=0, max_steps=50), "max_steps=50")]:
        with pytest.raises(ValueError, match=message):
            env.load_state_dict(other.state_dict())
        after = env.state_dict()
        assert all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(RuntimeError, match='Missing key.*"boards.rng_state"'):
        env.load_state_dict({k: v for k, v in before.items() if k != "boards.rng_state"})


# --- start_positions="random_corners" (the P2R paper's §4.1; the rule: envs/pommerman/board_generator.py) ----------

def _corner_of(cells):
    corner_of = torch.full((64,), -1)
    for k, block in enumerate(CORNER_BLOCKS):
        corner_of[block] = k
    return corner_of[cells.long()]


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_random_corner_starts_are_where_the_games_and_observations_put_the_agents(backend):
    env = PommermanEnv(num_envs=64, seed=0, backend=backend, start_positions="random_corners", max_steps=5)
    td, seen = env.reset(), []
    for _ in range(2):  # the first games, then those every game restarts with after max_steps
        pos = env.game_state["agent_pos"].long()
        assert torch.equal(pos, agent_cells(env.game_state["board"].long()))
        corners = _corner_of(pos)
        assert (corners >= 0).all() and (corners[:, 0] != corners[:, 1]).all()
        assert torch.equal(decode_state(td["state"])["position"], pos)  # what the agents and the critic see
        seen.append(pos)
        _, td = _play(env, td, torch.zeros(5, 64, 2, dtype=torch.long))
    assert not torch.equal(seen[0], seen[1])  # restarts draw new start cells
    assert len({tuple(p) for p in seen[0].tolist()}) > 20
    assert (PommermanEnv(num_envs=4, seed=0, backend=backend).game_state["agent_pos"]
            == torch.tensor([9, 54])).all()  # the default: the reference's (1,1) and (6,6)


def test_backends_play_identical_games_from_random_corners():
    envs = [PommermanEnv(num_envs=48, seed=5, backend=b, start_positions="random_corners", max_steps=40)
            for b in ("numba", "torch")]
    done, _ = _play_in_lockstep(envs, 200)
    assert done > 48  # games restarted from fresh random corners along the way


def test_random_corner_rollouts_are_seeded():
    def rollout(seed):
        torch.manual_seed(0)
        env = PommermanEnv(num_envs=8, seed=seed, start_positions="random_corners", max_steps=20)
        return env.rollout(50, break_when_any_done=False)

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert (a == b).all()
    assert not torch.equal(a[:, 0]["state"], c[:, 0]["state"])


@pytest.mark.parametrize("saved_on, loaded_on", [("numba", "torch"), ("torch", "numba")])
def test_random_corner_state_dict_round_trip_continues_bit_identically(saved_on, loaded_on):
    """As test_state_dict_round_trip_continues_bit_identically: the boards drawn ahead, their start positions and
    the generator carry over, so the games restarted after the restore are the same ones."""
    E, N, M = 16, 20, 60
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 6, (N + M, E, 2), generator=gen)
    env = PommermanEnv(num_envs=E, seed=7, max_steps=4, backend=saved_on, start_positions="random_corners")
    _, td = _play(env, env.reset(), actions[:N])
    state, carried = env.state_dict(), td.clone()
    recorded, _ = _play(env, td, actions[N:])
    fresh = PommermanEnv(num_envs=E, seed=123, max_steps=4, backend=loaded_on, start_positions="random_corners")
    fresh.load_state_dict(state)
    replayed, _ = _play(fresh, carried, actions[N:])
    for t, (a, b) in enumerate(zip(recorded, replayed)):
        assert (a == b).all(), f"step {t} after the restore differs"
    assert (fresh.game_state == env.game_state).all()


def test_a_state_dict_with_other_start_positions_is_refused_and_old_ones_load_as_fixed():
    fixed = PommermanEnv(num_envs=2, seed=0)
    corners = PommermanEnv(num_envs=2, seed=0, start_positions="random_corners")
    before = fixed.state_dict()
    with pytest.raises(ValueError, match="start_positions='random_corners', this env has start_positions='fixed'"):
        fixed.load_state_dict(corners.state_dict())
    assert all(torch.equal(before[k], fixed.state_dict()[k]) for k in before)
    # a state dict saved before the option existed has no entry: its boards are the fixed ones
    old = {k: v for k, v in before.items() if k != "start_positions"}
    with pytest.raises(ValueError, match="start_positions='fixed', this env has start_positions='random_corners'"):
        corners.load_state_dict(old)
    fresh = PommermanEnv(num_envs=2, seed=1)
    fresh.load_state_dict(old)
    assert (fresh.reset() == fixed.reset()).all()
    with pytest.raises(ValueError, match="start_positions='middle'; allowed"):
        PommermanEnv(num_envs=2, start_positions="middle")
