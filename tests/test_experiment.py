"""The loop of Algorithm 1 on a toy env: end to end, logs, checkpoints, exact resume, NaN stops, config errors."""
import functools
import json
import os
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toy_env import NUM_ACTIONS, ToyCoopEnv  # noqa: E402

from torchrl_p2r.checkpoint import IncompatibleCheckpointError  # noqa: E402
from torchrl_p2r.config import ConfigError, compose, validate_config  # noqa: E402
from torchrl_p2r.experiment import Experiment, NonFiniteError, build_experiment, representation_thread  # noqa: E402
from torchrl_p2r.methods.periodic import FrameSchedule  # noqa: E402
from torchrl_p2r.run_logger import read_scalar  # noqa: E402
from torchrl_p2r.tasks import Task  # noqa: E402

HORIZON, OBS_DIM = 10, NUM_ACTIONS + 1
SMALL = ["num_envs=8", "steps_per_batch=20", "frames=640", "model.actor_cells=[16]", "model.critic_cells=[16]",
         "model.obs_scale=1.0", "ppo.epochs=2", "ppo.minibatches=2", "shaping.horizon_frames=320",
         "eval.episodes_per_policy=2"]
PERIODIC_SMALL = ["segment_len=10", "trajectories=4", "steps=2", "buffer_capacity=16", "interval_start_frames=160", "interval_growth=2.0",
                  "interval_max_frames=320"]
METHOD_SMALL = {
    "none": [],
    "p2r": [f"p2r.{o}" for o in PERIODIC_SMALL] + ["p2r.window=5", "p2r.hidden=[16]"],
    "amf": [f"amf.{o}" for o in PERIODIC_SMALL] + ["amf.hidden=[16]", "amf.head_hidden=[16]"],
    "carl": [f"carl.{o}" for o in PERIODIC_SMALL] + ["carl.hidden_size=16", "carl.head_hidden=[16]"],
    "liam": ["liam.hidden=16", "liam.fc=16", "liam.decoder_hidden=16", "liam.embedding_dim=4"],
}
METHODS = list(METHOD_SMALL)


def make_toy(num_envs, seed, horizon=HORIZON, nan_at_step=None):
    return ToyCoopEnv(num_envs, horizon, seed=seed, nan_at_step=nan_at_step)


def toy_config(*overrides, method="p2r"):
    method = next((o.split("=", 1)[1] for o in overrides if o.startswith("method=")), method)
    return compose([f"method={method}", *SMALL, *METHOD_SMALL.get(method, []), *overrides])


def toy_experiment(cfg, run_dir, make_env=make_toy):
    validate_config(cfg)
    return Experiment(cfg, run_dir, Task("toy", make_env, OBS_DIM, NUM_ACTIONS, HORIZON))


def rows(run_dir, name):
    return read_scalar(Path(run_dir) / "logs", name)


def test_each_collected_batch_is_its_own_memory(tmp_path):
    """The in-process collector hands each batch over without a clone; a batch kept past the next is unchanged."""
    exp = toy_experiment(toy_config(method="liam"), tmp_path)
    collector = exp._make_collector(2 * exp.frames_per_batch)
    first = next(collector)
    kept = first.clone()
    second = next(collector)
    collector.shutdown()
    for key in kept.keys(True, True):
        assert torch.equal(first.get(key), kept.get(key)), key
        assert first.get(key).data_ptr() != second.get(key).data_ptr(), key
    assert not torch.equal(first.get(("agents", "observation")), second.get(("agents", "observation")))


