"""The training loop's fast path against torchrl's reference: GAE with one critic pass over T + 1 states equals
MultiAgentGAE's two passes; the policy-major PPO loss equals MAPPOLoss (values and gradients); the collection
sampler equals ProbabilisticActor; the routing plan cache; the segmented episode tracker."""
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.objectives.value import MultiAgentGAE

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toy_env import NUM_ACTIONS, ToyCoopEnv  # noqa: E402

from torchrl_p2r.config import compose, validate_config  # noqa: E402
from torchrl_p2r.experiment import EpisodeTracker, Experiment  # noqa: E402
from torchrl_p2r.gae import policy_major_rows  # noqa: E402
from torchrl_p2r.matmul_precision import cpu_has_bfloat16_units  # noqa: E402
from torchrl_p2r.objectives.mappo import PopulationMAPPOLoss  # noqa: E402
from torchrl_p2r.population import CollectionActor, Population, StackedMLP  # noqa: E402
from torchrl_p2r.tasks import Task  # noqa: E402

HORIZON = 15  # episodes of 15 steps cross the 20-step batches: truncations inside a batch
SMALL = ["num_envs=8", "steps_per_batch=20", "frames=640", "model.actor_cells=[16]", "model.critic_cells=[16]",
         "model.obs_scale=1.0", "ppo.epochs=2", "ppo.minibatches=2", "eval.episodes_per_policy=2"]


def collected(*overrides, method="none"):
    """An experiment on the toy env and one prepared collector batch [8, 20]."""
    cfg = compose([f"method={method}", *SMALL, *overrides])
    validate_config(cfg)
    make = lambda num_envs, seed: ToyCoopEnv(num_envs, HORIZON, seed=seed)  # noqa: E731
    exp = Experiment(cfg, Path(__import__("tempfile").mkdtemp()), Task("toy", make, NUM_ACTIONS + 1, NUM_ACTIONS, HORIZON))
    # weights away from the near-uniform start, so that values and log-probs differ from row to row
    with torch.no_grad():
        for p in exp.loss.rl_parameters():
            p.normal_(0, 0.5)
    collector = exp._make_collector(exp.frames_per_batch)
    batch = next(collector).reshape(8, 20)
    collector.shutdown()
    exp.iteration = 1
    exp._prepare(batch, 0)
    return exp, batch


def reference_advantage(exp, batch):
    """torchrl's MultiAgentGAE (critic on every state and every recorded next state), then each policy's learner
    rows standardised (population variance, as the loop does)."""
    batch = batch.clone()
    batch.set(("next", "agents", "policy_id"), batch.get(("agents", "policy_id")))
    batch.set(("next", "agents", "partner_embedding"), batch.get(("agents", "partner_embedding")))
    gae = MultiAgentGAE(gamma=exp.cfg.ppo.gamma, lmbda=exp.cfg.ppo.lmbda, value_network=exp.population.critic,
                        deactivate_vmap=True)
    gae.set_keys(reward=("agents", "reward"), value=("agents", "state_value"))
    with torch.no_grad():
        gae(batch)
    adv, target = batch["advantage"].squeeze(-1), batch["value_target"].squeeze(-1)
    ids, learner = batch["agents", "policy_id"], batch["agents", "learner"]
    out = torch.zeros_like(adv)
    for p in range(exp.cfg.population):
        rows = (ids == p) & learner
        a = adv[rows]
        out[rows] = (a - a.mean()) / ((a - a.mean()).pow(2).mean().sqrt() + 1e-8)
    return out, target


def scattered(data, values, shape):
    out = torch.zeros(shape.numel())
    out[data.rows.flatten()] = values.flatten()
    return out.view(shape)


