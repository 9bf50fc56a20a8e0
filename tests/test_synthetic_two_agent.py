"""The two-agent synthetic game: layout, determinism, and that the controlled agent's history reveals its partner."""

import pytest
import torch

from torchrl_p2r.synthetic import TwoAgentGame, play_two_agent, two_agent_game

S, K, P = 6, 4, 5


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def game(seed=0) -> TwoAgentGame:
    return two_agent_game(S, K, P, generator=torch.Generator().manual_seed(seed))


def test_game_shapes_and_distributions():
    g = game()
    assert g.transitions.shape == (S, K, K, S) and g.controlled.shape == (S, K) and g.modelled.shape == (P, S, K)
    assert (g.num_states, g.num_actions, g.num_policies, g.observation_dim) == (S, K, P, S + K)
    for t in (g.transitions, g.controlled, g.modelled):
        assert (t >= 0).all() and torch.allclose(t.sum(-1), torch.ones(()))
    # candidates are distinct: every pair differs by >= 0.3 in total variation in some state
    tv = 0.5 * (g.modelled[:, None] - g.modelled[None]).abs().sum(-1).amax(-1)
    assert (tv + torch.eye(P) >= 0.3).all()


def test_play_shapes_and_dtypes():
    td = play_two_agent(game(), torch.tensor([0, 3, 4]), 10, torch.Generator().manual_seed(1), episode_len=4)
    assert td.batch_size == (3, 10)
    assert td["agents", "observation"].shape == (3, 10, 2, S + K) and td["agents", "observation"].dtype == torch.float32
    assert td["agents", "action"].shape == (3, 10, 2) and td["agents", "action"].dtype == torch.long
    assert td["is_init"].shape == (3, 10, 1) and td["is_init"].dtype == torch.bool
    assert td["collector", "traj_ids"].shape == (3, 10) and td["collector", "traj_ids"].dtype == torch.long
    assert td["policy_id"].dtype == torch.long and (td["policy_id"] == torch.tensor([0, 3, 4])[:, None]).all()
    assert ((td["agents", "action"] >= 0) & (td["agents", "action"] < K)).all()


def test_deterministic_given_generator():
    g, ids = game(), torch.arange(P).repeat(3)
    a = play_two_agent(g, ids, 12, torch.Generator().manual_seed(7), episode_len=5)
    b = play_two_agent(g, ids, 12, torch.Generator().manual_seed(7), episode_len=5)
    c = play_two_agent(g, ids, 12, torch.Generator().manual_seed(8), episode_len=5)
    assert (a == b).all()
    assert not (a["agents", "action"] == c["agents", "action"]).all()
    assert (game(3).modelled == game(3).modelled).all() and not (game(3).modelled == game(4).modelled).all()


def test_is_init_and_traj_ids_consistent():
    n, steps, ep = 4, 11, 4
    td = play_two_agent(game(), torch.arange(n), steps, torch.Generator().manual_seed(2), episode_len=ep)
    init, traj = td["is_init"][..., 0], td["collector", "traj_ids"]
    expected_init = (torch.arange(steps) % ep == 0).expand(n, steps)
    assert (init == expected_init).all()
    # a new id exactly where an episode starts, and ids never shared across rows or episodes
    assert ((traj[:, 1:] != traj[:, :-1]) == init[:, 1:]).all()
    assert len(torch.unique(traj)) == n * 3  # ceil(11 / 4) episodes per row
    # default: one episode per row
    whole = play_two_agent(game(), torch.arange(n), steps, torch.Generator().manual_seed(2))
    assert whole["is_init"][..., 0].sum(1).tolist() == [1] * n and len(torch.unique(whole["collector", "traj_ids"])) == n


def test_observations_reveal_state_and_previous_modelled_action():
    td = play_two_agent(game(), torch.arange(P).repeat(4), 30, torch.Generator().manual_seed(3), episode_len=7)
    obs, act, init = td["agents", "observation"], td["agents", "action"], td["is_init"][..., 0]
    state = obs[:, :, 1, :S].argmax(-1)
    assert (obs[..., :S].sum(-1) == 1).all() and (obs[:, :, 0, :S] == obs[:, :, 1, :S]).all()  # both see the state
    assert (obs[:, :, 1, S:] == 0).all()  # the modelled agent's observation is padded with zeros
    prev = obs[:, :, 0, S:]
    assert (prev[init] == 0).all()  # nothing to reveal at an episode's first step
    later = ~init[:, 1:]
    assert (prev[:, 1:][later].sum(-1) == 1).all()
    assert (prev[:, 1:].argmax(-1)[later] == act[:, :-1, 1][later]).all()
    assert state.shape == (P * 4, 30)


def test_action_frequencies_match_the_policies():
    g = game()
    n_per, steps = 40, 50
    ids = torch.arange(P).repeat_interleave(n_per)
    td = play_two_agent(g, ids, steps, torch.Generator().manual_seed(4), episode_len=10)
    state = td["agents", "observation"][:, :, 1, :S].argmax(-1)
    act = td["agents", "action"]
    for slot, probs in ((1, g.modelled), (0, g.controlled.expand(P, S, K))):
        counts = torch.zeros(P, S, K)
        counts.index_put_((td["policy_id"].flatten(), state.flatten(), act[..., slot].flatten()), torch.ones(ids.numel() * steps), accumulate=True)
        visits = counts.sum(-1, keepdim=True)
        seen = visits[..., 0] >= 100
        assert seen.sum() >= P * S // 2
        freq = counts / visits.clamp(min=1)
        assert (freq - probs).abs()[seen].max() < 0.15, f"slot {slot}"


def test_bad_arguments():
    g = game()
    gen = torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match="policy_ids"):
        play_two_agent(g, torch.tensor([0, P]), 5, gen)
    with pytest.raises(ValueError, match="policy_ids"):
        play_two_agent(g, torch.tensor([0.0]), 5, gen)
    with pytest.raises(ValueError, match="steps"):
        play_two_agent(g, torch.tensor([0]), 0, gen)
    with pytest.raises(ValueError, match="episode_len"):
        play_two_agent(g, torch.tensor([0]), 5, gen, episode_len=0)
    with pytest.raises(ValueError, match="num_actions"):
        two_agent_game(num_actions=1)
