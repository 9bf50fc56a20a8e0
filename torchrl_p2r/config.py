"""Validation of the recipe's config: a config the loop cannot run fails before any work, naming the option."""
from __future__ import annotations

import importlib.util
import math

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_p2r.population import CRITIC_INPUTS


class ConfigError(ValueError):
    """A config option with a value outside what is allowed; the message names both."""


ENVS = ("overcooked", "pommerman")
ENCODERS = ("p2r", "none")
MODES = ("con", "dis", "ens")
LOGGERS = ("csv", "wandb")
OPPONENTS = ("population", "simple_agent")
OBSERVATIONS = {"overcooked": ("flat",), "pommerman": ("flat", "egocentric")}  # what the networks read, per env
POMMERMAN_SHAPING = {"timeout_reward": -1.0, "powerup_reward": 0.0}  # option: the env's own value


def _choice(cfg, key: str, allowed, default=None) -> None:
    value = OmegaConf.select(cfg, key, default=default)
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; choose one of {', '.join(map(str, allowed))}")


def _positive_int(cfg, key: str, minimum: int = 1) -> int:
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ConfigError(f"{key}={value!r} must be an integer >= {minimum}")
    return value


def _pommerman_shaping(cfg) -> None:
    for name, default in POMMERMAN_SHAPING.items():
        key = f"pommerman.{name}"
        value = OmegaConf.select(cfg, key, default=default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{key}={value!r} must be a finite number")
        if cfg.env != "pommerman" and value != default:
            raise ConfigError(f"{key}={value!r} shapes Pommerman's reward; it needs env=pommerman, got env={cfg.env!r}")


def validate_config(cfg: DictConfig) -> None:
    """Fail before any work on a config the loop cannot run, naming the option and its allowed values."""
    _choice(cfg, "env", ENVS)
    if cfg.env == "overcooked":
        from envs.overcooked.layouts import PAPER_LAYOUTS

        _choice(cfg, "layout", tuple(PAPER_LAYOUTS))
    _choice(cfg, "encoder", ENCODERS)
    _choice(cfg, "p2r.mode", MODES)
    _choice(cfg, "logger", LOGGERS)
    if cfg.logger == "wandb" and importlib.util.find_spec("wandb") is None:
        raise ConfigError("logger=wandb needs the wandb package: pip install 'torchrl-p2r[wandb]' (or logger=csv)")
    _choice(cfg, "opponent", OPPONENTS)
    if cfg.opponent == "simple_agent" and cfg.env != "pommerman":
        raise ConfigError(f"opponent=simple_agent needs env=pommerman, got env={cfg.env!r}")
    # defaults: what runs saved before these options did
    _choice(cfg, "model.critic_input", CRITIC_INPUTS, default="joint")
    _choice(cfg, "model.observation", OBSERVATIONS[cfg.env], default="flat")
    _pommerman_shaping(cfg)
    population = _positive_int(cfg, "population", 2)
    workers = max(1, _positive_int(cfg, "collector.workers", 0))
    num_envs = _positive_int(cfg, "num_envs")
    steps = _positive_int(cfg, "steps_per_batch")
    frames = _positive_int(cfg, "frames")
    for key in ("ppo.epochs", "ppo.minibatches", "checkpoint_every", "eval.episodes_per_policy", "threads"):
        _positive_int(cfg, key)
    if num_envs % (population * workers):
        raise ConfigError(
            f"num_envs={num_envs} must be a multiple of population x collector.workers = {population} x {workers}"
            " (every worker's envs are split into one block per policy)"
        )
    per_batch = num_envs * steps
    if frames % per_batch:
        raise ConfigError(
            f"frames={frames} must be a multiple of num_envs x steps_per_batch = {per_batch}; "
            f"e.g. frames={max(1, round(frames / per_batch)) * per_batch}"
        )
    if (per_batch // population) % cfg.ppo.minibatches:
        raise ConfigError(
            f"ppo.minibatches={cfg.ppo.minibatches} must divide num_envs x steps_per_batch / population = "
            f"{per_batch // population}"
        )
    if cfg.encoder == "p2r":
        segment = _positive_int(cfg, "p2r.segment_len")
        _positive_int(cfg, "p2r.window")
        _positive_int(cfg, "p2r.trajectories", 2)
        _positive_int(cfg, "p2r.embedding_dim")
        if steps % segment:
            raise ConfigError(f"steps_per_batch={steps} must be a multiple of p2r.segment_len={segment}")
    try:
        torch.device(cfg.device)
    except RuntimeError as err:
        raise ConfigError(f"device={cfg.device!r} is not a torch device (e.g. cpu, cuda, cuda:0): {err}") from None
