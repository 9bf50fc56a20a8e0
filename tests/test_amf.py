"""AMF (Grover et al., 2018): the encoder, the pairing, the loss against its formula, gradients, and learning on the two-agent game."""

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_p2r.encoders.amf import AMFEncoder
from torchrl_p2r.metrics import cluster_ratio
from torchrl_p2r.objectives.amf import AMFLoss, amf_pairing
from torchrl_p2r.synthetic import play_two_agent, two_agent_game

NUM_STATES, NUM_ACTIONS, NUM_POLICIES, T = 6, 4, 5, 30
OBS_DIM = NUM_STATES + NUM_ACTIONS  # the game's observation width (the modelled agent's is zero-padded)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def random_batch(A, K, T_, obs_dim, num_actions, seed, dtype=torch.float64):
    """[A, K] segments: normal observations, one-hot actions, ragged masks (each segment keeps >= 1 step)."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(A, K, T_, obs_dim, generator=gen, dtype=dtype)
    act = nn.functional.one_hot(torch.randint(num_actions, (A, K, T_), generator=gen), num_actions).to(dtype)
    mask = torch.rand(A, K, T_, generator=gen) < 0.7
    mask[..., 0] = True
    return TensorDict({"trajectory": torch.cat([obs, act], -1), "trajectory_mask": mask}, batch_size=[A, K])


def params_without_grad(module):
    """Names of parameters whose gradient is missing or exactly zero after a backward pass."""
    return [n for n, p in module.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]


def total(out):
    return sum(v for k, v in out.items() if k.startswith("loss_"))


# ---------------------------------------------------------------- encoder


def test_encoder_is_the_masked_mean_of_a_per_step_mlp():
    torch.manual_seed(0)
    enc = AMFEncoder(7, hidden=(5,), embedding_dim=3).double()
    x = torch.randn(2, 3, 6, 7, dtype=torch.float64)
    mask = torch.rand(2, 3, 6) < 0.6
    mask[..., 2] = True
    z = enc(TensorDict({"trajectory": x, "trajectory_mask": mask}, batch_size=[2, 3]))["embedding"]
    assert z.shape == (2, 3, 3)
    phi = enc.module.step_net
    for i in range(2):
        for j in range(3):
            steps = x[i, j][mask[i, j]]
            assert torch.allclose(z[i, j], phi(steps).mean(0), rtol=1e-12, atol=1e-12)
    # masked steps never matter, not even NaN
    y = x.clone()
    y[~mask] = float("nan")
    assert torch.equal(enc.embed(y, mask), z)
    assert enc.embedding_dim == 3 and enc.feature_dim == 7


def test_encoder_errors_name_the_bad_value():
    enc = AMFEncoder(5, embedding_dim=2)
    x = torch.zeros(3, 4, 5)
    mask = torch.ones(3, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="built for feature_dim=5"):
        enc.embed(torch.zeros(3, 4, 6), mask)
    with pytest.raises(ValueError, match=r"trajectory_mask must have shape \(3, 4\)"):
        enc.embed(x, mask[:, :3])
    with pytest.raises(TypeError, match="bool tensor"):
        enc.embed(x, mask.float())
    empty = mask.clone()
    empty[1] = False
    with pytest.raises(ValueError, match=r"at least one valid step; trajectory at batch index \[1\]"):
        enc.embed(x, empty)
    bad = x.clone()
    bad[2, 1, 0] = float("inf")
    with pytest.raises(ValueError, match=r"NaN or infinite values in valid .* batch index \[2\]"):
        enc.embed(bad, mask)
    with pytest.raises(ValueError, match="embedding_dim must be a positive int"):
        AMFEncoder(5, embedding_dim=0)
    with pytest.raises(ValueError, match="in_keys"):
        AMFEncoder(5, in_keys=("trajectory",))


# ---------------------------------------------------------------- pairing


def test_pairing_follows_its_rules_and_is_deterministic_given_the_generator():
    A, K = 4, 5
    p = amf_pairing(A, K, torch.Generator().manual_seed(3))
    ks = torch.arange(K)
    assert p.conditioning.shape == (A, K) and p.negative_policy.shape == (A, A - 1) and p.negative_segment.shape == (A, K, A - 1)
    assert (p.conditioning != ks).all()  # another segment of the same policy
    # a cyclic shift: every segment conditions exactly one other
    assert (p.conditioning.sort(-1).values == ks).all()
    assert ((p.conditioning - ks) % K == ((p.conditioning[:, :1] - 0) % K)).all()
    for a in range(A):
        assert p.negative_policy[a].tolist() == [j for j in range(A) if j != a]
    assert ((p.negative_segment >= 0) & (p.negative_segment < K)).all()
    q = amf_pairing(A, K, torch.Generator().manual_seed(3))
    r = amf_pairing(A, K, torch.Generator().manual_seed(4))
    assert all(torch.equal(u, v) for u, v in zip(p, q))
    assert not all(torch.equal(u, v) for u, v in zip(p, r))
    # with K = 2 the other segment is the only choice
    assert torch.equal(amf_pairing(3, 2, torch.Generator().manual_seed(0)).conditioning, torch.tensor([[1, 0]] * 3))


# ---------------------------------------------------------------- the formula


def test_loss_equals_its_formula_in_float64():
    A, K, T_, D, N_A, LAM = 3, 3, 5, 4, 3, 0.7
    torch.manual_seed(1)
    enc = AMFEncoder(D + N_A, hidden=(6,), embedding_dim=2).double()
    loss = AMFLoss(enc, D, head_hidden=(5,), lam=LAM, generator=torch.Generator().manual_seed(9)).double()
    td = random_batch(A, K, T_, D, N_A, seed=2)
    out = loss(td)
    pairing = amf_pairing(A, K, torch.Generator().manual_seed(9))

    x, mask = td["trajectory"], td["trajectory_mask"]
    with torch.no_grad():
        E = [[enc.embed(x[a, k], mask[a, k]) for k in range(K)] for a in range(A)]
        nll_terms, id_terms = [], []
        for a in range(A):
            for k in range(K):
                e_star = E[a][pairing.conditioning[a, k]]
                steps = []
                for t in range(T_):
                    if mask[a, k, t]:
                        logits = loss.policy_head(torch.cat([x[a, k, t, :D], e_star]))
                        action = int(x[a, k, t, D:].argmax())
                        log_z = math.log(sum(math.exp(float(v)) for v in logits))
                        steps.append(log_z - float(logits[action]))
                nll_terms.append(sum(steps) / len(steps))
                d_pos = math.sqrt(sum(float(v) ** 2 for v in e_star - E[a][k]))
                for i, j in enumerate(pairing.negative_policy[a].tolist()):
                    e_neg = E[j][pairing.negative_segment[a, k, i]]
                    d_neg = math.sqrt(sum(float(v) ** 2 for v in e_star - e_neg))
                    id_terms.append((1 + math.exp(d_neg - d_pos)) ** -2)
    assert len(nll_terms) == A * K and len(id_terms) == A * K * (A - 1)
    assert float(out["loss_imitation"].detach()) == pytest.approx(sum(nll_terms) / len(nll_terms), rel=1e-10)
    assert float(out["loss_identification"].detach()) == pytest.approx(LAM * sum(id_terms) / len(id_terms), rel=1e-10)
    assert out["loss_imitation"].dtype == torch.float64
    # the triplet term falls as the negative moves away from the reference
    assert (1 + math.exp(2.0 - 1.0)) ** -2 < (1 + math.exp(1.0 - 1.0)) ** -2
    assert set(out.keys()) == set(loss.out_keys)


def test_loss_reads_renamed_keys_and_nested_keys():
    torch.manual_seed(0)
    enc = AMFEncoder(7, hidden=(4,), embedding_dim=2)
    td = random_batch(2, 2, 3, 4, 3, seed=0, dtype=torch.float32)
    ref = AMFLoss(enc, 4, head_hidden=(3,), generator=torch.Generator().manual_seed(1))(td)
    loss = AMFLoss(enc, 4, head_hidden=(3,), generator=torch.Generator().manual_seed(1))
    loss.set_keys(trajectory=("agents", "segments"), trajectory_mask=("agents", "valid"))
    nested = TensorDict({("agents", "segments"): td["trajectory"], ("agents", "valid"): td["trajectory_mask"]}, batch_size=[2, 2])
    out = loss(nested)
    assert torch.isfinite(out["loss_imitation"]) and loss.in_keys == [("agents", "segments"), ("agents", "valid")]
    # the same generator seed gives the same pairing, hence the same identification term (the head plays no part in it)
    assert float(out["loss_identification"].detach()) == pytest.approx(float(ref["loss_identification"].detach()), rel=1e-6)


# ---------------------------------------------------------------- gradients


def test_gradients_reach_every_parameter_of_encoder_and_policy_head():
    torch.manual_seed(0)
    enc = AMFEncoder(7, hidden=(8, 8), embedding_dim=3)
    loss = AMFLoss(enc, 4, head_hidden=(8,), generator=torch.Generator().manual_seed(0))
    td = random_batch(3, 4, 6, 4, 3, seed=1, dtype=torch.float32)
    total(loss(td)).backward()
    names = [n for n, _ in loss.named_parameters()]
    assert any(n.startswith("encoder.") for n in names) and any(n.startswith("policy_head.") for n in names)
    assert params_without_grad(loss) == []
    # the identification term alone trains the whole encoder (and nothing of the head)
    loss.zero_grad()
    loss(td)["loss_identification"].backward()
    assert params_without_grad(loss.encoder) == []
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in loss.policy_head.parameters())


def test_the_gradient_check_catches_a_parameter_left_out():
    torch.manual_seed(0)
    enc = AMFEncoder(7, hidden=(8,), embedding_dim=3)
    loss = AMFLoss(enc, 4, head_hidden=(8,), generator=torch.Generator().manual_seed(0))
    loss.policy_head.register_parameter("unused", nn.Parameter(torch.ones(2)))
    total(loss(random_batch(2, 2, 4, 4, 3, seed=1, dtype=torch.float32))).backward()
    assert params_without_grad(loss) == ["policy_head.unused"]


# ---------------------------------------------------------------- learning


def modelled_segments(game, per_policy, generator):
    """[A, K] segments of the modelled agent (its observation ⊕ one-hot action), K = per_policy episodes each."""
    ids = torch.arange(NUM_POLICIES).repeat_interleave(per_policy)
    td = play_two_agent(game, ids, T, generator)
    x = torch.cat([td["agents", "observation"][:, :, 1], nn.functional.one_hot(td["agents", "action"][:, :, 1], NUM_ACTIONS).float()], -1)
    return TensorDict(
        {
            "trajectory": x.reshape(NUM_POLICIES, per_policy, T, -1),
            "trajectory_mask": torch.ones(NUM_POLICIES, per_policy, T, dtype=torch.bool),
            "policy_id": ids.reshape(NUM_POLICIES, per_policy),
        },
        batch_size=[NUM_POLICIES, per_policy],
    )


def test_amf_separates_the_modelled_policies_on_held_out_episodes():
    game = two_agent_game(NUM_STATES, NUM_ACTIONS, NUM_POLICIES, generator=torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    enc = AMFEncoder(OBS_DIM + NUM_ACTIONS, hidden=(32, 32), embedding_dim=4)
    loss = AMFLoss(enc, OBS_DIM, head_hidden=(32,), lam=1.0, generator=torch.Generator().manual_seed(1))
    held_out = modelled_segments(game, 20, torch.Generator().manual_seed(1000))
    with torch.no_grad():
        untrained = cluster_ratio(enc(held_out)["embedding"], held_out["policy_id"])
        before = loss(held_out)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(2)
    for _ in range(300):
        out = loss(modelled_segments(game, 8, gen))
        opt.zero_grad()
        total(out).backward()
        opt.step()
    with torch.no_grad():
        trained = cluster_ratio(enc(held_out)["embedding"], held_out["policy_id"])
        after = loss(held_out)
    print(f"AMF Euclidean cluster ratio on held-out episodes: trained {trained:.3f}, untrained {untrained:.3f}")
    assert trained < 0.5
    assert trained < 0.5 * untrained
    assert float(after["loss_imitation"]) < float(before["loss_imitation"]) - 0.3
    assert float(after["loss_identification"]) < 0.1 * float(before["loss_identification"])
    assert float(after["distance_negative"]) > 2 * float(after["distance_positive"])


# ---------------------------------------------------------------- errors


def test_loss_errors_name_the_bad_value():
    enc = AMFEncoder(7, hidden=(4,), embedding_dim=2)
    with pytest.raises(ValueError, match=r"observation_dim must be an int in \[1, feature_dim - 2\] = \[1, 5\]"):
        AMFLoss(enc, 6)
    with pytest.raises(ValueError, match="lam must be a finite number >= 0"):
        AMFLoss(enc, 4, lam=-1.0)
    with pytest.raises(TypeError, match="generator must be a torch.Generator"):
        AMFLoss(enc, 4, generator=3)
    loss = AMFLoss(enc, 4)
    td = random_batch(2, 3, 4, 4, 3, seed=0, dtype=torch.float32)
    with pytest.raises(ValueError, match="needs >= 2 segments per policy"):
        loss(td[:, :1])
    with pytest.raises(ValueError, match="needs >= 2 policies"):
        loss(td[:1])
    assert torch.isfinite(AMFLoss(enc, 4, lam=0.0)(td[:1])["loss_imitation"])  # imitation alone needs no negatives
    with pytest.raises(KeyError, match="rename with set_keys"):
        loss(td.exclude("trajectory_mask"))
    with pytest.raises(ValueError, match=r"trajectory must be a floating-point tensor \[A, K, T, F\]"):
        loss(TensorDict({"trajectory": td["trajectory"][0], "trajectory_mask": td["trajectory_mask"][0]}, batch_size=[3]))
    bad = td.clone()
    bad["trajectory"][0, 0, 0, 4:] = 0.5
    with pytest.raises(ValueError, match="must be a one-hot action"):
        loss(bad)
    empty = td.clone()
    empty["trajectory_mask"][1, 2] = False
    with pytest.raises(ValueError, match=r"segment \[policy, segment\] = \[1, 2\] is fully masked"):
        loss(empty)
