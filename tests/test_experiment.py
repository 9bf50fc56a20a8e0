"""The loop of Algorithm 1 on a toy env: end to end, logs, checkpoints, resume, NaN stops, config errors."""
import functools
import json
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toy_env import NUM_ACTIONS, ToyCoopEnv  # noqa: E402

from torchrl_p2r.config import ConfigError, validate_config  # noqa: E402
from torchrl_p2r.experiment import (  # noqa: E402
    CHECKPOINT,
    EnvInfo,
    Experiment,
    NonFiniteError,
    RepresentationSchedule,
    p2r_representation,
    read_scalar,
)

CONFIG = Path(__file__).resolve().parents[1] / "recipes" / "config" / "mappo_p2r.yaml"
HORIZON, OBS_DIM = 10, NUM_ACTIONS + 1


def make_toy(num_envs, seed, nan_at_step=None):
    return ToyCoopEnv(num_envs, HORIZON, seed=seed, nan_at_step=nan_at_step)


def toy_config(**overrides):
    cfg = OmegaConf.load(CONFIG)
    for key in ("defaults", "hydra"):
        cfg.pop(key)
    small = {
        "num_envs": 8,
        "steps_per_batch": 20,
        "frames": 8 * 20 * 4,
        "model": {"actor_cells": [16], "critic_cells": [16], "obs_scale": 1.0},
        "ppo": {"epochs": 2, "minibatches": 2},
        "shaping": {"horizon_frames": 320},
        "p2r": {"segment_len": 10, "window": 5, "hidden": [16], "trajectories": 4, "steps": 2, "buffer_capacity": 16},
        "eval": {"episodes_per_policy": 2},
    }
    cfg.merge_with(small)
    cfg.merge_with(OmegaConf.from_dotlist([f"{k}={v}" for k, v in overrides.items()]))
    return cfg


def toy_experiment(cfg, run_dir, make_env=make_toy):
    validate_config(cfg)
    info = EnvInfo(OBS_DIM, NUM_ACTIONS, HORIZON)
    rep = p2r_representation(cfg, OBS_DIM + NUM_ACTIONS) if cfg.encoder == "p2r" else None
    return Experiment(cfg, run_dir, make_env, info, rep)


@pytest.mark.parametrize("encoder", ["p2r", "none"])
def test_runs_end_to_end_and_writes_results(tmp_path, encoder):
    cfg = toy_config(encoder=encoder)
    summary = toy_experiment(cfg, tmp_path).run()
    assert summary["iterations"] == 4 and summary["frames"] == 640
    log = tmp_path / "logs"
    assert [s for s, _ in read_scalar(log, "train/sparse_return")] == [1, 2, 3, 4]
    assert [s for s, _ in read_scalar(log, "ppo/loss_objective")] == [1, 2, 3, 4]
    shaping = [v for _, v in read_scalar(log, "train/shaping_coefficient")]
    assert shaping == pytest.approx([1.0, 0.5, 0.0, 0.0])  # annealed over 320 frames, 160 per iteration
    assert (tmp_path / "returns.png").stat().st_size > 0
    assert (tmp_path / CHECKPOINT).exists()
    if encoder == "p2r":
        saved = json.loads((tmp_path / "final_embeddings.json").read_text())
        assert 0 <= saved["crpb"] == pytest.approx(summary["crpb"])
        emb = torch.load(tmp_path / "final_embeddings.pt", weights_only=True)
        assert emb["embedding"].shape == (2, 4, 8)  # 2 policies x (2 episodes x 2 slots) x d
        assert (emb["embedding"].norm(dim=-1) < 1).all()
        assert read_scalar(log, "repr/loss")  # the representation loss was stepped
    else:
        assert "crpb" not in summary and not (tmp_path / "final_embeddings.pt").exists()


def test_representation_updates_change_the_table_not_the_rl_side(tmp_path):
    cfg = toy_config(frames=8 * 20 * 2, **{"p2r.interval_start": 1})
    exp = toy_experiment(cfg, tmp_path)
    assert exp.population.conditioning.embedding_table.abs().sum() == 0
    exp.run()
    table = exp.population.conditioning.embedding_table
    assert table.abs().sum() > 0 and not table.requires_grad


def test_schedule_starts_short_and_grows():
    schedule = RepresentationSchedule(start=1, growth=2.0, maximum=8)
    due = [it for it in range(1, 60) if schedule.due(it)]
    assert due == [1, 3, 7, 15, 23, 31, 39, 47, 55]


def test_resume_continues_from_the_checkpoint_without_duplicate_rows(tmp_path):
    cfg = toy_config(frames=8 * 20 * 3)
    first = toy_experiment(cfg, tmp_path).run()
    assert first["iterations"] == 3
    # a longer budget resumes from iteration 3; rows past a checkpoint would be dropped and redone
    (tmp_path / "logs" / "scalars" / "train" / "sparse_return.csv").open("a").write("4,123.0\n")
    cfg_more = toy_config(frames=8 * 20 * 5)
    second = toy_experiment(cfg_more, tmp_path)
    assert second.iteration == 3
    second.run()
    rows = read_scalar(tmp_path / "logs", "train/sparse_return")
    assert [s for s, _ in rows] == [1, 2, 3, 4, 5] and 123.0 not in [v for _, v in rows]


def test_resume_refuses_a_different_population(tmp_path):
    toy_experiment(toy_config(frames=160), tmp_path).run()
    with pytest.raises(ValueError, match="population=2"):
        toy_experiment(toy_config(frames=160, population=4), tmp_path)


def test_nan_observation_stops_the_run_naming_the_iteration(tmp_path):
    cfg = toy_config(encoder="none")
    exp = toy_experiment(cfg, tmp_path, functools.partial(make_toy, nan_at_step=25))  # during iteration 2
    with pytest.raises(NonFiniteError, match="iteration 2: the (next )?observation"):
        exp.run()
    assert [s for s, _ in read_scalar(tmp_path / "logs", "train/sparse_return")] == [1]


def test_nan_loss_stops_the_run_naming_the_iteration(tmp_path):
    exp = toy_experiment(toy_config(encoder="none"), tmp_path)
    with torch.no_grad():
        exp.population.critic.module.net.weights[-1].fill_(float("nan"))
    with pytest.raises(NonFiniteError, match="iteration 1: the PPO loss"):
        exp.run()


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"env": "atari"}, "env='atari' is not allowed; choose one of overcooked, pommerman"),
        ({"layout": "kitchen"}, "layout='kitchen' is not allowed; choose one of cramped_room"),
        ({"encoder": "vae"}, "encoder='vae' is not allowed; choose one of p2r, none"),
        ({"p2r.mode": "both"}, "p2r.mode='both' is not allowed; choose one of con, dis, ens"),
        ({"logger": "tensorboard"}, "logger='tensorboard' is not allowed; choose one of csv, wandb"),
        ({"population": 1}, "population=1 must be an integer >= 2"),
        ({"num_envs": 6, "population": 4}, "num_envs=6 must be a multiple of population x collector.workers"),
        ({"frames": 1000}, "frames=1000 must be a multiple of num_envs x steps_per_batch = 160"),
        ({"p2r.segment_len": 7}, "steps_per_batch=20 must be a multiple of p2r.segment_len=7"),
        ({"ppo.minibatches": 3}, "ppo.minibatches=3 must divide"),
        ({"device": "gpu0"}, "device='gpu0' is not a torch device"),
    ],
)
def test_bad_config_fails_at_start_naming_the_option(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        validate_config(toy_config(**overrides))
