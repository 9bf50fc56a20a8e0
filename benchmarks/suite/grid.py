"""The suite's grid: envs × method variants at a scale, each cell one recipe run of a composed config.

A cell is identified by the SHA-256 of its whole composed config (every default of ``recipes/config`` included)
and ``CELL_FORMAT``, so a changed option, a changed default or a changed cell protocol is a new cell, never a
stale "done". The id shows the env and variant for people: ``<env>-<variant>-<hash[:12]>``.

Appendix B.3 trains 10 agents from 5 seeds, 2 agents per seed; here one run of population 10 per cell with
``init_seeds=[0,1,2,3,4]``: policies ``{2g, 2g + 1}`` start from seed ``g`` alone, and the spread over seeds is the
spread over those 5 groups, read from the per-policy logs.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

CELL_FORMAT = 1  # bump when what a cell's worker produces changes (e.g. the initial-embedding protocol)

OVERCOOKED_LAYOUTS = ("cramped_room", "asymmetric_advantages", "coordination_ring", "forced_coordination",
                      "counter_circuit")
ENVS = {**{layout: ("overcooked", ("env=overcooked", f"layout={layout}")) for layout in OVERCOOKED_LAYOUTS},
        "pommerman": ("pommerman", ("env=pommerman", "opponent=population"))}  # learned against learned
ENV_LABELS = {"cramped_room": "Cramped Rm.", "asymmetric_advantages": "Asymm. Adv.", "coordination_ring": "Coord. Ring",
              "forced_coordination": "Forced Coord.", "counter_circuit": "Counter Circ.", "pommerman": "Pommerman"}

# variant -> (method, overrides); "p2r" is the full method (ENS), the other two its ablations (appendix B.1)
VARIANTS = {
    "p2r": ("p2r", ("method=p2r", "p2r.mode=ens")),
    "liam": ("liam", ("method=liam",)),
    "amf": ("amf", ("method=amf",)),
    "carl": ("carl", ("method=carl",)),
    "none": ("none", ("method=none",)),
    "p2r-con": ("p2r", ("method=p2r", "p2r.mode=con")),
    "p2r-dis": ("p2r", ("method=p2r", "p2r.mode=dis")),
}
VARIANT_LABELS = {"p2r": "P2R", "liam": "LIAM", "amf": "AMF", "carl": "CARL", "none": "PPO",
                  "p2r-con": "P2R-CON", "p2r-dis": "P2R-DIS"}
METHODS = ("p2r", "liam", "amf", "carl", "none")  # Figs. 4-6: the methods the paper compares
ABLATIONS = ("p2r", "p2r-dis", "p2r-con", "none")  # Figs. 8-9: ENS, DIS, CON and plain PPO
P2R_MODES = {"p2r-con": "CON", "p2r-dis": "DIS", "p2r": "ENS"}  # Table 1's columns
TABLE_METHODS = ("p2r", "amf", "carl")  # the table route: a representation update every so many frames

# Every scale but smoke runs the same iteration shape (the paper's iteration is one PPO update).
# Overcooked: the recipe's own batch shape and PPO options (recipes/config/mappo_p2r.yaml, tuned for the time to a
# sparse return of 200), with 120 envs instead of 128 so that they split into the 10 policies' blocks: 120 envs x
# steps_per_batch (50 today) = 6,000 frames per iteration.
# Pommerman: the recipe's Pommerman defaults (recipes/config/env/pommerman.yaml: 400 envs x 50 steps = 20,000 frames per
# iteration, egocentric view, own-observation critic, bfloat16 products, its PPO options), the configuration whose
# speed benchmarks/training_speed.py reports.
FAMILY_OVERRIDES = {
    "overcooked": ("num_envs=120",),
    "pommerman": (),
}
# population 10 from 5 seeds, 2 agents per seed (appendix B.3: policies {2g, 2g+1} drawn from seed g); 5 test episodes
# per policy in each slot: 10 test episodes per agent (the paper's "10 test episodes of 5 random agents": Table 1 and
# Figs. 7 and 10)
COMMON_OVERRIDES = ("population=10", "init_seeds=[0,1,2,3,4]", "eval.episodes_per_policy=5")


@dataclass(frozen=True)
class Scale:
    name: str
    envs: tuple[str, ...]
    variants: tuple[str, ...]
    iterations: dict  # family -> training iterations per cell
    overrides: dict = field(default_factory=lambda: {f: COMMON_OVERRIDES + o for f, o in FAMILY_OVERRIDES.items()})
    method_overrides: dict = field(default_factory=dict)  # method -> overrides
    games_per_pairing: int = 2  # 10 x 10 pairings x 2 = 200 games per matrix cell
    warmup_games_per_pairing: int = 2  # one with each slot arrangement
    simple_agent_games_per_agent: int = 20  # 10 agents x 20 = 200 games
    simple_agent_warmup_games: int = 2
    note: str = ""



def merged(*groups) -> tuple[str, ...]:
    """Override lists joined, a later value of a key replacing an earlier one (hydra refuses a key given twice)."""
    out: dict[str, str] = {}
    for group in groups:
        for item in group:
            key = item.split("=", 1)[0]
            out.pop(key, None)
            out[key] = item
    return tuple(out.values())


SMOKE_METHOD = {m: tuple(f"{m}.{o}" for o in ("trajectories=4", "steps=1", "buffer_capacity=8",
                                              "interval_start_frames=400", "interval_max_frames=400"))
                for m in TABLE_METHODS}  # a representation update in each of the 2 iterations
SMOKE_SHAPE = ("population=4", "init_seeds=[0,1]", "num_envs=8", "ppo.epochs=1", "ppo.minibatches=2", "eval.episodes_per_policy=2",
               "snapshots=[0.5,1.0]", "model.actor_cells=[32]", "model.critic_cells=[32]")

SCALES = {
    "smoke": Scale(
        "smoke", ("cramped_room", "pommerman"), ("p2r", "none"), {"overcooked": 2, "pommerman": 2},
        overrides={"overcooked": SMOKE_SHAPE + ("steps_per_batch=400",),  # an episode ends in every iteration
                   "pommerman": merged(SMOKE_SHAPE, ("steps_per_batch=50",))},
        method_overrides=SMOKE_METHOD, games_per_pairing=2, warmup_games_per_pairing=2,
        simple_agent_games_per_agent=4, simple_agent_warmup_games=2,
        note="proves the machinery, small enough for the tests: P2R and plain PPO on cramped_room and Pommerman "
             "(4 cells; every product is drawn, Table 1 with its ENS column only), population 4 (2 seed groups), 2 "
             "iterations per cell of 8 envs x 400 steps (Overcooked) or 8 x 50 (Pommerman), 2 scored games per "
             "pairing (32 per matrix cell); no number here means anything"),
    # quick and full: 300 Overcooked iterations (1.8M frames) and 150 Pommerman iterations (3M frames, the recipe's
    # Pommerman default) per cell. Measured in the first quick run (2026-12-15): at 30 Pommerman iterations (600k
    # frames) every method's agents won 0.10-0.17 of 200 games against SimpleAgent and ~84% of the learned-against-
    # learned games were draws: too short for learning to show. Cramped Room learns within 1.8M frames (plain PPO
    # 0 -> 133); Forced Coordination barely (0 -> 6; a 6M-frame PPO run: see REPORT.md's notes).
    # (python benchmarks/suite.py --scale quick --dry-run prints the estimated cost)
    "quick": Scale("quick", ("cramped_room", "forced_coordination", "pommerman"), tuple(VARIANTS),
                   {"overcooked": 300, "pommerman": 150},
                   note="every method and ablation on three envs, a short training (300 Overcooked iterations = "
                        "1.8M frames, 150 Pommerman iterations = 3M frames per cell; the paper: 650 and 1000)"),
    "full": Scale("full", tuple(ENVS), tuple(VARIANTS), {"overcooked": 300, "pommerman": 150},
                  note="the whole grid at quick's frames per cell"),
    "paper": Scale("paper", tuple(ENVS), tuple(VARIANTS), {"overcooked": 650, "pommerman": 1000},
                   note="the paper's iterations: 650 (Overcooked), 1000 (Pommerman)"),
}

# Seconds per training iteration at the shapes above (population 10): measured one cell at a time on this 2-core
# machine when it was otherwise idle (2026-12-15; Overcooked at 120 x 50: none 0.42, P2R 0.64, AMF 0.58, CARL 0.90,
# LIAM 1.37; Pommerman at 400 x 50 with the representation update beside PPO, benchmarks/pipeline_profile.py
# env=pommerman population=10: none 1.55, P2R 1.85, AMF 2.16, CARL 2.85, LIAM 3.40), doubled for two jobs sharing
# the machine. Under heavy outside load (load average 5-8) the same cells took 2-5x the idle figures. P2R-CON/DIS
# as P2R. Used for the printed cost estimate and to start the longest cells first.
MEASURED_FRAMES_PER_ITERATION = {"overcooked": 6_000, "pommerman": 20_000}
SECONDS_PER_ITERATION = {
    "overcooked": {"none": 0.84, "p2r": 1.28, "amf": 1.16, "carl": 1.8, "liam": 2.74},
    "pommerman": {"none": 3.1, "p2r": 3.7, "amf": 4.3, "carl": 5.7, "liam": 6.8},
}
CELL_OVERHEAD_S = {"overcooked": 10.0, "pommerman": 30.0}  # setup, test episodes, the untrained map (P2R)
# a Pommerman match game (both sides' forwards, warm-up games alike): 0.011 s measured between agents trained for 3
# iterations (short games); trained agents play longer games, up to 800 steps
SECONDS_PER_MATCH_GAME = 0.05


@dataclass(frozen=True)
class Cell:
    scale: str
    env: str
    variant: str
    config: dict  # the composed config, resolved
    hash: str

    @property
    def id(self) -> str:
        return f"{self.env}-{self.variant}-{self.hash[:12]}"

    @property
    def family(self) -> str:
        return ENVS[self.env][0]

    @property
    def method(self) -> str:
        return VARIANTS[self.variant][0]

    @property
    def iterations(self) -> int:
        return self.config["frames"] // (self.config["num_envs"] * self.config["steps_per_batch"])


def config_hash(config: dict) -> str:
    """SHA-256 of a composed config (canonical JSON, keys sorted) and the cell format."""
    text = json.dumps({"cell_format": CELL_FORMAT, "config": config}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cell_overrides(scale: Scale, env: str, variant: str) -> list[str]:
    """The overrides of a cell but ``frames`` (the scale's iterations times the composed batch shape)."""
    family, env_overrides = ENVS[env]
    method, variant_overrides = VARIANTS[variant]
    return [*env_overrides, *variant_overrides, *scale.overrides[family], *scale.method_overrides.get(method, ())]


def make_cell(scale: Scale, env: str, variant: str) -> Cell:
    from omegaconf import OmegaConf

    from torchrl_p2r.config import compose

    if env not in ENVS:
        raise ValueError(f"unknown env {env!r}; known: {', '.join(ENVS)}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    overrides = cell_overrides(scale, env, variant)
    shape = compose(overrides)  # the batch shape, the recipe's where the scale leaves it
    frames = scale.iterations[ENVS[env][0]] * shape.num_envs * shape.steps_per_batch
    config = OmegaConf.to_container(compose([*overrides, f"frames={frames}"]), resolve=True)
    return Cell(scale.name, env, variant, config, config_hash(config))


def registered_methods() -> set[str]:
    from torchrl_p2r.methods import METHODS as REGISTRY

    return set(REGISTRY)
