"""LIAM: the loss against its formula by hand in float64, gradients, the online module in a collector
(resets at episode starts, equal to the sequence method), and learning on the two-agent synthetic game."""

import math
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.modules import ProbabilisticActor, set_recurrent_mode

from torchrl_p2r.encoders.liam import LIAMEncoder, LIAMOnlineEncoder, previous_actions
from torchrl_p2r.metrics import cluster_ratio
from torchrl_p2r.objectives.liam import LIAM_LR, LIAMLoss, liam_update
from torchrl_p2r.synthetic import play_two_agent, two_agent_game

sys.path.insert(0, str(Path(__file__).parent))
from toy_env import NUM_ACTIONS, ToyCoopEnv  # noqa: E402


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


# --- (a) the loss, by hand ---------------------------------------------------------------------

D, K, H, FC, Z, DEC = 3, 3, 4, 5, 2, 6


def small_batch():
    """B=2 sequences of T=4 steps; row 0 restarts an episode at t=2 and has t=3 masked out; row 1 continues
    an episode (stored state and previous action at t=0) and its slot 1 is scripted (not a learner)."""
    gen = torch.Generator().manual_seed(0)
    B, T = 2, 4
    obs = torch.randn(B, T, 2, D, generator=gen, dtype=torch.float64)
    action = torch.randint(K, (B, T, 2), generator=gen)
    is_init = torch.tensor([[True, False, True, False], [False, False, False, False]])[..., None]
    learner = torch.ones(B, T, 2, dtype=torch.bool)
    learner[1, :, 1] = False
    learner[0, 1, 1] = False  # one step of a learner slot left out
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    h = torch.randn(B, T, 2, H, generator=gen, dtype=torch.float64)
    c = torch.randn(B, T, 2, H, generator=gen, dtype=torch.float64)
    prev = torch.tensor([[-1, -1], [2, 0]])[:, None].expand(B, T, 2).clone()
    return TensorDict(
        {
            ("agents", "observation"): obs,
            ("agents", "action"): action,
            "is_init": is_init,
            ("agents", "learner"): learner,
            ("collector", "mask"): mask,
            ("agents", "liam_h"): h,
            ("agents", "liam_c"): c,
            ("agents", "liam_prev_action"): prev,
        },
        batch_size=[B, T],
    )


def small_loss(sees_observation=True):
    torch.manual_seed(0)
    encoder = LIAMEncoder(D, K, hidden=H, fc=FC, embedding_dim=Z).double()
    return LIAMLoss(encoder, hidden=DEC, observation_coeff=0.7, action_coeff=1.3,
                    action_decoder_sees_observation=sees_observation).double()


def sigmoid(x):
    return 1 / (1 + torch.exp(-x))


def mlp_by_hand(seq, x):
    l1, l2, l3 = seq[0], seq[2], seq[4]
    x = torch.clamp(l1.weight @ x + l1.bias, min=0)
    x = torch.clamp(l2.weight @ x + l2.bias, min=0)
    return l3.weight @ x + l3.bias