@pytest.mark.parametrize("method", METHODS)
def test_runs_end_to_end_and_writes_results(tmp_path, method):
    summary = toy_experiment(toy_config(method=method), tmp_path).run()
    assert summary["iterations"] == 4 and summary["frames"] == 640
    assert [s for s, _ in rows(tmp_path, "train/sparse_return")] == [1, 2, 3, 4]
    assert [s for s, _ in rows(tmp_path, "ppo/loss_objective")] == [1, 2, 3, 4]
    shaping = [v for _, v in rows(tmp_path, "train/shaping_coefficient")]
    assert shaping == pytest.approx([1.0, 0.5, 0.0, 0.0])  # annealed over 320 frames, 160 per iteration
    assert (tmp_path / "returns.png").stat().st_size > 0
    assert (tmp_path / "checkpoint.pt").exists()
    if method != "none":
        saved = json.loads((tmp_path / "final_embeddings.json").read_text())
        assert 0 <= saved["cluster_ratio"] == pytest.approx(summary["cluster_ratio"])
        space = {"p2r": "poincare", "amf": "euclidean", "carl": "cosine", "liam": "euclidean"}[method]
        assert saved["space"] == summary["cluster_space"] == space
        emb = torch.load(tmp_path / "final_embeddings.pt", weights_only=True)
        dim = {"p2r": 8, "amf": 8, "carl": 20, "liam": 4}[method]
        assert emb["embedding"].shape == (2, 4, dim)  # 2 policies x (2 episodes x 2 slots) x d
        if method == "p2r":
            assert (emb["embedding"].norm(dim=-1) < 1).all()
        if method == "liam":  # online: trained every iteration on that iteration's sequences
            assert [s for s, _ in rows(tmp_path, "repr/loss_observation")] == [1, 2, 3, 4]
        else:
            assert [s for s, _ in rows(tmp_path, "repr/loss")] == [1, 3]  # due at 160 frames, then every 320
            assert rows(tmp_path, "repr/embedding_top_sv_share")
        assert rows(tmp_path, "repr/input_rms")
    else:
        assert "cluster_ratio" not in summary and not (tmp_path / "final_embeddings.pt").exists()


def test_collapsed_test_embeddings_give_an_undefined_ratio_not_a_crash(tmp_path, monkeypatch):
    """A representation that puts every test episode at one point (seen with P2R-CON) has no cluster ratio: the run
    finishes and records why, instead of losing the run at its last step."""
    exp = toy_experiment(toy_config("frames=320"), tmp_path)
    evaluate = exp.method.evaluate
    monkeypatch.setattr(exp.method, "evaluate", lambda batch: {**(out := evaluate(batch)),
                                                               "embedding": torch.zeros_like(out["embedding"])})
    summary = exp.run()
    assert summary["cluster_ratio"] is None
    assert "inter distance 0" in summary["cluster_ratio_undefined"]
    saved = json.loads((tmp_path / "final_embeddings.json").read_text())
    assert saved["cluster_ratio"] is None and "inter distance 0" in saved["cluster_ratio_undefined"]


def test_representation_updates_change_the_table_and_no_rl_gradient_reaches_the_encoder(tmp_path):
    exp = toy_experiment(toy_config("frames=320"), tmp_path)
    table = exp.population.conditioning.embedding_table
    assert table.abs().sum() == 0
    encoder_before = [p.detach().clone() for p in exp.method.parameters()]
    exp.run()
    assert table.abs().sum() > 0  # the representation update reached the policies' input
    assert any(not torch.equal(a, b) for a, b in zip(encoder_before, exp.method.parameters()))
    # the RL loss on a collected batch leaves every encoder parameter without a gradient ...
    collector = exp._make_collector(exp.frames_per_batch)
    batch = next(collector).reshape(8, 20)
    collector.shutdown()
    exp._prepare(batch, 0)
    exp.loss.compute_advantage(batch)
    exp.method.zero_grad(set_to_none=True)
    loss, _ = exp.loss.rl_loss(batch.reshape(-1))
    loss.backward()
    assert all(p.grad is None for p in exp.method.parameters())
    assert all(p.grad is not None for p in exp.loss.rl_parameters())
    # ... and a representation update leaves the actor and critic as they are
    rl_before = [p.detach().clone() for p in exp.loss.rl_parameters()]
    exp.method.schedule.next_update = 0
    stats, new_table = exp.method.update(batch, exp.iteration + 1, 10**9)
    assert "repr/loss" in stats and new_table.shape == table.shape
    assert all(torch.equal(a, b) for a, b in zip(rl_before, exp.loss.rl_parameters()))


