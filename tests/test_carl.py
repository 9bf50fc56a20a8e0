"""CARL (the P2R paper's appendix B.4): the recurrent encoders, InfoNCE against its formula, gradients,
learning on the two-agent game from the controlled agent's own trajectory, and cosine_cluster_ratio."""

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_p2r.encoders.carl import CARLEncoder
from torchrl_p2r.metrics import cluster_ratio, cosine_cluster_ratio
from torchrl_p2r.objectives.carl import CARLLoss
from torchrl_p2r.synthetic import play_two_agent, two_agent_game

NUM_STATES, NUM_ACTIONS, NUM_POLICIES, T = 6, 4, 5, 30
FEATURES = NUM_STATES + NUM_ACTIONS + NUM_ACTIONS  # the game's observation ⊕ one-hot action, for either agent


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def params_without_grad(module):
    """Names of parameters whose gradient is missing or exactly zero after a backward pass."""
    return [n for n, p in module.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]


def random_views(N, T_, f_own, f_mod, seed, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    mask = torch.rand(N, T_, generator=gen) < 0.7
    mask[:, 0] = True
    return TensorDict(
        {
            "own_trajectory": torch.randn(N, T_, f_own, generator=gen, dtype=dtype),
            "trajectory": torch.randn(N, T_, f_mod, generator=gen, dtype=dtype),
            "trajectory_mask": mask,
        },
        batch_size=[N],
    )


# ---------------------------------------------------------------- encoder


def test_encoder_is_the_lstm_state_after_the_last_valid_step_through_the_head():
    torch.manual_seed(0)
    enc = CARLEncoder(5, hidden_size=6, embedding_dim=3, head_hidden=(4,)).double()
    x = torch.randn(2, 3, 7, 5, dtype=torch.float64)
    mask = torch.rand(2, 3, 7) < 0.6
    mask[..., 3] = True
    z = enc(TensorDict({"trajectory": x, "trajectory_mask": mask}, batch_size=[2, 3]))["embedding"]
    assert z.shape == (2, 3, 3)
    lstm, head = enc.module.lstm, enc.module.head
    for i in range(2):
        for j in range(3):
            # an LSTM cell written out, run over the valid steps only, from a zero state
            W_ih, W_hh, b = lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0 + lstm.bias_hh_l0
            h = c = torch.zeros(6, dtype=torch.float64)
            for step in x[i, j][mask[i, j]]:
                gi, gf, gg, go = (W_ih @ step + W_hh @ h + b).chunk(4)
                c = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
                h = torch.sigmoid(go) * torch.tanh(c)
            expected = head(h)
            assert torch.allclose(z[i, j], expected, rtol=1e-10, atol=1e-12)
    # masked steps are skipped, not fed: their content never matters, not even NaN
    y = x.clone()
    y[~mask] = float("nan")
    assert torch.equal(enc.embed(y, mask), z)
    assert (enc.feature_dim, enc.hidden_size, enc.embedding_dim) == (5, 6, 3)
    # head_hidden=() is a single Linear after the LSTM
    assert [type(m) for m in CARLEncoder(5, 6, 3, head_hidden=()).module.head] == [nn.Linear]


def test_encoder_errors_name_the_bad_value():
    enc = CARLEncoder(5, hidden_size=4, embedding_dim=2)
    x = torch.zeros(3, 4, 5)
    mask = torch.ones(3, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="built for feature_dim=5"):
        enc.embed(torch.zeros(3, 4, 6), mask)
    with pytest.raises(ValueError, match=r"trajectory_mask must have shape \(3, 4\)"):
        enc.embed(x, mask[:2])
    empty = mask.clone()
    empty[2] = False
    with pytest.raises(ValueError, match=r"at least one valid step; trajectory at batch index \[2\]"):
        enc.embed(x, empty)
    with pytest.raises(ValueError, match="hidden_size must be a positive int"):
        CARLEncoder(5, hidden_size=0)
    with pytest.raises(ValueError, match="head layer widths"):
        CARLEncoder(5, head_hidden=(0,))


# ---------------------------------------------------------------- the formula


def test_loss_equals_infonce_written_out_in_float64():
    N, T_, KAPPA = 4, 5, 0.3
    torch.manual_seed(1)
    f_w = CARLEncoder(3, hidden_size=5, embedding_dim=3, head_hidden=(4,)).double()
    f_u = CARLEncoder(2, hidden_size=4, embedding_dim=3, head_hidden=()).double()
    loss = CARLLoss(f_w, f_u, temperature=KAPPA)
    td = random_views(N, T_, 3, 2, seed=2)
    out = loss(td)
    with torch.no_grad():
        own = [f_w.embed(td["own_trajectory"][k], td["trajectory_mask"][k]).tolist() for k in range(N)]
        mod = [f_u.embed(td["trajectory"][k], td["trajectory_mask"][k]).tolist() for k in range(N)]

    def cos(a, b):
        return sum(p * q for p, q in zip(a, b)) / math.sqrt(sum(p * p for p in a) * sum(q * q for q in b))

    terms = []
    for k in range(N):
        denominator = sum(math.exp(cos(own[k], mod[j]) / KAPPA) for j in range(N))  # the positive j = k included
        terms.append(-math.log(math.exp(cos(own[k], mod[k]) / KAPPA) / denominator))
    assert float(out["loss_contrastive"].detach()) == pytest.approx(sum(terms) / N, rel=1e-10)
    assert out["loss_contrastive"].dtype == torch.float64
    assert float(out["cosine_positive"]) == pytest.approx(sum(cos(own[k], mod[k]) for k in range(N)) / N, rel=1e-10)
    assert set(out.keys()) == set(loss.out_keys)


def test_loss_reads_renamed_keys_and_a_separate_own_mask():
    torch.manual_seed(0)
    f_w, f_u = CARLEncoder(3, 4, 2), CARLEncoder(2, 4, 2)
    loss = CARLLoss(f_w, f_u)
    td = random_views(3, 4, 3, 2, seed=0, dtype=torch.float32)
    ref = loss(td)
    renamed = CARLLoss(f_w, f_u)
    renamed.set_keys(own_trajectory=("agents", "own"), trajectory=("partner", "traj"), trajectory_mask="valid")
    nested = TensorDict({("agents", "own"): td["own_trajectory"], ("partner", "traj"): td["trajectory"], "valid": td["trajectory_mask"]}, [3])
    assert torch.equal(renamed(nested)["loss_contrastive"], ref["loss_contrastive"])
    # an own view over other (here: more) steps, with its own mask
    longer = td.clone()
    longer["own_trajectory"] = torch.cat([td["own_trajectory"], torch.randn(3, 2, 3)], 1)
    longer["own_trajectory_mask"] = torch.cat([td["trajectory_mask"], torch.zeros(3, 2, dtype=torch.bool)], 1)
    assert torch.allclose(loss(longer)["loss_contrastive"], ref["loss_contrastive"], rtol=1e-6)
    with pytest.raises(ValueError, match=r"mask 'trajectory_mask' must be a bool tensor of shape \(3, 6\)"):
        loss(longer.exclude("own_trajectory_mask"))


# ---------------------------------------------------------------- gradients


def test_gradients_reach_every_parameter_of_both_encoders():
    torch.manual_seed(0)
    f_w = CARLEncoder(3, hidden_size=6, embedding_dim=4, head_hidden=(5,))
    f_u = CARLEncoder(2, hidden_size=6, embedding_dim=4, head_hidden=(5,))
    loss = CARLLoss(f_w, f_u)
    loss(random_views(6, 5, 3, 2, seed=1, dtype=torch.float32))["loss_contrastive"].backward()
    names = [n for n, _ in loss.named_parameters()]
    assert any(n.startswith("own_encoder.") for n in names) and any(n.startswith("modelled_encoder.") for n in names)
    assert params_without_grad(loss) == []


def test_the_gradient_check_catches_a_parameter_left_out():
    torch.manual_seed(0)
    f_w, f_u = CARLEncoder(3, 4, 2), CARLEncoder(2, 4, 2)
    f_u.module.register_parameter("unused", nn.Parameter(torch.ones(2)))
    loss = CARLLoss(f_w, f_u)
    loss(random_views(3, 4, 3, 2, seed=1, dtype=torch.float32))["loss_contrastive"].backward()
    assert params_without_grad(loss) == ["modelled_encoder.module.unused"]


# ---------------------------------------------------------------- learning


def episode_views(game, per_policy, generator, disjoint=True):
    """One segment per episode: the controlled agent's own steps [0, T) and the modelled agent's steps
    [T, 2T) of the same episode (disjoint=True) or [0, T) (the same steps)."""
    ids = torch.arange(NUM_POLICIES).repeat(per_policy)
    td = play_two_agent(game, ids, 2 * T, generator)
    x = torch.cat([td["agents", "observation"], nn.functional.one_hot(td["agents", "action"], NUM_ACTIONS).float()], -1)
    modelled = x[:, T:, 1] if disjoint else x[:, :T, 1]
    return TensorDict(
        {"own_trajectory": x[:, :T, 0], "trajectory": modelled, "trajectory_mask": torch.ones(len(ids), T, dtype=torch.bool), "policy_id": ids},
        batch_size=[len(ids)],
    )


def train_carl(disjoint, iterations):
    game = two_agent_game(NUM_STATES, NUM_ACTIONS, NUM_POLICIES, generator=torch.Generator().manual_seed(0))
    pool = episode_views(game, 100, torch.Generator().manual_seed(2), disjoint)  # 500 training episodes
    held_out = episode_views(game, 20, torch.Generator().manual_seed(1000), disjoint)
    torch.manual_seed(0)
    f_w = CARLEncoder(FEATURES, hidden_size=32, embedding_dim=8, head_hidden=(32,))
    f_u = CARLEncoder(FEATURES, hidden_size=32, embedding_dim=8, head_hidden=(32,))
    loss = CARLLoss(f_w, f_u, temperature=0.1)

    def ratio():  # execution: f_w alone, on the controlled agent's own trajectory
        with torch.no_grad():
            return cosine_cluster_ratio(f_w.embed(held_out["own_trajectory"], held_out["trajectory_mask"]), held_out["policy_id"])

    untrained = ratio()
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(3)
    for _ in range(iterations):
        out = loss(pool[torch.randperm(len(pool), generator=gen)[:40]])
        opt.zero_grad()
        out["loss_contrastive"].backward()
        opt.step()
    with torch.no_grad():
        held_out_loss = loss(held_out)
    return ratio(), untrained, held_out_loss


def test_carl_separates_the_modelled_policies_from_the_own_trajectory_on_held_out_episodes():
    trained, untrained, out = train_carl(disjoint=True, iterations=300)
    print(f"CARL cosine cluster ratio of f_w(own) on held-out episodes: trained {trained:.3f}, untrained {untrained:.3f}")
    assert trained < 0.5
    assert trained < 0.5 * untrained
    # positives are closer than negatives on held-out episodes: by 0.27-0.63 in cosine over seven trainings (seeds
    # 0-5, and this test's run, whose float rounding, hence training, differs between CPUs and processes)
    assert float(out["cosine_positive"]) > float(out["cosine_negative"]) + 0.2


def test_same_step_views_are_solved_by_the_episode_fingerprint():
    """The limitation CARLLoss's docstring reports: with both views over the same steps the loss is
    solved without grouping partners (see the docstring; the glue should pair disjoint windows)."""
    trained, untrained, out = train_carl(disjoint=False, iterations=150)
    print(f"CARL same-step views: cosine cluster ratio trained {trained:.3f}, untrained {untrained:.3f}, "
          f"held-out contrastive accuracy {float(out['contrastive_accuracy']):.2f}")
    assert float(out["contrastive_accuracy"]) > 0.75  # each episode found among 100 (chance: 0.01) ...
    assert trained > 0.6  # ... while its partner's policy is not what the embedding encodes


# ---------------------------------------------------------------- cosine_cluster_ratio


def test_cosine_cluster_ratio_is_eq15_with_cosine_distance():
    gen = torch.Generator().manual_seed(0)
    centres = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    ids = torch.tensor([0, 1, 2, 0, 1, 2, 0, 1, 2, 2]) * 2 + 5  # non-contiguous ids, unequal counts (3, 3, 4)
    z = (centres[(ids - 5) // 2] + 0.2 * torch.randn(10, 3, generator=gen, dtype=torch.float64)) * torch.rand(10, 1, generator=gen, dtype=torch.float64).add(0.5)

    def d(a, b):
        return 1 - float(a @ b) / float(a.norm() * b.norm())

    groups = [z[ids == i] for i in torch.unique(ids)]
    intra = sum(sum(d(f, g) for f in grp for g in grp) / len(grp) ** 2 for grp in groups) / len(groups)
    inter_terms = []
    for i, gi in enumerate(groups):
        for j, gj in enumerate(groups):
            if i != j:
                k = min(len(gi), len(gj))
                inter_terms.append(sum(d(gi[n], gj[n]) for n in range(k)) / k)
    expected = intra / (sum(inter_terms) / len(inter_terms))
    assert cosine_cluster_ratio(z, ids) == pytest.approx(expected, rel=1e-9)
    assert expected < 0.5
    # only directions matter: rescaling each embedding changes nothing (unlike the Euclidean ratio)
    scale = torch.rand(10, 1, generator=gen, dtype=torch.float64) * 10 + 0.1
    assert cosine_cluster_ratio(z * scale, ids) == pytest.approx(expected, rel=1e-9)
    assert cluster_ratio(z * scale, ids) != pytest.approx(cluster_ratio(z, ids), rel=1e-3)


def test_cosine_cluster_ratio_near_one_without_signal_and_its_errors():
    gen = torch.Generator().manual_seed(1)
    z = torch.randn(400, 4, generator=gen)
    ids = torch.randint(4, (400,), generator=gen)
    assert cosine_cluster_ratio(z, ids) == pytest.approx(1.0, abs=0.1)
    with pytest.raises(ValueError, match="embedding 2 is zero"):
        cosine_cluster_ratio(torch.cat([z[:2], torch.zeros(1, 4), z[3:]]), ids)
    with pytest.raises(ValueError, match=">= 2 distinct policies"):
        cosine_cluster_ratio(z, torch.zeros(400, dtype=torch.long))
    with pytest.raises(TypeError, match="integer tensor"):
        cosine_cluster_ratio(z, ids.float())


# ---------------------------------------------------------------- errors


def test_loss_errors_name_the_bad_value():
    f_w, f_u = CARLEncoder(3, 4, 2), CARLEncoder(2, 4, 2)
    with pytest.raises(ValueError, match="temperature must be a finite number > 0"):
        CARLLoss(f_w, f_u, temperature=0.0)
    with pytest.raises(ValueError, match="two distinct encoders"):
        CARLLoss(f_w, f_w)
    with pytest.raises(ValueError, match="own embedding_dim=2, modelled embedding_dim=3"):
        CARLLoss(f_w, CARLEncoder(2, 4, 3))
    with pytest.raises(ValueError, match="own_encoder must be a TensorDictModule"):
        CARLLoss(nn.Linear(2, 2), f_u)
    loss = CARLLoss(f_w, f_u)
    td = random_views(3, 4, 3, 2, seed=0, dtype=torch.float32)
    with pytest.raises(ValueError, match="needs >= 2 segments"):
        loss(td[:1])
    with pytest.raises(KeyError, match="reads the own_trajectory from key 'own_trajectory'"):
        loss(td.exclude("own_trajectory"))
    bad = td.clone()
    bad["trajectory_mask"] = bad["trajectory_mask"].float()
    with pytest.raises(ValueError, match="must be a bool tensor"):
        loss(bad)
    with pytest.raises(ValueError, match="must hold the same N segments"):
        loss(TensorDict({"own_trajectory": td["own_trajectory"][:2], "trajectory": td["trajectory"], "trajectory_mask": td["trajectory_mask"]}, []))
