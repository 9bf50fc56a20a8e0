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
SHARED_DIM = _SHARED * _N
FEATURIZED_DIM = len(PLANES) * _N + len(SCALARS)
STATE_DIM = (_SHARED + 2) * _N + 4 * C.NUM_AGENTS + 1


def bomb_maps(state) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The observation's bomb_life, bomb_blast_strength, bomb_moving_direction maps, [E,64] each."""
    maps = _bomb_maps(state)
    return maps[..., 0], maps[..., 1], maps[..., 2]


def _bomb_maps(state) -> torch.Tensor:
    """[E,64,3]: bomb life, blast strength and moving direction per cell."""
    E = state.batch_size[0]
    index = torch.where(state["bomb_life"] > 0, state["bomb_pos"], C.NUM_CELLS)
    values = torch.stack([state["bomb_life"], state["bomb_blast"], state["bomb_dir"]], -1)
    grid = torch.zeros(E, _N + 1, 3, dtype=values.dtype, device=values.device)
    return grid.scatter_(1, index[..., None].expand_as(values), values)[:, :_N]


def shared_features(state, out: torch.Tensor | None = None) -> torch.Tensor:
    """[E, 12*64] float32, plane-major: the 8 board one-hot planes, then the four maps, scaled.
    Written plane by plane into ``out`` (any [E, 768] float32 view) to keep the number of passes small."""
    E, dev = state.batch_size[0], state.device
    out = torch.empty(E, _SHARED * _N, dtype=torch.float32, device=dev) if out is None else out
    grid = out.view(E, _SHARED, _N)
    board = state["board"].to(torch.int8)  # narrow copy: eight comparisons read it
    for k, value in enumerate(BOARD_PLANE_VALUES):
        torch.eq(board, value, out=grid[:, k])
    k = len(BOARD_PLANES)
    bombs = grid[:, k:k + 3]
    bombs.zero_()
    valid = state["bomb_life"] > 0
    env_i, slot_j = valid.nonzero(as_tuple=True)
    cell = state["bomb_pos"][env_i, slot_j]
    for i, (key, name) in enumerate((("bomb_life", "bomb_life"), ("bomb_blast", "bomb_blast_strength"),
                                     ("bomb_dir", "bomb_moving_direction"))):
        bombs[env_i, i, cell] = state[key][env_i, slot_j] / _SCALE[name]
    torch.div(state["flame_max"], _SCALE["flame_life"], out=grid[:, k + 3])
    return out


def featurized(state, max_steps: int = C.MAX_STEPS, shared: torch.Tensor | None = None) -> torch.Tensor:
    """[E, 2, FEATURIZED_DIM] float32: the 14 planes flattened, then ammo, blast strength, can_kick, step."""
    E = state.batch_size[0]
    shared = shared_features(state) if shared is None else shared
    out = torch.empty(E, C.NUM_AGENTS, FEATURIZED_DIM, dtype=torch.float32, device=state.device)
    out[:, :, :_SHARED * _N] = shared[:, None]
    positions = out[:, :, _SHARED * _N:(_SHARED + 2) * _N]
    positions.zero_()
    pos, alive = state["agent_pos"], state["alive"]
    positions.scatter_(2, pos[..., None], 1.0)  # own cell
    positions.scatter_(2, pos.flip(1)[..., None] + _N, alive.flip(1)[..., None].float())  # enemy, while alive
    tail = out[:, :, (_SHARED + 2) * _N:]
    tail[..., 0] = state["ammo"] / _SCALE["ammo"]
    tail[..., 1] = state["blast"] / _SCALE["blast_strength"]
    tail[..., 2] = state["can_kick"]
    tail[..., 3] = (state["step_count"] / max_steps)[:, None]
    return out


def planes(state, max_steps: int = C.MAX_STEPS, shared: torch.Tensor | None = None):
    """The grid view: (planes [E, 2, 14, 8, 8], scalars [E, 2, 4]), the same numbers as ``featurized``."""
    flat = featurized(state, max_steps, shared)
    E = flat.shape[0]
    grid = flat[..., :len(PLANES) * _N].reshape(E, C.NUM_AGENTS, len(PLANES), C.BOARD_SIZE, C.BOARD_SIZE)
    return grid, flat[..., len(PLANES) * _N:]


def global_state(state, max_steps: int = C.MAX_STEPS, shared: torch.Tensor | None = None) -> torch.Tensor:
    """[E, STATE_DIM] float32 for a centralised critic."""
    E = state.batch_size[0]
    out = torch.empty(E, STATE_DIM, dtype=torch.float32, device=state.device)
    if shared is None:
        shared_features(state, out[:, :_SHARED * _N])
    else:
        out[:, :_SHARED * _N] = shared
    positions = out[:, _SHARED * _N:(_SHARED + 2) * _N].view(E, 2, _N)
    positions.zero_()
    positions.scatter_(2, state["agent_pos"][..., None], 1.0)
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
