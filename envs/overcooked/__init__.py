"""Two-player Overcooked (Carroll et al. 2019, the 2019 pot rule) as a batched TorchRL environment."""
from .env import OvercookedEnv
from .layouts import PAPER_LAYOUTS, Layout, get_layout, parse_layout
from .pettingzoo_env import OvercookedParallelEnv
from .shaping import ConstantShaping, LinearShapingSchedule

__all__ = ["OvercookedEnv", "OvercookedParallelEnv", "Layout", "PAPER_LAYOUTS", "get_layout", "parse_layout", "LinearShapingSchedule",
           "ConstantShaping"]
