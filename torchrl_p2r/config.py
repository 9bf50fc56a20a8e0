"""The recipe's config: composition from ``recipes/config`` and the checks that fail before any work,
naming the option and its allowed values. Options of one env family or one method are checked by its
registry entry (``torchrl_p2r.tasks``, ``torchrl_p2r.methods``) when it is built."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
LOGGERS = ("csv", "wandb")


class ConfigError(ValueError):
    """A config option with a value outside what is allowed; the message names both."""


def choice(cfg, key: str, allowed, default=None):
    value = OmegaConf.select(cfg, key, default=default)
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; choose one of {', '.join(map(str, allowed))}")
    return value


def positive_int(cfg, key: str, minimum: int = 1) -> int:
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ConfigError(f"{key}={value!r} must be an integer >= {minimum}")
    return value


def compose(overrides: list[str] = (), config_name: str = "mappo_p2r") -> DictConfig:
    """The recipe's config with command-line style overrides, outside a hydra app (tests, benchmarks, the suite)."""
    from hydra import compose as hydra_compose, initialize_config_dir
    from hydra.errors import HydraException

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        try:
            cfg = hydra_compose(config_name=config_name, overrides=list(overrides))
        except HydraException as err:  # e.g. an unknown method=: hydra's message lists the available options
            raise ConfigError(str(err)) from None
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))  # plain: no hydra node attached
    cfg.pop("hydra", None)
    return cfg


def for_method(overrides: list[str], method: str, methods) -> list[str]:
    """``overrides`` without the options of other methods' sections (``p2r.window=5`` is dropped for
    ``method=liam``), so one option list can drive a comparison of every method."""
    others = {m for m in methods if m != method}
    return [o for o in overrides if o.split("=", 1)[0].lstrip("+~").split(".", 1)[0] not in others]


def validate_config(cfg: DictConfig) -> None:
    """Fail before any work on a config the loop cannot run, naming the option and its allowed values."""
    if OmegaConf.select(cfg, "encoder") is not None:
        raise ConfigError(f"encoder={cfg.encoder!r}: the option is now method= (method=p2r|liam|amf|carl|none), "
                          f"e.g. method={cfg.encoder}")
    choice(cfg, "logger", LOGGERS)
    if cfg.logger == "wandb" and importlib.util.find_spec("wandb") is None:
        raise ConfigError("logger=wandb needs the wandb package: pip install 'torchrl-p2r[wandb]' (or logger=csv)")
    population = positive_int(cfg, "population", 2)
    workers = max(1, positive_int(cfg, "collector.workers", 0))
    num_envs = positive_int(cfg, "num_envs")
    steps = positive_int(cfg, "steps_per_batch")
    frames = positive_int(cfg, "frames")
    for key in ("ppo.epochs", "ppo.minibatches", "checkpoint_every", "eval.episodes_per_policy", "threads"):
        positive_int(cfg, key)
    if num_envs % (population * workers):
        raise ConfigError(
            f"num_envs={num_envs} must be a multiple of population x collector.workers = {population} x {workers}"
            " (every worker's envs are split into one block per policy)"
        )
    seeds = OmegaConf.select(cfg, "init_seeds")
    if seeds is not None:
        if (not OmegaConf.is_list(seeds) or not len(seeds)
                or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds) or population % len(seeds)):
            raise ConfigError(f"init_seeds={seeds!r} must be null or a non-empty list of integers whose length divides "
                              f"population={population} (e.g. init_seeds=[0,1,2,3,4] with population=10)")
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
    try:
        device = torch.device(cfg.device)
    except RuntimeError as err:
        raise ConfigError(f"device={cfg.device!r} is not a torch device (e.g. cpu, cuda, cuda:0): {err}") from None
    if device.type == "meta":
        raise ConfigError("device='meta' holds no data; use cpu or cuda")
    backend = choice(cfg, "collector.backend", ("local", "ray"), default="local")
    if backend == "ray":
        if workers < 2:
            raise ConfigError("collector.backend=ray needs collector.workers >= 2 (each worker a Ray actor)")
        if importlib.util.find_spec("ray") is None:
            raise ConfigError("collector.backend=ray needs the ray package: pip install 'torchrl-p2r[suite]'")
    from torchrl_p2r.population import CRITIC_INPUTS

    choice(cfg, "model.critic_input", CRITIC_INPUTS, default="joint")
