"""Train a population of MAPPO agents conditioned on P2R embeddings of their partner (Algorithm 1).

    python recipes/mappo_p2r.py                          # Overcooked Cramped Room, the defaults in config/
    python recipes/mappo_p2r.py layout=forced_coordination encoder=none population=4
    python recipes/mappo_p2r.py resume=runs/overcooked-cramped_room-p2r-20261213-090000

A run directory holds config.yaml, checkpoint.pt, CSV logs (logs/scalars/...), returns.png,
final_embeddings.{pt,json} (test-episode embeddings per policy and their CRPB) and summary.json.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from torchrl_p2r.config import ConfigError
from torchrl_p2r.experiment import build_experiment


# options a resumed run may change (a longer budget, another logger or worker count); the rest is the run's own
RESUME_OVERRIDABLE = ("frames", "logger", "collector.workers", "checkpoint_every", "threads")


def run_directory(cfg: DictConfig, overrides: list[str]) -> tuple[DictConfig, Path]:
    """A new run's directory (its config saved there), or the resumed run's directory and saved config."""
    if cfg.resume:
        run_dir = Path(cfg.resume)
        saved_path = run_dir / "config.yaml"
        if not saved_path.exists():
            raise ConfigError(f"resume={cfg.resume!r}: no config.yaml there; give the directory of an earlier run")
        saved = OmegaConf.load(saved_path)
        for item in overrides:
            key = item.split("=", 1)[0].lstrip("+~")
            if key == "resume":
                continue
            if key not in RESUME_OVERRIDABLE:
                raise ConfigError(
                    f"{key} cannot change when resuming (the run keeps its own config); "
                    f"options that can: {', '.join(RESUME_OVERRIDABLE)}"
                )
            OmegaConf.update(saved, key, OmegaConf.select(cfg, key))
        OmegaConf.save(saved, saved_path)
        return saved, run_dir
    name = f"{cfg.env}-{cfg.layout}-{cfg.encoder}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(cfg.run_dir) if cfg.run_dir else Path("runs") / name
    if (run_dir / "config.yaml").exists():
        raise ConfigError(f"run_dir={str(run_dir)!r} already holds a run; continue it with resume={run_dir} or pick another run_dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(cfg, run_dir / "config.yaml")
    return cfg, run_dir


@hydra.main(config_path="config", config_name="mappo_p2r", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        cfg, run_dir = run_directory(cfg, list(HydraConfig.get().overrides.task))
        experiment = build_experiment(cfg, run_dir)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        sys.exit(2)
    print(f"run directory: {run_dir}")
    summary = experiment.run()
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