@pytest.mark.parametrize("terminated_envs", [0, 4])
@pytest.mark.parametrize("critic_input", ["joint", "own"])
def test_one_pass_gae_equals_torchrl_multiagent_gae(terminated_envs, critic_input):
    exp, batch = collected(f"model.critic_input={critic_input}")
    done = batch["next", "done"]
    assert done[:, :-1].any()  # episodes end inside the batch
    terminated = batch["next", "terminated"].clone()
    terminated[:terminated_envs] = done[:terminated_envs]  # these envs' episodes end by termination
    batch.set(("next", "terminated"), terminated)
    expected_adv, expected_target = reference_advantage(exp, batch)
    shape = batch["agents", "policy_id"].shape
    for shifted in (True, False):
        data = exp.loss.ppo_data(batch, shifted=shifted)
        torch.testing.assert_close(scattered(data, data.advantage, shape), expected_adv, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(scattered(data, data.value_target, shape), expected_target, rtol=1e-5, atol=1e-6)


def test_next_embedding_is_read_only_where_the_next_state_is_not_in_the_batch():
    exp, batch = collected()
    seen = []

    def next_embedding(sub):
        seen.append(sub.batch_size)
        return sub.get(("agents", "partner_embedding"))

    exp.loss.ppo_data(batch, next_embedding, shifted=True)
    boundaries = batch["next", "done"].squeeze(-1)[:, :-1].sum() + 8  # truncations inside + every env's last step
    assert seen == [torch.Size([int(boundaries)])]


def test_policy_major_loss_equals_mappo_loss_values_and_gradients():
    exp, batch = collected("model.critic_input=joint")
    loss = exp.loss
    loss.compute_advantage(batch, shifted=True)
    params = loss.rl_parameters()
    expected, terms = loss.rl_loss(batch.reshape(-1))
    expected_grads = torch.autograd.grad(expected, params)
    data = loss.ppo_data(batch, shifted=True)
    total, parts = loss.ppo_loss(data)
    grads = torch.autograd.grad(total, params)
    torch.testing.assert_close(total, expected, rtol=1e-5, atol=1e-6)
    for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx", "clip_fraction"):
        torch.testing.assert_close(parts[key], terms[key].float().mean(), rtol=1e-5, atol=1e-6, msg=key)
    for g, e in zip(grads, expected_grads):
        torch.testing.assert_close(g, e, rtol=1e-4, atol=1e-6)
    # a minibatch is the same objective on a subset of every policy's rows
    index = torch.tensor([3, 0, 7])
    sub = type(data)(data.rows[:, index], *(t[:, index] for t in (data.actor_input, data.critic_input, data.action,
                                                                  data.log_prob, data.value, data.advantage,
                                                                  data.value_target)))
    torch.testing.assert_close(loss.ppo_loss(data, index)[0], loss.ppo_loss(sub)[0])


def test_policy_major_loss_ignores_a_scripted_slot():
    torch.manual_seed(0)
    envs, steps, obs_dim = 4, 5, 3
    pop = Population(2, envs, obs_dim, 6, 0, actor_cells=(8,), critic_cells=(8,), scripted_opponent=torch.nn.Identity())
    loss = PopulationMAPPOLoss(pop)
    ids = pop.conditioning.pairing[:, None].expand(envs, steps, 2)
    agents = TensorDict({"observation": torch.randn(envs, steps, 2, obs_dim), "policy_id": ids.clone(),
                         "partner_embedding": torch.zeros(envs, steps, 2, 0),
                         "learner": torch.tensor([True, False]).expand(envs, steps, 2).clone(),
                         "action": torch.randint(6, (envs, steps, 2)),
                         "action_log_prob": torch.full((envs, steps, 2), -1.8)}, [envs, steps, 2])
    false = torch.zeros(envs, steps, 1, dtype=torch.bool)
    nxt = TensorDict({"agents": TensorDict({"observation": torch.randn(envs, steps, 2, obs_dim),
                                            "reward": torch.randn(envs, steps, 2, 1)}, [envs, steps, 2]),
                      "done": false, "terminated": false}, [envs, steps])
    batch = TensorDict({"agents": agents, "next": nxt}, [envs, steps])
    data = loss.ppo_data(batch, shifted=False)
    assert data.rows.shape == (2, envs * steps // 2) and (data.rows % 2 == 0).all()  # slot 0 only
    first, _ = loss.ppo_loss(data)
    scrambled = batch.clone()
    scrambled["agents", "action"][..., 1] = (scrambled["agents", "action"][..., 1] + 1) % 6
    scrambled["agents", "action_log_prob"][..., 1] = -50.0
    second, _ = loss.ppo_loss(loss.ppo_data(scrambled, shifted=False))
    torch.testing.assert_close(first, second)
    loss.compute_advantage(batch)
    expected, _ = loss.rl_loss(batch.reshape(-1))
    torch.testing.assert_close(first, expected, rtol=1e-5, atol=1e-6)


def test_policy_major_rows_need_equal_counts():
    ids = torch.tensor([[0, 1], [1, 0], [0, 1]])
    rows = policy_major_rows(ids, torch.ones_like(ids, dtype=torch.bool), 2)
    assert rows.tolist() == [[0, 3, 4], [1, 2, 5]]
    with pytest.raises(ValueError, match="same number of learner rows"):
        policy_major_rows(torch.tensor([0, 0, 1]), torch.ones(3, dtype=torch.bool), 2)


def test_collection_sampler_draws_from_the_probabilistic_actors_distribution():
    torch.manual_seed(0)
    pop = Population(2, 4, 5, 6, 3, actor_cells=(8,), critic_cells=(8,))
    with torch.no_grad():
        for p in pop.actor.parameters():
            p.normal_(0, 1)
    td = pop.conditioning(TensorDict({"agents": TensorDict({"observation": torch.randn(4, 2, 5)}, [4, 2])}, [4]))
    sampler = CollectionActor(pop.actor.module[0].module)
    with set_interaction_type(InteractionType.DETERMINISTIC):  # the mode, as ProbabilisticActor's
        assert torch.equal(sampler(td.clone())["agents", "action"], pop.actor(td.clone())["agents", "action"])
    dist = pop.actor.get_dist(td.clone())
    with set_interaction_type(InteractionType.RANDOM):
        draws = [sampler(td.clone()) for _ in range(4000)]
    actions = torch.stack([d["agents", "action"] for d in draws])  # [n, 4, 2]
    for d in draws[:5]:  # the recorded log-prob is the distribution's, exactly
        assert torch.equal(d["agents", "action_log_prob"], dist.log_prob(d["agents", "action"]))
    frequency = torch.nn.functional.one_hot(actions, 6).float().mean(0)
    torch.testing.assert_close(frequency, dist.probs, rtol=0, atol=0.03)


def test_collection_sampler_names_a_non_finite_observation():
    pop = Population(2, 4, 5, 6, 0, actor_cells=(8,), critic_cells=(8,))
    obs = torch.randn(4, 2, 5)
    obs[1, 0, 2] = float("nan")
    td = pop.conditioning(TensorDict({"agents": TensorDict({"observation": obs}, [4, 2])}, [4]))
    with pytest.raises(FloatingPointError, match="the observation has 1 NaN/inf"):
        CollectionActor(pop.actor.module[0].module)(td)


def test_routing_plan_follows_the_policy_ids():
    torch.manual_seed(0)
    net = StackedMLP(3, 4, 2, (5,))
    x = torch.randn(6, 4)
    for ids in ([0, 1, 2, 0, 1, 2], [0, 0, 1, 1, 2, 2], [2, 0, 1, 1, 0, 2], [2, 0, 1, 1, 0, 2], [0, 0, 0, 1, 2, 2]):
        ids = torch.tensor(ids)
        out = net(x, ids)
        expected = torch.stack([net.member(int(p))(x[i]) for i, p in enumerate(ids)])
        torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-6)


def test_episode_tracker_equals_a_step_by_step_sum():
    g = torch.Generator().manual_seed(0)
    envs, steps = 5, 12
    tracker, running = EpisodeTracker(envs), torch.zeros(envs, 2)
    policy_id = torch.randint(3, (envs, 2), generator=g)
    for _ in range(3):
        reward = torch.randint(0, 3, (envs, steps, 2), generator=g).float()
        done = torch.rand(envs, steps, generator=g) < 0.2
        returns, policies = tracker.update(reward, done, policy_id)
        expected, expected_policies = [], []
        for t in range(steps):
            running += reward[:, t]
            for e in range(envs):
                if done[e, t]:
                    expected.append(running[e].clone())
                    expected_policies.append(policy_id[e])
                    running[e] = 0
        assert torch.equal(returns, torch.stack(expected) if expected else torch.zeros(0, 2))
        assert torch.equal(policies, torch.stack(expected_policies) if expected else torch.zeros(0, 2, dtype=torch.long))
        assert torch.equal(tracker.running, running)


def test_bfloat16_matmuls_are_close_to_float32_and_train_float32_parameters():
    torch.manual_seed(0)
    low = StackedMLP(3, 40, 6, (32, 32), matmul_dtype=torch.bfloat16)
    high = StackedMLP(3, 40, 6, (32, 32))
    high.load_state_dict(low.state_dict())
    x = torch.randn(3, 50, 40)
    full = low._layers(x)
    assert full.dtype == torch.float32  # the output layer multiplies in float32
    torch.testing.assert_close(full, high._layers(x), rtol=0.05, atol=0.02)
    low._layers(x).square().sum().backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in low.parameters())
    # a fused Adam step updates the parameters in place (without bumping their version): the next call sees it
    before = low._layers(x).detach()
    torch.optim.Adam(low.parameters(), lr=0.1, fused=True).step()
    with torch.no_grad():
        assert not torch.equal(low._layers(x), before)