def loss_by_hand(loss, td):
    """The LIAM objective written out: per (row, slot) an LSTM over own obs ⊕ one-hot(previous own action),
    z = W2 relu(W1 h + b1) + b2; ½‖ô − o_other‖² and −log p(a_other); means over the valid steps."""
    enc = loss.encoder
    lstm = enc.lstm
    obs, act = td["agents", "observation"], td["agents", "action"]
    is_init, learner, mask = td["is_init"][..., 0], td["agents", "learner"], td["collector", "mask"]
    B, T = td.shape
    obs_terms, act_terms = [], []
    for b in range(B):
        for i in range(2):
            if not (learner[b, :, i] & mask[b]).any():
                continue  # a scripted slot is not embedded
            h = td["agents", "liam_h"][b, 0, i].clone()
            c = td["agents", "liam_c"][b, 0, i].clone()
            prev = int(td["agents", "liam_prev_action"][b, 0, i])
            for t in range(T):
                if is_init[b, t]:
                    h, c, prev = torch.zeros(H, dtype=torch.float64), torch.zeros(H, dtype=torch.float64), -1
                elif t > 0:
                    prev = int(act[b, t - 1, i])
                onehot = torch.zeros(K, dtype=torch.float64)
                if prev >= 0:
                    onehot[prev] = 1.0
                x = torch.cat([obs[b, t, i], onehot])
                gates = lstm.weight_ih_l0 @ x + lstm.bias_ih_l0 + lstm.weight_hh_l0 @ h + lstm.bias_hh_l0
                gi, gf, gg, go = gates[:H], gates[H:2 * H], gates[2 * H:3 * H], gates[3 * H:]
                c = sigmoid(gf) * c + sigmoid(gi) * torch.tanh(gg)
                h = sigmoid(go) * torch.tanh(c)
                z = enc.embedding.weight @ torch.clamp(enc.fc1.weight @ h + enc.fc1.bias, min=0) + enc.embedding.bias
                if not (learner[b, t, i] and mask[b, t]):
                    continue
                other_obs, other_act = obs[b, t, 1 - i], int(act[b, t, 1 - i])
                o_hat = mlp_by_hand(loss.observation_decoder, z)
                obs_terms.append(0.5 * float(((o_hat - other_obs) ** 2).sum().detach()))
                dec_in = torch.cat([z, other_obs]) if loss.action_decoder_sees_observation else z
                logits = mlp_by_hand(loss.action_decoder, dec_in).detach().tolist()
                log_norm = math.log(sum(math.exp(v) for v in logits))
                act_terms.append(log_norm - logits[other_act])
    n = len(obs_terms)
    return 0.7 * sum(obs_terms) / n, 1.3 * sum(act_terms) / n, n


@pytest.mark.parametrize("sees_observation", [True, False])
def test_loss_equals_formula_by_hand(sees_observation):
    loss, td = small_loss(sees_observation), small_batch()
    out = loss(td)
    expected_obs, expected_act, n = loss_by_hand(loss, td)
    assert n == 3 + 2 + 4  # row 0 slot 0: t < 3 (mask); row 0 slot 1: t = 0, 2 (learner, mask); row 1 slot 0: all 4
    assert set(out.keys()) == {"loss_observation", "loss_action", "action_accuracy"}
    assert out["loss_observation"].item() == pytest.approx(expected_obs, rel=1e-12)
    assert out["loss_action"].item() == pytest.approx(expected_act, rel=1e-12)


def test_loss_without_optional_keys_starts_rows_from_zero_state():
    """No learner/mask/state keys: every slot of every step counts, each row starts from zeros."""
    loss, td = small_loss(), small_batch()
    bare = td.select(("agents", "observation"), ("agents", "action"), "is_init")
    full = td.clone()
    full[("agents", "learner")].fill_(True)
    full[("collector", "mask")].fill_(True)
    full[("agents", "liam_h")].zero_()
    full[("agents", "liam_c")].zero_()
    full[("agents", "liam_prev_action")].fill_(-1)
    expected_obs, expected_act, n = loss_by_hand(loss, full)
    out = loss(bare)
    assert n == 2 * 4 * 2
    assert out["loss_observation"].item() == pytest.approx(expected_obs, rel=1e-12)
    assert out["loss_action"].item() == pytest.approx(expected_act, rel=1e-12)


# --- (b) gradients -----------------------------------------------------------------------------


@pytest.mark.parametrize("sees_observation", [True, False])
def test_gradients_reach_encoder_and_both_decoders(sees_observation):
    loss, td = small_loss(sees_observation), small_batch()
    out = loss(td)
    (out["loss_observation"] + out["loss_action"]).backward()
    modules = {"encoder": loss.encoder, "observation_decoder": loss.observation_decoder, "action_decoder": loss.action_decoder}
    for name, module in modules.items():
        for pname, p in module.named_parameters():
            assert p.grad is not None, f"{name}.{pname} got no gradient"
            assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, f"{name}.{pname} has a zero gradient"
    # the parameters of the loss are exactly these (one optimiser over loss.parameters())
    assert {id(p) for p in loss.parameters()} == {id(p) for m in modules.values() for p in m.parameters()}
    # the clip helper clips the two groups separately (agent.py:78-79)
    enc_norm, dec_norm = loss.clip_grad_norm_(1e-3)
    assert enc_norm > 1e-3 and dec_norm > 1e-3
    for group in (list(loss.encoder.parameters()), [p for m in loss.decoders() for p in m.parameters()]):
        assert float(torch.stack([p.grad.norm() for p in group]).norm()) == pytest.approx(1e-3, rel=1e-4)  # clip scales by max/(norm + 1e-6)


