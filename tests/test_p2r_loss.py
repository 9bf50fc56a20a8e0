"""P2RLoss against eq. 11 and eq. 12 computed by hand in float64; gradients; keys; bad input."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_p2r import P2REncoder, P2RLoss

EPS, MU, BETA = 0.7, 0.3, 0.5


def labelled_set(c=1.0, dtype=torch.float64):
    """Policies 7, 2, 5 with 3, 4 and 2 embeddings, interleaved."""
    ids = torch.tensor([7, 2, 2, 5, 7, 2, 7, 5, 2])
    gen = torch.Generator().manual_seed(0)
    z = torch.randn(len(ids), 3, generator=gen, dtype=torch.float64)
    z = z / z.norm(dim=-1, keepdim=True) * torch.rand(len(ids), 1, generator=gen, dtype=torch.float64) * 0.9
    return (z / math.sqrt(c)).to(dtype), ids


def d_eq2(x, y, c):
    """Eq. 2 for curvature c: acosh(1 + 2c‖x-y‖² / ((1-c‖x‖²)(1-c‖y‖²))) / √c, as Python floats."""
    x, y = x.tolist(), y.tolist()
    sq = lambda v: sum(a * a for a in v)  # noqa: E731
    diff = sq([a - b for a, b in zip(x, y)])
    return math.acosh(1 + 2 * c * diff / ((1 - c * sq(x)) * (1 - c * sq(y)))) / math.sqrt(c)


def by_policy(z, ids):
    groups = {}
    for zi, i in zip(z, ids.tolist()):
        groups.setdefault(i, []).append(zi)
    return groups


def eq11(z, ids, c):
    groups = by_policy(z, ids)
    total = 0.0
    for members in groups.values():
        terms = [
            math.log(1 + d_eq2(a, b, c) / EPS) + MU * math.log(1 / (1 - math.sqrt(c) * float(a.norm())))
            for i, a in enumerate(members)
            for j, b in enumerate(members)
            if i != j
        ]
        total += sum(terms) / len(terms)
    return total / len(groups)


def eq12(z, ids, c):
    groups = by_policy(z, ids)
    total = 0.0
    for a, members_a in groups.items():
        for b, members_b in groups.items():
            if a != b:
                k = min(len(members_a), len(members_b))
                total += sum(math.log(1 + d_eq2(members_a[i], members_b[i], c) / EPS) for i in range(k)) / k
    return total / len(groups)


def mean_distances(z, ids, c):
    intra, inter = [], []
    for i in range(len(ids)):
        for j in range(len(ids)):
            if i != j:
                (intra if ids[i] == ids[j] else inter).append(d_eq2(z[i], z[j], c))
    return sum(intra) / len(intra), sum(inter) / len(inter)


def run(loss, z, ids):
    return loss(TensorDict({"embedding": z, "policy_id": ids}, batch_size=[len(ids)]))


@pytest.mark.parametrize("c", [1.0, 2.0])
def test_matches_eq11_and_eq12_by_hand(c):
    z, ids = labelled_set(c)
    con, dis = eq11(z, ids, c), eq12(z, ids, c)
    intra, inter = mean_distances(z, ids, c)
    kw = dict(epsilon=EPS, mu=MU, beta=BETA, c=c)
    out = run(P2RLoss(mode="con", **kw), z, ids)
    assert set(out.keys()) == {"loss_con", "distance_intra", "distance_inter"}
    assert float(out["loss_con"]) == pytest.approx(con, rel=1e-10)
    assert float(out["distance_intra"]) == pytest.approx(intra, rel=1e-10)
    assert float(out["distance_inter"]) == pytest.approx(inter, rel=1e-10)
    out = run(P2RLoss(mode="dis", **kw), z, ids)
    assert float(out["loss_dis"]) == pytest.approx(-dis, rel=1e-10)
    out = run(P2RLoss(mode="ens", **kw), z, ids)
    assert float(out["loss_con"]) == pytest.approx(con, rel=1e-10)
    assert float(out["loss_dis"]) == pytest.approx(-BETA * dis, rel=1e-10)  # L_ens = L_con - β L_dis


def test_float32_embeddings_give_float32_losses():
    z, ids = labelled_set()
    out = run(P2RLoss(mode="ens", epsilon=EPS, mu=MU, beta=BETA), z.float(), ids)
    assert out["loss_con"].dtype == torch.float32
    assert float(out["loss_con"]) == pytest.approx(eq11(z, ids, 1.0), rel=1e-5)


def test_leading_batch_dims_are_flattened():
    z, ids = labelled_set()
    loss = P2RLoss(mode="ens")
    flat = run(loss, z[:8], ids[:8])
    nested = loss(TensorDict({"embedding": z[:8].reshape(2, 4, 3), "policy_id": ids[:8].reshape(2, 4)}, [2, 4]))
    torch.testing.assert_close(nested["loss_con"], flat["loss_con"])


@pytest.mark.parametrize("mode", ["con", "dis", "ens"])
def test_gradients_reach_every_encoder_parameter(mode):
    torch.manual_seed(0)
    enc = P2REncoder(6, 3, hidden=(8, 8), embedding_dim=2)
    loss = P2RLoss(enc, mode=mode)
    assert loss.in_keys == ["trajectory", "trajectory_mask", "policy_id"]
    assert set(loss.parameters()) == set(enc.parameters())
    td = TensorDict(
        {
            "trajectory": torch.randn(12, 7, 6),
            "trajectory_mask": torch.ones(12, 7, dtype=torch.bool),
            "policy_id": torch.arange(12) % 4,
        },
        batch_size=[12],
    )
    out = loss(td)
    assert "embedding" not in td.keys()  # the input is left as it was
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    trainable = [(n, p) for n, p in enc.named_parameters() if p.requires_grad]
    assert len(trainable) == 7  # 3 weights, 3 Möbius biases, the input scale
    for name, p in trainable:
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    # the encoder route gives the same values as precomputed embeddings
    with torch.no_grad():
        z = enc(td.clone())["embedding"]
    torch.testing.assert_close(run(P2RLoss(mode=mode), z, td["policy_id"])["distance_inter"], out["distance_inter"])


def test_set_keys_renames():
    z, ids = labelled_set()
    loss = P2RLoss(mode="ens", epsilon=EPS, mu=MU)
    loss.set_keys(embedding=("agents", "z"), policy_id="pid")
    assert loss.in_keys == [("agents", "z"), "pid"]
    assert loss.out_keys == ["loss_con", "loss_dis", "distance_intra", "distance_inter"]
    out = loss(TensorDict({"agents": {"z": z}, "pid": ids}, batch_size=[len(ids)]))
    assert float(out["loss_con"]) == pytest.approx(eq11(z, ids, 1.0), rel=1e-10)
    with pytest.raises(KeyError, match=r"reads the embedding from key \('agents', 'z'\), which the input lacks"):
        loss(TensorDict({"embedding": z, "policy_id": ids}, batch_size=[len(ids)]))
    loss.set_keys(embedding=None, policy_id=None)  # back to the defaults
    assert loss.in_keys == ["embedding", "policy_id"]


def test_bad_input_errors():
    z, ids = labelled_set()
    loss = P2RLoss(mode="ens")
    outside = z.clone()
    outside[4] = torch.tensor([0.8, 0.6, 0.1], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"inside the Poincaré ball \(√c‖z‖ < 1 with c=1.0\); embedding 4 has √c‖z‖=1.00"):
        run(loss, outside, ids)
    with pytest.raises(ValueError, match=r"policy_id must have shape \(9,\) .* got \(8,\)"):
        loss(TensorDict({"embedding": z, "policy_id": ids[:8]}, batch_size=[]))
    with pytest.raises(TypeError, match="policy_id must be an integer tensor, got dtype torch.float32"):
        run(loss, z, ids.float())
    with pytest.raises(ValueError, match=r"needs >= 2 embeddings per policy; policies \[5, 7\] have 1"):
        run(loss, z[:4], ids[:4])
    with pytest.raises(ValueError, match=r"needs >= 2 distinct policies, got ids \[2\]"):
        run(P2RLoss(mode="dis"), z[1:3], ids[1:3])
    with pytest.raises(ValueError, match="mode must be one of .* got 'sum'"):
        P2RLoss(mode="sum")
    with pytest.raises(ValueError, match="epsilon must be a finite number > 0, got 0"):
        P2RLoss(epsilon=0)
    with pytest.raises(ValueError, match="differs from the encoder's curvature"):
        P2RLoss(P2REncoder(3, 2, c=1.0), c=2.0)


def test_finite_values_and_gradients_at_the_boundary_in_float32():
    ids = torch.tensor([0, 0, 1, 1, 2, 2])
    z = torch.randn(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    z = (z / z.norm(dim=-1, keepdim=True) * (1 - 1e-7)).float().requires_grad_()
    out = run(P2RLoss(mode="ens"), z, ids)
    total = out["loss_con"] + out["loss_dis"]
    assert torch.isfinite(total)
    total.backward()
    assert torch.isfinite(z.grad).all()