# Row consistency is a property of the kernels: with bfloat16 units (AVX-512 MKL/oneDNN) a row's numbers do not
# depend on the call's other rows; on an AVX2 CPU MKL's float32 baddbmm already differs in the last bit for some
# row counts (odd ones with 6 outputs), and there the experiment multiplies in float32 anyway (matmul_precision.py)
@pytest.mark.skipif(not cpu_has_bfloat16_units(), reason="needs a CPU with bfloat16 units (AVX512-BF16 / AMX-BF16); "
                    "without them model.matmul_dtype=bfloat16 resolves to float32 (test_matmul_precision.py)")
def test_bfloat16_matmuls_are_row_consistent():
    torch.manual_seed(0)
    low = StackedMLP(3, 40, 6, (32, 32), matmul_dtype=torch.bfloat16)
    x = torch.randn(3, 50, 40)
    index = torch.tensor([7, 3, 41])
    assert torch.equal(low._layers(x[:, index]), low._layers(x)[:, index])


def test_bfloat16_first_epoch_ratio_is_exactly_one():
    torch.manual_seed(0)
    envs, obs_dim = 8, 30
    pop = Population(2, envs, obs_dim, 6, 4, actor_cells=(16, 16), critic_cells=(16,), matmul_dtype=torch.bfloat16)
    policy = pop.collection_policy()
    steps = []
    with torch.no_grad(), set_interaction_type(InteractionType.RANDOM):
        for _ in range(5):
            td = TensorDict({"agents": TensorDict({"observation": torch.randn(envs, 2, obs_dim)}, [envs, 2])}, [envs])
            steps.append(policy(td))
    batch = torch.stack(steps, 1)  # [E, T], as a collector stacks them
    with torch.no_grad():
        recomputed = pop.actor.get_dist(batch.clone()).log_prob(batch["agents", "action"])
    assert torch.equal(recomputed, batch["agents", "action_log_prob"])