def test_schedule_counts_frames_starts_short_and_grows():
    schedule = FrameSchedule(start=100, growth=2.0, maximum=800)
    due = [f for f in range(100, 6001, 100) if schedule.due(f)]
    assert due == [100, 300, 700, 1500, 2300, 3100, 3900, 4700, 5500]
    with pytest.raises(ConfigError, match="interval_start_frames=0"):
        FrameSchedule(start=0, growth=2.0, maximum=800)


def test_resume_continues_from_the_checkpoint_without_duplicate_rows(tmp_path):
    first = toy_experiment(toy_config("frames=480"), tmp_path).run()
    assert first["iterations"] == 3
    second = toy_experiment(toy_config("frames=800"), tmp_path)
    assert second.iteration == 3
    second.run()
    assert [s for s, _ in rows(tmp_path, "train/sparse_return")] == [1, 2, 3, 4, 5]


@pytest.mark.parametrize("method", METHODS)
def test_resume_is_exact_episodes_crossing_iterations(tmp_path, method):
    """Stopped after iteration 2 and resumed, a run logs exactly the rows of an uninterrupted one: RNG states,
    the representation buffer and schedule, the episode returns in progress and the games in progress
    (episodes of 15 steps cross the 20-step batches) are all in the checkpoint."""
    make = functools.partial(make_toy, horizon=15)
    whole = toy_experiment(toy_config("frames=960", method=method), tmp_path / "whole", make)
    whole.run()
    part = toy_experiment(toy_config("frames=320", method=method), tmp_path / "cut", make)
    part.run()
    resumed = toy_experiment(toy_config("frames=960", method=method), tmp_path / "cut", make)
    assert resumed.iteration == 2
    resumed.run()
    names = sorted(str(p.relative_to(tmp_path / "whole" / "logs" / "scalars"))[:-4]
                   for p in (tmp_path / "whole" / "logs" / "scalars").rglob("*.csv"))
    assert "train/sparse_return" in names
    for name in names:
        if name.startswith("time/"):
            continue
        assert rows(tmp_path / "cut", name) == rows(tmp_path / "whole", name), name


@pytest.mark.parametrize("method", [m for m in METHODS if m != "none"])
def test_the_overlapped_representation_update_gives_the_sequential_results(tmp_path, method):
    """overlap_representation runs the method's update in a second thread beside PPO's epochs (LIAM's in a second
    process, chunk by chunk while the batch is collected); every logged value (and the final weights) must be those
    of the sequential loop."""
    runs = {}
    for overlap in ("false", "true"):
        exp = toy_experiment(toy_config("frames=640", f"overlap_representation={overlap}", method=method),
                             tmp_path / overlap)
        exp.run()
        runs[overlap] = exp
    names = sorted(str(p.relative_to(tmp_path / "false" / "logs" / "scalars"))[:-4]
                   for p in (tmp_path / "false" / "logs" / "scalars").rglob("*.csv"))
    assert any(n.startswith("repr/") for n in names)
    for name in names:
        if not name.startswith("time/"):
            assert rows(tmp_path / "true", name) == rows(tmp_path / "false", name), name
    for (k, a), b in zip(runs["false"].population.state_dict().items(), runs["true"].population.state_dict().values()):
        assert torch.equal(a, b), k
    for (k, a), b in zip(runs["false"].method.state_dict().items(), runs["true"].method.state_dict().values()):
        if isinstance(a, torch.Tensor):
            assert torch.equal(a, b), k


@pytest.mark.skipif(not Path("/proc/self/task").is_dir() or (os.cpu_count() or 1) < 2,
                    reason="counts this process's threads in /proc (Linux), on a machine with 2+ cores")
