"""P2R learns to tell policies apart: trajectories of random stochastic policies on a small MDP."""

import pytest
import torch

from torchrl_p2r import P2REncoder, P2RLoss, crpb, riemannian_optimizer
from torchrl_p2r.synthetic import random_mdp, sample_trajectories

NUM_STATES, NUM_ACTIONS, NUM_POLICIES, T, W = 6, 4, 5, 24, 4


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def make_mdp(seed=0):
    return random_mdp(NUM_STATES, NUM_ACTIONS, NUM_POLICIES, torch.Generator().manual_seed(seed))


def sample(transitions, policies, per_policy, gen):
    return sample_trajectories(transitions, policies, per_policy, T, gen)


def train(mode, algorithm, lr, iterations=250, seed=0):
    transitions, policies = make_mdp()
    # the policies are distinct: in every pair, some state's action distributions differ by >= 0.3 in total variation
    tv = 0.5 * (policies[:, None] - policies[None]).abs().sum(-1).amax(-1)
    assert (tv + torch.eye(NUM_POLICIES) >= 0.3).all()
    torch.manual_seed(seed)
    encoder = P2REncoder(NUM_STATES + NUM_ACTIONS, W, hidden=(32, 32), embedding_dim=4)
    loss = P2RLoss(encoder, mode=mode, beta=1.0, epsilon=1.0, mu=0.1)
    opt = riemannian_optimizer(encoder, lr=lr, algorithm=algorithm)
    held_out = sample(transitions, policies, 20, torch.Generator().manual_seed(1000))
    with torch.no_grad():
        before = loss(held_out)
        crpb_before = crpb(encoder(held_out)["embedding"], held_out["policy_id"])
    gen = torch.Generator().manual_seed(seed + 1)
    for _ in range(iterations):
        out = loss(sample(transitions, policies, 8, gen))
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
    with torch.no_grad():
        z = encoder(held_out)["embedding"]
        after = loss(held_out)
    assert torch.isfinite(z).all() and (z.norm(dim=-1) < 1).all()
    return before, after, crpb_before, z, held_out["policy_id"]


def total(out):
    return float(sum(v for k, v in out.items() if k.startswith("loss_")))


def test_ensemble_loss_separates_held_out_policies():
    before, after, crpb_before, z, ids = train("ens", "adam", lr=1e-2)
    crpb_after = crpb(z, ids)
    assert crpb_after < 0.5, (crpb_before, crpb_after)
    assert crpb_after < crpb_before
    assert total(after) < total(before)


@pytest.mark.parametrize("mode, algorithm, lr", [("con", "sgd", 0.1), ("dis", "adam", 1e-2)])
def test_consistency_and_discrimination_ablations_train(mode, algorithm, lr):
    before, after, _, z, ids = train(mode, algorithm, lr, iterations=100)
    assert total(after) < total(before)  # on held-out trajectories
    if mode == "con":  # pulls each policy's embeddings together
        assert after["distance_intra"] < before["distance_intra"]
    else:  # pushes different policies apart
        assert after["distance_inter"] > before["distance_inter"]
        assert crpb(z, ids) < 1
