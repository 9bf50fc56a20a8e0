"""CRPB (eq. 15) and the Euclidean cluster ratio against a by-hand float64 computation."""

import math

import pytest
import torch

from torchrl_p2r import cluster_ratio, crpb


def d_eq2(x, y, c=1.0):
    sq = lambda v: sum(a * a for a in v)  # noqa: E731
    x, y = x.tolist(), y.tolist()
    diff = sq([a - b for a, b in zip(x, y)])
    return math.acosh(1 + 2 * c * diff / ((1 - c * sq(x)) * (1 - c * sq(y)))) / math.sqrt(c)


def d_euclid(x, y):
    return float((x.double() - y.double()).norm())


def eq15(z, ids, dist):
    groups = {}
    for zi, i in zip(z, ids.tolist()):
        groups.setdefault(i, []).append(zi)
    A = len(groups)
    intra = sum(
        sum(dist(a, b) for i, a in enumerate(m) for j, b in enumerate(m) if i != j) / len(m) ** 2 for m in groups.values()
    ) / A
    inter = 0.0
    for pa, ma in groups.items():
        for pb, mb in groups.items():
            if pa != pb:
                k = min(len(ma), len(mb))
                inter += sum(dist(ma[i], mb[i]) for i in range(k)) / k
    return intra / (inter / (A * (A - 1)))


def clustered(n_per, centres, spread, seed=0, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    ids = torch.arange(len(centres)).repeat_interleave(torch.tensor(n_per))
    centres = torch.tensor(centres, dtype=torch.float64)
    z = centres[ids] + spread * torch.randn(len(ids), centres.shape[1], generator=gen, dtype=torch.float64)
    perm = torch.randperm(len(ids), generator=gen)
    return z[perm].to(dtype), ids[perm] * 3 + 1  # shuffled order, non-contiguous ids


@pytest.mark.parametrize("c", [1.0, 0.5])
def test_crpb_is_eq15(c):
    z, ids = clustered([4, 5, 3], [[0.3, 0.1], [-0.4, 0.2], [0.0, -0.5]], 0.08)
    expected = eq15(z, ids, lambda a, b: d_eq2(a, b, c))
    assert crpb(z, ids, c) == pytest.approx(expected, rel=1e-10)
    assert expected < 0.5  # tight clusters


def test_cluster_ratio_is_eq15_with_euclidean_distance():
    z, ids = clustered([4, 4, 6], [[3.0, 0.0], [0.0, 5.0], [-2.0, -2.0]], 0.5, seed=1)
    assert cluster_ratio(z, ids) == pytest.approx(eq15(z, ids, d_euclid), rel=1e-10)


def test_float32_input_is_measured_in_float64():
    z, ids = clustered([3, 3], [[0.5, 0.0], [-0.5, 0.0]], 0.1, seed=2, dtype=torch.float32)
    assert crpb(z, ids) == pytest.approx(eq15(z.double(), ids, d_eq2), rel=1e-12)


def test_no_signal_gives_a_ratio_near_one():
    gen = torch.Generator().manual_seed(3)
    z = torch.randn(400, 3, generator=gen, dtype=torch.float64) * 0.2
    ids = torch.randint(4, (400,), generator=gen)
    assert crpb(z, ids) == pytest.approx(1.0, abs=0.1)
    assert cluster_ratio(z, ids) == pytest.approx(1.0, abs=0.1)


def test_bad_input_errors():
    z, ids = clustered([3, 3], [[0.5, 0.0], [-0.5, 0.0]], 0.1)
    with pytest.raises(ValueError, match="needs >= 2 distinct policies"):
        crpb(z, torch.zeros_like(ids))
    with pytest.raises(ValueError, match=r"inside the ball .* embedding 0 has √c‖z‖=1.2"):
        crpb(torch.cat([torch.tensor([[1.2, 0.0]], dtype=torch.float64), z]), torch.cat([ids[:1], ids]))
    with pytest.raises(ValueError, match=r"policy_ids must have shape \(6,\)"):
        crpb(z, ids[:5])
    with pytest.raises(ValueError, match="curvature c must be a finite number > 0"):
        crpb(z, ids, c=-1)
    with pytest.raises(ValueError, match="undefined: every embedding of different policies coincides"):
        cluster_ratio(torch.zeros(4, 2), torch.tensor([0, 0, 1, 1]))