def test_the_representation_thread_keeps_the_configured_intra_op_threads():
    """cfg.threads reaches the update's thread: a thread started after torch.set_num_threads(1) would run MKL's sgemm
    with one OpenMP thread per core (an extra OpenMP thread, spinning beside PPO's epochs on the main thread)."""
    threads = lambda: len(os.listdir("/proc/self/task"))  # noqa: E731
    a, b = torch.randn(256, 128), torch.randn(128, 512)
    torch.set_num_threads(1)
    executor = representation_thread(1)
    try:
        before = threads()
        assert torch.equal(executor.submit(torch.mm, a, b).result(), a @ b)
        assert threads() == before + 1  # the executor's own thread, nothing else
    finally:
        executor.shutdown(wait=True)


def test_resume_refuses_a_different_population(tmp_path):
    toy_experiment(toy_config("frames=160"), tmp_path).run()
    with pytest.raises(IncompatibleCheckpointError, match="population"):
        toy_experiment(toy_config("frames=160", "population=4"), tmp_path)


def test_nan_observation_stops_the_run_naming_the_iteration(tmp_path):
    exp = toy_experiment(toy_config(method="none"), tmp_path, functools.partial(make_toy, nan_at_step=25))
    with pytest.raises(NonFiniteError, match="iteration 2: the (next )?observation"):
        exp.run()
    assert [s for s, _ in rows(tmp_path, "train/sparse_return")] == [1]


def test_nan_loss_stops_the_run_naming_the_iteration(tmp_path):
    exp = toy_experiment(toy_config(method="none"), tmp_path)
    with torch.no_grad():
        exp.population.critic.module.net.weights[-1].fill_(float("nan"))
    with pytest.raises(NonFiniteError, match="iteration 1: the PPO loss"):
        exp.run()


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["layout=kitchen"], "layout='kitchen' is not allowed; choose one of cramped_room"),
        (["p2r.mode=both"], "p2r.mode='both' is not allowed; choose one of con, dis, ens"),
        (["p2r.activation=gelu"], "p2r.activation='gelu' is not allowed; choose one of relu, leaky_relu, elu, tanh"),
        (["p2r.activation=leaky_relu", "p2r.negative_slope=1.5"], "p2r.negative_slope=1.5 must be a number in (0, 1)"),
        (["logger=tensorboard"], "logger='tensorboard' is not allowed; choose one of csv, wandb"),
        (["population=1"], "population=1 must be an integer >= 2"),
        (["num_envs=6", "population=4"], "num_envs=6 must be a multiple of population x collector.workers"),
        (["frames=1000"], "frames=1000 must be a multiple of num_envs x steps_per_batch = 160"),
        (["p2r.segment_len=7"], "steps_per_batch=20 must be a multiple of the segment length 7"),
        (["ppo.minibatches=3"], "ppo.minibatches=3 must divide"),
        (["device=gpu0"], "device='gpu0' is not a torch device"),
        (["device=meta"], "device='meta' holds no data"),
        (["+encoder=none"], "the option is now method="),
        (["method=vae"], "Could not find .method/vae."),
        (["method=carl", "carl.segment_len=1"], "carl.segment_len=1 must be >= 2"),
        (["population=4", "init_seeds=[0,1,2]"], "init_seeds=.0, 1, 2. must be null or a non-empty list of integers whose length divides population=4"),
        (["init_seeds=[0.5]"], "init_seeds=.0.5. must be null"),
    ],
)
def test_bad_config_fails_at_start_naming_the_option_and_makes_no_directory(tmp_path, overrides, message):
    run_dir = tmp_path / "run"
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        build_experiment(toy_config(*overrides), run_dir)
    assert not run_dir.exists()


@pytest.mark.parametrize("overrides, activation, slope", [
    ([], torch.nn.LeakyReLU, 0.1),  # the recipe's default
    (["p2r.activation=relu"], torch.nn.ReLU, None),
    (["p2r.activation=leaky_relu", "p2r.negative_slope=0.3"], torch.nn.LeakyReLU, 0.3),
    (["p2r.activation=elu"], torch.nn.ELU, None),
    (["~p2r.activation"], torch.nn.ReLU, None),  # a run saved before the option existed was trained with ReLU
])
def test_p2r_activation_option_builds_the_encoder_with_that_nonlinearity(tmp_path, overrides, activation, slope):
    exp = toy_experiment(toy_config(*overrides), tmp_path)
    phi = exp.method.encoder.module.mlp.activation
    assert type(phi) is activation
    if slope is not None:
        assert phi.negative_slope == slope


