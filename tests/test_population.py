"""The population: one batched forward equals A separate ones; pairing; conditioning; data layout."""
import pytest
import torch
from tensordict import TensorDict

from torchrl_p2r.data import RepresentationBuffer, agent_segments, by_policy
from torchrl_p2r.encoders.p2r import P2REncoder
from torchrl_p2r.objectives.mappo import PopulationMAPPOLoss
from torchrl_p2r import geometry as g
from torchrl_p2r.population import Population, StackedMLP, block_assignment, random_derangement


@pytest.mark.parametrize("layout", ["interleaved", "policy_major", "shuffled", "unbalanced"])
def test_stacked_forward_equals_separate_forwards(layout):
    # interleaved (a PPO minibatch) and policy-major (collection against SimpleAgent) rows are read as views,
    # the other two are gathered; all four must give every row its own policy's output and input gradient
    torch.manual_seed(0)
    num_policies, n = 3, 30
    net = StackedMLP(num_policies, 5, 4, (7, 6))
    x = torch.randn(n, 5, requires_grad=True)
    ids = {"interleaved": torch.arange(n) % num_policies, "policy_major": torch.arange(n) // (n // num_policies),
           "shuffled": (torch.arange(n) % num_policies)[torch.randperm(n)],
           "unbalanced": torch.cat([torch.arange(num_policies), torch.randint(num_policies, (n - num_policies,))])}[layout]
    batched = net(x, ids)
    (grad,) = torch.autograd.grad(batched.square().sum(), x)
    separate = torch.stack([net.member(int(p))(x[i]) for i, p in enumerate(ids)])
    (separate_grad,) = torch.autograd.grad(separate.square().sum(), x)
    torch.testing.assert_close(batched, separate, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grad, separate_grad, rtol=1e-5, atol=1e-6)


def test_stacked_forward_gradients_stay_with_each_policy():
    net = StackedMLP(3, 4, 2, (5,))
    ids = torch.tensor([0, 0, 2, 2])
    net(torch.randn(4, 4), ids).sum().backward()
    assert net.weights[0].grad[1].abs().sum() == 0  # policy 1 saw no rows
    assert net.weights[0].grad[0].abs().sum() > 0 and net.weights[0].grad[2].abs().sum() > 0


def test_stacked_forward_rejects_unknown_policy():
    net = StackedMLP(2, 3, 1, (4,))
    with pytest.raises(ValueError, match=r"policy_id must lie in \[0, 2\)"):
        net(torch.randn(2, 3), torch.tensor([0, 2]))