def test_bad_input_is_named():
    loss, td = small_loss(), small_batch()
    with pytest.raises(KeyError, match="observation"):
        loss(td.exclude(("agents", "observation")))
    bad = td.clone()
    bad["agents", "action"][0, 0, 0] = K
    with pytest.raises(ValueError, match=r"actions must lie in \[0, 3\)"):
        loss(bad)
    with pytest.raises(ValueError, match="observation has 2 features"):
        loss(td.set(("agents", "observation"), td["agents", "observation"][..., :2].clone()))
    none = small_batch()
    none["agents", "learner"].fill_(False)
    with pytest.raises(ValueError, match="no step to learn from"):
        loss(none)
    with pytest.raises(ValueError, match=r"\[B, T\]"):
        loss(small_batch()[0])
    enc = LIAMEncoder(D, K)
    with pytest.raises(ValueError, match=r"prev_action must lie in \[-1, 3\)"):
        enc.step(torch.zeros(2, D), torch.tensor([0, 3]))
    with pytest.raises(ValueError, match=r"prev_action must lie in \[-1, 3\) \(-1 = none\), got \[-2\]"):
        enc.step(torch.zeros(2, D), torch.tensor([-2, 0]))
    with pytest.raises(ValueError, match=r"got \[255\]"):  # no wrap-around to "none" in a narrow dtype
        enc.step(torch.zeros(2, D), torch.tensor([255, 0], dtype=torch.uint8))
    with pytest.raises(ValueError, match="embedding_dim must be a positive int"):
        LIAMEncoder(D, K, embedding_dim=0)


def cell_by_hand(enc, x, h, c):
    """torch.nn.LSTM's cell written out in float64, gate order (i, f, g, o)."""
    lstm = enc.lstm
    gates = x @ lstm.weight_ih_l0.double().T + lstm.bias_ih_l0.double() + h @ lstm.weight_hh_l0.double().T + lstm.bias_hh_l0.double()
    gi, gf, gg, go = gates.chunk(4, -1)
    c = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
    return torch.sigmoid(go) * torch.tanh(c), c


def test_step_equals_the_lstm_cell_by_hand_and_follows_parameter_updates():
    """``step`` (the collection's and GAE's one step) is torch.nn.LSTM's cell: float64 to 1e-12, float32 to 1e-6;
    it follows an in-place update of the weights (also one that bumps no version counter, as a fused optimiser
    step) and a load_state_dict; where autograd records, its gradients are the cell's."""
    gen = torch.Generator().manual_seed(3)
    enc64 = LIAMEncoder(D, K, hidden=H, fc=FC, embedding_dim=Z).double()
    obs = torch.randn(7, D, generator=gen, dtype=torch.float64)
    prev = torch.tensor([-1, 0, 1, 2, 0, -1, 2])
    h, c = torch.randn(7, H, generator=gen, dtype=torch.float64), 3 * torch.randn(7, H, generator=gen, dtype=torch.float64)
    x = torch.cat([obs, torch.nn.functional.one_hot(prev.clamp(min=0), K).double() * (prev >= 0).unsqueeze(-1)], -1)
    with torch.no_grad():
        z, h1, c1 = enc64.step(obs, prev, h, c)
        h_ref, c_ref = cell_by_hand(enc64, x, h, c)
        torch.testing.assert_close(h1, h_ref, atol=1e-12, rtol=0)
        torch.testing.assert_close(c1, c_ref, atol=1e-12, rtol=0)
        torch.testing.assert_close(z, enc64.head(h_ref), atol=1e-12, rtol=0)
        enc32 = LIAMEncoder(D, K, hidden=H, fc=FC, embedding_dim=Z)
        enc32.load_state_dict({k: v.float() for k, v in enc64.state_dict().items()})
        _, h32, c32 = enc32.step(obs.float(), prev, h.float(), c.float())
        torch.testing.assert_close(h32.double(), h_ref, atol=1e-6, rtol=0)
        torch.testing.assert_close(c32.double(), c_ref, atol=1e-6, rtol=0)
        # new weights in place, the collection copy's refresh and a fused optimiser step alike: the next step uses them
        for p in enc64.lstm.parameters():
            p.mul_(-0.5)
        enc64.step(obs, prev, h, c)
        enc64.lstm.weight_hh_l0.data.add_(0.25)  # through .data: no version bump
        h_ref2, _ = cell_by_hand(enc64, x, h, c)
        assert (h_ref2 - h_ref).abs().max() > 1e-2
        torch.testing.assert_close(enc64.step(obs, prev, h, c)[1], h_ref2, atol=1e-12, rtol=0)
        fresh = LIAMEncoder(D, K, hidden=H, fc=FC, embedding_dim=Z).double()
        enc64.load_state_dict(fresh.state_dict())
        torch.testing.assert_close(enc64.step(obs, prev, h, c)[1], cell_by_hand(fresh, x, h, c)[0], atol=1e-12, rtol=0)
    z, _, _ = enc64.step(obs, prev, h, c)
    z.square().sum().backward()
    for name, p in enc64.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    lstm = enc64.lstm
    h_ref, _ = cell_by_hand(enc64, x, h, c)
    expected = torch.autograd.grad(enc64.head(h_ref).square().sum(), lstm.weight_hh_l0)[0]
    torch.testing.assert_close(lstm.weight_hh_l0.grad, expected, atol=1e-12, rtol=0)


