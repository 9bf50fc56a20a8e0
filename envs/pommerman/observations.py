"""Per-agent observations and the global critic state, computed from the batched game state (spec §5).

Per-agent planes, own channels first in the sense that plane ``own`` is the observing agent and ``enemy`` the
other one (drawn only while alive, as on the board). Values are scaled to about [0, 1] for learned policies:
bomb life / 10, blast strengths / 10, moving direction / 4, flame life / 3, step / max_steps.

The critic ``state`` holds the 12 shared planes, both agents' position planes and, per agent, ammo, blast
strength, can_kick and alive, then the step; ``decode_state`` recovers the integer game view from it, which is
all a scripted agent (SimpleAgent) needs.
"""
from __future__ import annotations

import torch

from . import constants as C

BOARD_PLANES = ("passage", "rigid", "wood", "bomb", "flames", "extra_bomb", "incr_range", "kick")
BOARD_PLANE_VALUES = (C.PASSAGE, C.RIGID, C.WOOD, C.BOMB, C.FLAMES, C.EXTRA_BOMB, C.INCR_RANGE, C.KICK)
MAP_PLANES = ("bomb_life", "bomb_blast_strength", "bomb_moving_direction", "flame_life")
PLANES = BOARD_PLANES + MAP_PLANES + ("own", "enemy")
SCALARS = ("ammo", "blast_strength", "can_kick", "step")
_SCALE = {"bomb_life": 10.0, "bomb_blast_strength": 10.0, "bomb_moving_direction": 4.0, "flame_life": 3.0,
          "ammo": 10.0, "blast_strength": 10.0}
_SHARED = len(BOARD_PLANES) + len(MAP_PLANES)
_N = C.NUM_CELLS
FEATURIZED_DIM = len(PLANES) * _N + len(SCALARS)
STATE_DIM = (_SHARED + 2) * _N + 4 * C.NUM_AGENTS + 1


def bomb_maps(state) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The observation's bomb_life, bomb_blast_strength, bomb_moving_direction maps, [E,64] each."""
    E = state.batch_size[0]
    valid = state["bomb_life"] > 0
    index = torch.where(valid, state["bomb_pos"], C.NUM_CELLS)
    out = []
    for key in ("bomb_life", "bomb_blast", "bomb_dir"):
        grid = torch.zeros(E, _N + 1, dtype=torch.long, device=index.device)
        out.append(grid.scatter_(1, index, state[key])[:, :_N])
    return tuple(out)


def _shared_planes(state, out: torch.Tensor) -> None:
    """Write the 12 shared planes into out [E, 12, 64]."""
    board = state["board"]
    values = torch.tensor(BOARD_PLANE_VALUES, device=board.device)
    torch.eq(board[:, None, :], values[None, :, None], out=out[:, :len(BOARD_PLANES)])
    life, blast, direction = bomb_maps(state)
    k = len(BOARD_PLANES)
    for i, (grid, name) in enumerate(((life, "bomb_life"), (blast, "bomb_blast_strength"),
                                      (direction, "bomb_moving_direction"), (state["flame_max"], "flame_life"))):
        torch.div(grid, _SCALE[name], out=out[:, k + i])


def _position_planes(state) -> tuple[torch.Tensor, torch.Tensor]:
    """(each agent's own cell [E,2,64], each agent as drawn on the board [E,2,64])."""
    cells = torch.arange(_N, device=state.device)
    own = state["agent_pos"][:, :, None] == cells
    return own, own & state["alive"][:, :, None]


def featurized(state, max_steps: int = C.MAX_STEPS) -> torch.Tensor:
    """[E, 2, FEATURIZED_DIM] float32: the 14 planes flattened, then ammo, blast strength, can_kick, step."""
    E = state.batch_size[0]
    out = torch.empty(E, C.NUM_AGENTS, FEATURIZED_DIM, dtype=torch.float32, device=state.device)
    planes = out[:, 0, :_SHARED * _N].view(E, _SHARED, _N)
    _shared_planes(state, planes)
    out[:, 1, :_SHARED * _N] = out[:, 0, :_SHARED * _N]
    own, drawn = _position_planes(state)
    out[:, :, _SHARED * _N:(_SHARED + 1) * _N] = own
    out[:, :, (_SHARED + 1) * _N:(_SHARED + 2) * _N] = drawn.flip(1)
    tail = out[:, :, (_SHARED + 2) * _N:]
    tail[..., 0] = state["ammo"] / _SCALE["ammo"]
    tail[..., 1] = state["blast"] / _SCALE["blast_strength"]
    tail[..., 2] = state["can_kick"]
    tail[..., 3] = (state["step_count"] / max_steps)[:, None]
    return out


def planes(state, max_steps: int = C.MAX_STEPS) -> tuple[torch.Tensor, torch.Tensor]:
    """The grid view: (planes [E, 2, 14, 8, 8], scalars [E, 2, 4]), the same numbers as ``featurized``."""
    flat = featurized(state, max_steps)
    E = flat.shape[0]
    grid = flat[..., :len(PLANES) * _N].reshape(E, C.NUM_AGENTS, len(PLANES), C.BOARD_SIZE, C.BOARD_SIZE)
    return grid, flat[..., len(PLANES) * _N:]


def global_state(state, max_steps: int = C.MAX_STEPS) -> torch.Tensor:
    """[E, STATE_DIM] float32 for a centralised critic."""
    E = state.batch_size[0]
    out = torch.empty(E, STATE_DIM, dtype=torch.float32, device=state.device)
    _shared_planes(state, out[:, :_SHARED * _N].view(E, _SHARED, _N))
    own, _ = _position_planes(state)
    out[:, _SHARED * _N:(_SHARED + 2) * _N] = own.flatten(1)
    tail = out[:, (_SHARED + 2) * _N:]
    for i, (key, scale) in enumerate((("ammo", 10.0), ("blast", 10.0), ("can_kick", 1.0), ("alive", 1.0))):
        tail[:, i * 2:(i + 1) * 2] = state[key] / scale
    tail[:, -1] = state["step_count"] / max_steps
    return out


def decode_state(state_vec: torch.Tensor) -> dict[str, torch.Tensor]:
    """Invert ``global_state`` into integer tensors: board [B,64] (agents drawn), bomb_blast_strength [B,64],
    position, ammo, blast_strength [B,2] long, can_kick, alive [B,2] bool."""
    B = state_vec.shape[0]
    shared = state_vec[:, :_SHARED * _N].view(B, _SHARED, _N)
    values = torch.tensor(BOARD_PLANE_VALUES, dtype=state_vec.dtype, device=state_vec.device)
    board = (shared[:, :len(BOARD_PLANES)] * values[None, :, None]).sum(1).round().long()
    own = state_vec[:, _SHARED * _N:(_SHARED + 2) * _N].view(B, 2, _N)
    position = own.argmax(-1)
    tail = state_vec[:, (_SHARED + 2) * _N:]
    ammo = (tail[:, 0:2] * 10).round().long()
    blast = (tail[:, 2:4] * 10).round().long()
    can_kick = tail[:, 4:6] > 0.5
    alive = tail[:, 6:8] > 0.5
    for i in range(C.NUM_AGENTS):
        board = torch.where((own[:, i] > 0.5) & alive[:, i:i + 1], C.AGENT0 + i, board)
    bomb_blast = (shared[:, len(BOARD_PLANES) + 1] * 10).round().long()
    return {"board": board, "bomb_blast_strength": bomb_blast, "position": position, "ammo": ammo,
            "blast_strength": blast, "can_kick": can_kick, "alive": alive,
            "step": tail[:, -1]}