def test_population_actor_and_critic_match_per_policy_networks():
    torch.manual_seed(1)
    num_policies, envs, obs_dim, emb_dim = 3, 6, 5, 2
    pop = Population(num_policies, envs, obs_dim, 4, emb_dim, actor_cells=(8,), critic_cells=(8,), obs_scale=0.5)
    obs = torch.randn(envs, 2, obs_dim)
    emb = torch.randn(envs, 2, emb_dim)
    ids = block_assignment(envs, torch.tensor([2, 0, 1]))
    td = TensorDict({"agents": TensorDict({"observation": obs, "partner_embedding": emb, "policy_id": ids}, [envs, 2])}, [envs])
    logits = pop.actor.module[0](td.clone())["agents", "logits"]
    value = pop.critic(td.clone())["agents", "state_value"]
    actor_net, critic_net = pop.actor.module[0].module.net, pop.critic.module.net
    for e in range(envs):
        for s in range(2):
            p = int(ids[e, s])
            own, other = 0.5 * obs[e, s], 0.5 * obs[e, 1 - s]
            torch.testing.assert_close(logits[e, s], actor_net.member(p)(torch.cat([own, emb[e, s]])), rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(value[e, s], critic_net.member(p)(torch.cat([own, other, emb[e, s]])), rtol=1e-5, atol=1e-6)


def _member_parameters(pop, index):
    stacks = [m for m in pop.modules() if isinstance(m, StackedMLP)]
    return torch.cat([p[index].flatten() for m in stacks for p in [*m.weights, *m.biases]])


def test_init_seeds_draw_each_group_from_its_own_seed_alone():
    def population(n):
        return Population(n, n, 5, 4, 2, actor_cells=(8,), critic_cells=(8,))

    torch.manual_seed(0)
    four = population(4)
    four.initialise_from_seeds([7, 9])
    torch.manual_seed(123)  # the global RNG plays no part
    six = population(6)
    six.initialise_from_seeds([7, 9, 11])
    # group g is a function of its seed only: policies {0, 1} from 7 and {2, 3} from 9 in both populations
    for i in range(4):
        torch.testing.assert_close(_member_parameters(four, i), _member_parameters(six, i), rtol=0, atol=0)
    assert not torch.equal(_member_parameters(six, 0), _member_parameters(six, 1))  # drawn one after the other
    assert not torch.equal(_member_parameters(six, 0), _member_parameters(six, 2))
    # the same bounds as the default init (nn.Linear's, the last layer scaled down)
    default = population(6)
    for mine, theirs in zip([m for m in six.modules() if isinstance(m, StackedMLP)],
                            [m for m in default.modules() if isinstance(m, StackedMLP)]):
        for a, b in zip(mine.weights, theirs.weights):
            assert a.abs().max() <= b.abs().max() * 1.05 and a.abs().max() >= b.abs().max() * 0.8
    with pytest.raises(ValueError, match="init_seeds=\\[1, 2, 3, 4\\] must be a non-empty list whose length divides the population \\(6\\)"):
        six.initialise_from_seeds([1, 2, 3, 4])


@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_random_derangement_is_a_derangement(n):
    g = torch.Generator().manual_seed(n)
    seen = set()
    for _ in range(50):
        sigma = random_derangement(n, g)
        assert sorted(sigma.tolist()) == list(range(n))
        assert (sigma != torch.arange(n)).all()
        seen.add(tuple(sigma.tolist()))
    if n == 2:
        assert seen == {(1, 0)}  # the only derangement of two
    else:
        assert len(seen) > 1  # a fresh draw each time, not one fixed cycle


def test_random_derangement_needs_two():
    with pytest.raises(ValueError, match="at least 2"):
        random_derangement(1)


def test_block_assignment_gives_every_policy_both_slots_equally():
    sigma = torch.tensor([3, 2, 0, 1])
    ids = block_assignment(8, sigma)
    assert ids[:, 0].tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert ids[:, 1].tolist() == [3, 3, 2, 2, 0, 0, 1, 1]
    assert (ids[:, 0] != ids[:, 1]).all()
    for slot in range(2):
        assert torch.bincount(ids[:, slot], minlength=4).tolist() == [2, 2, 2, 2]
    with pytest.raises(ValueError, match="multiple of the population size 4"):
        block_assignment(6, sigma)


def test_conditioning_reads_the_partners_embedding():
    pop = Population(3, 3, 4, 6, 2)
    pop.conditioning.repair(torch.tensor([1, 2, 0]))
    table = torch.tensor([[0.1, 0.0], [0.0, 0.2], [0.3, 0.3]])
    pop.conditioning.set_embeddings(table)
    td = pop.conditioning(TensorDict({}, [3]))
    assert td["agents", "policy_id"].tolist() == [[0, 1], [1, 2], [2, 0]]
    torch.testing.assert_close(td["agents", "partner_embedding"], table[td["agents", "partner_id"]])
    assert (td["agents", "partner_id"] == td["agents", "policy_id"].flip(-1)).all()
    with pytest.raises(FloatingPointError):
        pop.conditioning.set_embeddings(torch.full((3, 2), float("nan")))


def test_population_smaller_than_two_is_refused():
    with pytest.raises(ValueError, match="at least 2"):
        Population(1, 4, 3, 6, 2)


def _toy_batch(envs=4, steps=6, obs_dim=3, num_actions=6, num_policies=2):
    ids = block_assignment(envs, torch.roll(torch.arange(num_policies), 1))
    traj = torch.arange(envs)[:, None].expand(envs, steps).clone()
    traj[0, 4:] = 100  # env 0's episode ends after step 3
    return TensorDict(
        {
            "agents": TensorDict(
                {
                    "observation": torch.randn(envs, steps, 2, obs_dim),
                    "action": torch.randint(num_actions, (envs, steps, 2)),
                    "policy_id": ids[:, None].expand(envs, steps, 2),
                },
                [envs, steps, 2],
            ),
            ("collector", "traj_ids"): traj,
        },
        [envs, steps],
    )


def test_segments_stop_at_episode_boundaries_and_carry_policy_ids():
    batch = _toy_batch()
    seg = agent_segments(batch, 3, 6)
    assert seg.batch_size == torch.Size([4 * 2 * 2])
    assert seg["trajectory"].shape == (16, 3, 3 + 6)
    # env 0, slot 0, second segment (steps 3..5): only step 3 belongs to its episode
    assert seg["trajectory_mask"][1].tolist() == [True, False, False]
    assert seg["trajectory_mask"][4:].all()
    assert (seg["trajectory"][1, 1:] == 0).all()  # the next episode's steps: zero rows (encoders skip their copy)
    torch.testing.assert_close(seg["trajectory"][0, :, :3], batch["agents", "observation"][0, :3, 0])
    assert seg["trajectory"][0, :, 3:].argmax(-1).tolist() == batch["agents", "action"][0, :3, 0].tolist()
    items = by_policy(seg, 2)
    assert items.batch_size == torch.Size([8, 2])
    assert (items["policy_id"] == torch.arange(2)).all()
    with pytest.raises(ValueError, match="multiple of segment_len=4"):
        agent_segments(batch, 4, 6)


def test_representation_buffer_keeps_newest_and_clears():
    buf = RepresentationBuffer(2, capacity=10, segment_len=3, num_actions=6, generator=torch.Generator().manual_seed(0))
    buf.extend(_toy_batch())
    buf.extend(_toy_batch())
    assert len(buf) == 10
    sample = buf.sample(4)
    assert sample.batch_size == torch.Size([2, 4]) and (sample["policy_id"] == torch.arange(2)[:, None]).all()
    assert sample["trajectory"].is_contiguous()  # policy-major rows: the encoder reads the sample without a copy
    held = buf.sample(len(buf))  # every held item: zero rows where the mask is False (P2R skips re-zeroing them)
    assert not held["trajectory_mask"].all() and (held["trajectory"][~held["trajectory_mask"]] == 0).all()
    buf.clear()
    assert len(buf) == 0


def test_no_rl_gradient_reaches_the_encoder():
    torch.manual_seed(0)
    envs, steps, obs_dim, num_actions = 4, 5, 3, 6
    pop = Population(2, envs, obs_dim, num_actions, 4, actor_cells=(8,), critic_cells=(8,))
    encoder = P2REncoder(obs_dim + num_actions, window=5, hidden=(8,), embedding_dim=4)
    loss = PopulationMAPPOLoss(pop)
    # the table is filled from the encoder, as the P2R method does (logmap0 of each policy's midpoint)
    z = encoder.embed(torch.randn(2, 3, steps, obs_dim + num_actions), torch.ones(2, 3, steps, dtype=torch.bool))
    pop.conditioning.set_embeddings(g.logmap0(g.gyromidpoint(z, None, 1.0), 1.0))
    batch = _toy_batch(envs, steps, obs_dim, num_actions)
    with torch.no_grad():
        batch = pop.collection_policy()(batch.exclude(("agents", "policy_id")))
    agents = TensorDict({"observation": torch.randn(envs, steps, 2, obs_dim), "reward": torch.randn(envs, steps, 2, 1)}, [envs, steps, 2])
    false = torch.zeros(envs, steps, 1, dtype=torch.bool)
    batch.set("next", TensorDict({"agents": agents, "done": false, "terminated": false}, [envs, steps]))
    loss.compute_advantage(batch)
    total, _ = loss.rl_loss(batch.reshape(-1))
    total.backward()
    assert all(p.grad is None for p in encoder.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.rl_parameters())


def test_scripted_opponent_slot_is_no_learner_and_its_embedding_stays_at_the_origin():
    pop = Population(2, 4, 3, 6, 2, scripted_opponent=torch.nn.Identity())
    cond = pop.conditioning
    cond.repair(torch.tensor([1, 0]))
    cond.set_embeddings(torch.tensor([[0.1, 0.2], [0.3, 0.4]]))
    td = cond(TensorDict({}, [4]))
    assert td["agents", "policy_id"][:, 0].tolist() == [0, 0, 1, 1]
    assert td["agents", "partner_id"][:, 0].tolist() == [2, 2, 2, 2]  # the scripted opponent's row
    assert (td["agents", "partner_embedding"][:, 0] == 0).all()
    assert td["agents", "learner"].tolist() == [[True, False]] * 4


def test_ppo_loss_ignores_slots_played_by_a_scripted_opponent():
    torch.manual_seed(0)
    envs, steps, obs_dim, num_actions = 4, 5, 3, 6
    pop = Population(2, envs, obs_dim, num_actions, 0, actor_cells=(8,), critic_cells=(8,), scripted_opponent=torch.nn.Identity())
    loss = PopulationMAPPOLoss(pop)
    with torch.no_grad():
        batch = pop.collection_policy()(_toy_batch(envs, steps, obs_dim, num_actions).exclude(("agents", "policy_id")))
    agents = TensorDict({"observation": torch.randn(envs, steps, 2, obs_dim), "reward": torch.randn(envs, steps, 2, 1)}, [envs, steps, 2])
    false = torch.zeros(envs, steps, 1, dtype=torch.bool)
    batch.set("next", TensorDict({"agents": agents, "done": false, "terminated": false}, [envs, steps]))
    loss.compute_advantage(batch)
    first, _ = loss.rl_loss(batch.reshape(-1))
    scrambled = batch.clone()
    scrambled["agents", "action"][..., 1] = (scrambled["agents", "action"][..., 1] + 1) % num_actions
    scrambled["agents", "action_log_prob"][..., 1] = -50.0
    scrambled["advantage"][..., 1, :] = 1e3
    scrambled["value_target"][..., 1, :] = -1e3
    second, _ = loss.rl_loss(scrambled.reshape(-1))
    torch.testing.assert_close(first, second)