# --- (c) the online module in a collector ------------------------------------------------------

HORIZON, NUM_ENVS, STEPS = 5, 3, 12  # a batch of 12 steps: episodes end in its middle


def collected_batches(online, num_batches=2):
    env = TransformedEnv(ToyCoopEnv(NUM_ENVS, horizon=HORIZON, seed=0), Compose(InitTracker(), online.make_tensordict_primer()))
    obs_dim, z_dim = NUM_ACTIONS + 1, online.encoder.embedding_dim
    torch.manual_seed(1)
    # the actor reads the embedding: the online module must run before it, the recorder after it
    logits = TensorDictModule(
        lambda o, z, w=torch.randn(obs_dim + z_dim, NUM_ACTIONS): torch.cat([o, z], -1) @ w,
        in_keys=[("agents", "observation"), ("agents", "embedding")], out_keys=[("agents", "logits")],
    )
    actor = ProbabilisticActor(logits, in_keys={"logits": ("agents", "logits")}, out_keys=[("agents", "action")],
                               distribution_class=Categorical, return_log_prob=True)
    policy = TensorDictSequential(online, actor, online.action_recorder())
    collector = Collector(env, policy, frames_per_batch=NUM_ENVS * STEPS, total_frames=NUM_ENVS * STEPS * num_batches,
                          auto_register_policy_transforms=False)
    batches = [b.clone() for b in collector]
    collector.shutdown()
    return batches