def test_snapshots_keep_the_policies_at_fractions_of_the_run_and_load_back(tmp_path):
    exp = toy_experiment(toy_config("snapshots=[0.5,1.0]"), tmp_path)
    exp.run()
    snapshots = sorted((tmp_path / "snapshots").glob("*.pt"))
    assert [p.name for p in snapshots] == ["iteration_000002.pt", "iteration_000004.pt"]
    later = toy_experiment(toy_config("snapshots=[0.5,1.0]"), tmp_path)
    assert later.load_snapshot(snapshots[0]) == 2
    weights = lambda e: [p.detach().clone() for p in e.population.parameters()]  # noqa: E731
    assert not all(torch.equal(a, b) for a, b in zip(weights(later), weights(exp)))  # iteration 2 is not 4
    assert later.load_snapshot(snapshots[1]) == 4
    assert all(torch.equal(a, b) for a, b in zip(weights(later), weights(exp)))


@pytest.mark.parametrize("method", METHODS)
def test_first_ppo_epoch_recomputes_the_collected_log_probs_and_resets_at_episode_ends(tmp_path, method):
    """PPO reads the embedding recorded at collection, so its first epoch's ratio is exactly 1 for every method;
    an online method's state resets where an episode ends inside the batch (episodes of 15 steps, batches of 20)."""
    exp = toy_experiment(toy_config(method=method), tmp_path, functools.partial(make_toy, horizon=15))
    collector = exp._make_collector(exp.frames_per_batch)
    batch = next(collector).reshape(8, 20)
    collector.shutdown()
    with torch.no_grad():
        recomputed = exp.population.actor.get_dist(batch.clone()).log_prob(batch["agents", "action"])
    assert torch.equal(recomputed, batch["agents", "action_log_prob"])
    if method == "liam":
        start = batch["is_init"][:, 15, 0]
        assert start.all()  # every env starts its second episode at step 15
        fresh = exp.make_env(8, seed=0).reset()  # a fresh rollout's first step, same observation
        fresh.update(batch[:, 15].select(("agents", "observation")))
        fresh.set("is_init", torch.ones(8, 1, dtype=torch.bool))
        with torch.no_grad():
            exp.method.online(fresh)
        torch.testing.assert_close(fresh["agents", "partner_embedding"], batch["agents", "partner_embedding"][:, 15],
                                   rtol=0, atol=1e-6)
        assert not torch.allclose(batch["agents", "partner_embedding"][:, 15], batch["agents", "partner_embedding"][:, 14])


def test_a_row_cut_between_two_log_files_by_a_kill_is_logged_again_whole(tmp_path):
    """A kill while the rows of a checkpoint are being logged leaves a row in some CSV files only: the resumed
    run cuts it from every file and logs it again, so each file holds each iteration once."""
    make = functools.partial(make_toy, horizon=15)
    toy_experiment(toy_config("frames=640"), tmp_path / "whole", make).run()
    toy_experiment(toy_config("frames=480"), tmp_path / "cut", make).run()
    scalars = tmp_path / "cut" / "logs" / "scalars"
    cut = scalars / "ppo" / "loss_objective.csv"
    cut.write_text("\n".join(cut.read_text().splitlines()[:2]) + "\n")  # iteration 3's row never reached this file
    resumed = toy_experiment(toy_config("frames=640"), tmp_path / "cut", make)
    resumed.run()
    whole = tmp_path / "whole" / "logs" / "scalars"
    for path in whole.rglob("*.csv"):
        name = path.relative_to(whole)
        if not str(name).startswith("time"):
            assert (scalars / name).read_text() == path.read_text(), name