def test_online_module_resets_at_episode_starts_and_matches_sequence():
    torch.manual_seed(0)
    encoder = LIAMEncoder(NUM_ACTIONS + 1, NUM_ACTIONS)
    online = LIAMOnlineEncoder(encoder)
    batches = collected_batches(online)
    first, second = batches
    assert first.shape == second.shape == (NUM_ENVS, STEPS)
    assert first["agents", "embedding"].shape == (NUM_ENVS, STEPS, 2, 20)
    is_init = first["is_init"][..., 0]
    assert is_init[:, 0].all() and is_init[:, HORIZON].all() and is_init[:, 1:].sum() == NUM_ENVS * 2  # mid-batch resets
    for batch in batches:
        obs, action, init = batch["agents", "observation"], batch["agents", "action"], batch["is_init"][..., 0]
        emb = batch["agents", "embedding"]
        # the state the env carried: previous action -1 and zero h, c at every episode start (primer + reset)
        assert (batch["agents", "liam_prev_action"][init] == -1).all()
        assert (batch["agents", "liam_h"][init] == 0).all() and (batch["agents", "liam_c"][init] == 0).all()
        # where an episode starts, the embedding is a fresh rollout's first embedding for that observation,
        # even from a stale state (the module resets, it does not rely on the primer)
        b, t = init.nonzero(as_tuple=True)
        fresh = TensorDict({("agents", "observation"): obs[b, t], "is_init": torch.ones(len(b), 1, dtype=torch.bool),
                            ("agents", "liam_h"): torch.randn(len(b), 2, encoder.hidden),
                            ("agents", "liam_c"): torch.randn(len(b), 2, encoder.hidden),
                            ("agents", "liam_prev_action"): torch.full((len(b), 2), 3)}, batch_size=[len(b)])
        torch.testing.assert_close(online(fresh)["agents", "embedding"], emb[b, t], atol=1e-6, rtol=0)
        # without the reset the embedding would differ there (the test can fail)
        stale = fresh.clone().set("is_init", torch.zeros(len(b), 1, dtype=torch.bool))
        assert (online(stale)["agents", "embedding"] - emb[b, t]).abs().max() > 1e-3
        # the sequence method over the collected batch, with the same is_init and the stored state at t = 0
        # (the second batch continues the episodes of the first), gives the online per-step embeddings
        prev = previous_actions(action, init, batch["agents", "liam_prev_action"][:, 0])
        assert (prev == batch["agents", "liam_prev_action"]).all()
        for i in range(2):
            z = encoder.sequence(obs[:, :, i], prev[:, :, i], init, batch["agents", "liam_h"][:, 0, i],
                                 batch["agents", "liam_c"][:, 0, i])
            torch.testing.assert_close(z.detach(), emb[:, :, i], atol=1e-6, rtol=0)
        # the state written under "next" is the one read at the next step, within an episode
        cont = ~init[:, 1:]
        torch.testing.assert_close(batch["next", "agents", "liam_h"][:, :-1][cont], batch["agents", "liam_h"][:, 1:][cont])
        # recurrent mode (TorchRL's set_recurrent_mode) recomputes the same embeddings over the batch
        with set_recurrent_mode(True):
            again = online(batch.select(*online.in_keys, ("agents", "action")).clone())
        torch.testing.assert_close(again["agents", "embedding"], emb, atol=1e-6, rtol=0)
        torch.testing.assert_close(again["next", "agents", "liam_h"], batch["next", "agents", "liam_h"], atol=1e-6, rtol=0)
        assert not again["agents", "embedding"].requires_grad  # z enters actor and critic detached
    # the second batch's rows start mid-episode: from zeros the first embedding would differ
    z0 = encoder.sequence(second["agents", "observation"][:, :, 0], previous_actions(second["agents", "action"][:, :, 0],
                          second["is_init"][..., 0]), second["is_init"][..., 0])
    assert not second["is_init"][:, 0].any()
    assert (z0[:, 0] - second["agents", "embedding"][:, 0, 0]).abs().max() > 1e-3


def test_states_rebuilt_for_chunks_equal_the_collected_ones():
    """liam_update cuts a batch into chunks that start from the state before their first step: the one the
    collector stored, or, for batches without it, the one rebuilt with the current weights; both agree."""
    from torchrl_p2r.objectives.liam import _state_along

    torch.manual_seed(0)
    encoder = LIAMEncoder(NUM_ACTIONS + 1, NUM_ACTIONS)
    online = LIAMOnlineEncoder(encoder)
    first = collected_batches(online, num_batches=1)[0]
    loss = LIAMLoss(online)
    keys = [("agents", "liam_h"), ("agents", "liam_c"), ("agents", "liam_prev_action")]
    rebuilt = _state_along(loss, first.exclude(*keys))
    for key in keys:
        torch.testing.assert_close(rebuilt[key], first[key], atol=1e-6, rtol=0)
    # a chunk's loss from the stored state equals the loss of those steps within the whole sequence
    steps = torch.zeros(NUM_ENVS, STEPS, dtype=torch.bool)
    steps[:, 7:11] = True
    whole = first.clone().set(("collector", "mask"), steps)
    chunk = first[:, 7:11]
    for name in ("loss_observation", "loss_action"):
        torch.testing.assert_close(loss(chunk)[name], loss(whole)[name], atol=1e-6, rtol=1e-6)
    # one update over 5-step chunks changes every parameter group
    before = [p.detach().clone() for p in loss.parameters()]
    stats = liam_update(loss, torch.optim.Adam(loss.parameters(), lr=LIAM_LR), first)
    assert set(stats) == {"loss_observation", "loss_action", "action_accuracy"}
    assert all((p.detach() != q).any() for p, q in zip(loss.parameters(), before))


# --- (d) learning on the two-agent synthetic game ----------------------------------------------

EPISODE, ITERATIONS, PER_POLICY, LAST = 40, 150, 8, 10


def game_batch(game, per_policy, generator):
    td = play_two_agent(game, torch.arange(game.num_policies).repeat(per_policy), EPISODE, generator)
    # slot 1 is scripted: it is modelled, never embedded
    return td.set(("agents", "learner"), torch.tensor([True, False]).expand(*td.shape, 2).clone())


def controlled_embeddings(encoder, td):
    obs, action, init = td["agents", "observation"][:, :, 0], td["agents", "action"][:, :, 0], td["is_init"][..., 0]
    with torch.no_grad():
        return encoder.sequence(obs, previous_actions(action, init), init)


def test_liam_learns_to_tell_modelled_policies_apart():
    """After training with the authors' schedule and defaults, the controlled agent's embeddings at the end of
    held-out episodes separate the 5 modelled policies, and the decoders beat the data-free predictions.

    LIAM's z also carries the modelled agent's current observation (the observation decoder reads z alone),
    so the embedding of a single step varies with the state; the cluster ratio of the final step's z is
    measured as is and conditioned on the final state, and that of the mean z over the last 10 steps, in
    which the state averages out, is the one held to < 0.5."""
    gen = torch.Generator().manual_seed(0)
    game = two_agent_game(num_states=6, num_actions=4, num_policies=5, generator=gen)
    torch.manual_seed(0)
    encoder = LIAMEncoder(game.observation_dim, game.num_actions)
    loss = LIAMLoss(encoder)
    optimiser = torch.optim.Adam(loss.parameters(), lr=LIAM_LR)
    held_out = game_batch(game, 20, torch.Generator().manual_seed(123))
    ids = held_out["policy_id"][:, -1]

    def ratios():
        z = controlled_embeddings(encoder, held_out)
        final_state = held_out["agents", "observation"][:, -1, 1, : game.num_states].argmax(-1)
        by_state = [cluster_ratio(z[final_state == s, -1], ids[final_state == s])
                    for s in range(game.num_states) if len(ids[final_state == s].unique()) > 1]
        return cluster_ratio(z[:, -LAST:].mean(1), ids), cluster_ratio(z[:, -1], ids), sum(by_state) / len(by_state)

    before = ratios()
    seen = []
    for _ in range(ITERATIONS):  # one iteration's sequences, one pass in 5-step chunks
        batch = game_batch(game, PER_POLICY, gen)
        liam_update(loss, optimiser, batch)
        seen.append(batch)
    after = ratios()
    print(f"cluster ratio (mean of last {LAST} z, final z, final z given the final state): "
          f"untrained {tuple(round(r, 3) for r in before)}, trained {tuple(round(r, 3) for r in after)}")
    assert after[0] < 0.5 and after[0] < 0.6 * before[0]
    assert after[1] < 0.8 * before[1]
    assert after[2] < 0.5 and after[2] < 0.6 * before[2]

    # reconstruction on held-out episodes vs predicting the training data's mean observation / action marginal
    seen = torch.cat(seen, 0)
    other_obs = seen["agents", "observation"][:, :, 1].flatten(0, 1)
    other_act = seen["agents", "action"][:, :, 1].flatten()
    marginal = torch.bincount(other_act, minlength=game.num_actions).double() / len(other_act)
    test_obs = held_out["agents", "observation"][:, :, 1].flatten(0, 1)
    test_act = held_out["agents", "action"][:, :, 1].flatten()
    mean_obs_err = float(0.5 * (test_obs - other_obs.mean(0)).square().sum(-1).mean())
    marginal_ce = float(-marginal.log()[test_act].mean())
    with torch.no_grad():
        out = loss(held_out)
    print(f"held-out: observation {out['loss_observation']:.4f} vs mean {mean_obs_err:.4f}; "
          f"action cross-entropy {out['loss_action']:.4f} vs marginal {marginal_ce:.4f}")
    assert float(out["loss_observation"]) < 0.1 * mean_obs_err
    assert float(out["loss_action"]) < marginal_ce - 0.2
