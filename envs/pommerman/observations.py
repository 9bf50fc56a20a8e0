"""Per-agent observations and the critic state as bytes of game values (spec §5), from the batched game state.

Every entry is the reference's own integer: board one-hot planes 0/1, bomb life 0-9, bomb blast strength 1-10,
moving direction 0-4, flame life 0-3, own/enemy position 0/1, ammo 0-10, blast strength 1-10, can_kick and alive
0/1. One byte holds each, so a step writes, a reset copies and a replay buffer stores a quarter of what float32
would take. The one value that does not fit is the step: it appears as ``progress = step_count * 255 // max_steps``
(the exact count is the env's root ``"step_count"``). Learned policies scale the bytes to about [0, 1] with
``obs.float() * FEATURIZED_SCALE`` (``STATE_SCALE`` for the state), the factors being bomb life / 10, blast
strengths / 10, moving direction / 4, flame life / 3, ammo / 10, progress / 255.

Per-agent planes, own channels first: plane ``own`` is the observing agent and ``enemy`` the other one (drawn only
while alive, as on the board). The critic ``state`` holds the 12 shared planes, both agents' position planes and,
per agent, ammo, blast strength, can_kick and alive, then the progress; ``decode_state`` recovers the integer game
view from it, which is all a scripted agent (SimpleAgent) needs.
"""
from __future__ import annotations

import torch

from . import constants as C

BOARD_PLANES = ("passage", "rigid", "wood", "bomb", "flames", "extra_bomb", "incr_range", "kick")
BOARD_PLANE_VALUES = (C.PASSAGE, C.RIGID, C.WOOD, C.BOMB, C.FLAMES, C.EXTRA_BOMB, C.INCR_RANGE, C.KICK)
MAP_PLANES = ("bomb_life", "bomb_blast_strength", "bomb_moving_direction", "flame_life")
PLANES = BOARD_PLANES + MAP_PLANES + ("own", "enemy")
SCALARS = ("ammo", "blast_strength", "can_kick", "progress")
STATE_SCALARS = ("ammo", "blast_strength", "can_kick", "alive")  # per agent, then the progress
PROGRESS_MAX = 255
_FACTOR = {"bomb_life": 10, "bomb_blast_strength": 10, "bomb_moving_direction": 4, "flame_life": 3,
           "ammo": 10, "blast_strength": 10, "progress": PROGRESS_MAX}
_SHARED = len(BOARD_PLANES) + len(MAP_PLANES)
_N = C.NUM_CELLS
SHARED_DIM = _SHARED * _N
FEATURIZED_DIM = len(PLANES) * _N + len(SCALARS)
STATE_DIM = (_SHARED + 2) * _N + len(STATE_SCALARS) * C.NUM_AGENTS + 1
DTYPE = torch.uint8


def _highs(names_and_sizes) -> torch.Tensor:
    return torch.cat([torch.full((size,), _FACTOR.get(name, 1), dtype=DTYPE) for name, size in names_and_sizes])


# the largest value of every entry (the specs' bounds); a learned policy multiplies by the inverse
FEATURIZED_HIGH = _highs([(p, _N) for p in PLANES] + [(s, 1) for s in SCALARS])
STATE_HIGH = _highs([(p, _N) for p in PLANES] + [(s, C.NUM_AGENTS) for s in STATE_SCALARS] + [("progress", 1)])
FEATURIZED_SCALE = 1.0 / FEATURIZED_HIGH.float()
STATE_SCALE = 1.0 / STATE_HIGH.float()


def progress(step_count: torch.Tensor, max_steps: int) -> torch.Tensor:
    """The byte that stands for the step: 0 at the start, 255 at ``max_steps``."""
    return (step_count * PROGRESS_MAX // max_steps).clamp_max(PROGRESS_MAX).to(DTYPE)


def bomb_maps(state) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The observation's bomb_life, bomb_blast_strength, bomb_moving_direction maps, [E,64] each."""
    maps = shared_features(state).view(-1, _SHARED, _N)
    k = len(BOARD_PLANES)
    return maps[:, k].long(), maps[:, k + 1].long(), maps[:, k + 2].long()


def shared_features(state, out: torch.Tensor | None = None) -> torch.Tensor:
    """[E, 12*64] bytes, plane-major: the 8 board one-hot planes, then the bomb life, blast strength, moving
    direction and flame life maps. Written into ``out`` (any [E, 768] uint8 view) if given."""
    E, dev = state.batch_size[0], state.device
    out = torch.empty(E, SHARED_DIM, dtype=DTYPE, device=dev) if out is None else out
    grid = out.view(E, _SHARED, _N)
    board = state["board"]
    for k, value in enumerate(BOARD_PLANE_VALUES):
        torch.eq(board, value, out=grid[:, k].view(torch.bool))
    life = state["bomb_life"]
    cell = torch.where(life > 0, state["bomb_pos"], _N)  # empty slots land on a scratch cell
    values = torch.stack([life, state["bomb_blast"], state["bomb_dir"]], 1).to(DTYPE)  # [E,3,K]
    maps = torch.zeros(E, 3, _N + 1, dtype=DTYPE, device=dev)
    maps.scatter_(2, cell[:, None].expand_as(values), values)
    k = len(BOARD_PLANES)
    grid[:, k:k + 3] = maps[..., :_N]
    grid[:, k + 3] = state["flame_max"]
    return out


def _positions(out: torch.Tensor, pos: torch.Tensor, shown: torch.Tensor) -> None:
    """Zero ``out`` [E,2,64] and put a 1 at ``pos`` [E,2] where ``shown``."""
    out.zero_()
    out.scatter_(2, pos[..., None], shown[..., None].to(DTYPE))


def featurized(state, max_steps: int = C.MAX_STEPS, shared: torch.Tensor | None = None) -> torch.Tensor:
    """[E, 2, FEATURIZED_DIM] bytes: the 14 planes flattened, then ammo, blast strength, can_kick, progress."""
    E = state.batch_size[0]
    out = torch.empty(E, C.NUM_AGENTS, FEATURIZED_DIM, dtype=DTYPE, device=state.device)
    if shared is None:
        shared_features(state, out[:, 0, :SHARED_DIM])
        out[:, 1, :SHARED_DIM] = out[:, 0, :SHARED_DIM]
    else:
        out[:, :, :SHARED_DIM] = shared[:, None]
    pos, alive = state["agent_pos"], state["alive"]
    own = out[:, :, SHARED_DIM:SHARED_DIM + _N]
    enemy = out[:, :, SHARED_DIM + _N:SHARED_DIM + 2 * _N]
    _positions(own, pos, torch.ones_like(alive))
    _positions(enemy, pos.flip(1), alive.flip(1))
    tail = out[:, :, (_SHARED + 2) * _N:]
    tail[..., 0] = state["ammo"]
    tail[..., 1] = state["blast"]
    tail[..., 2] = state["can_kick"]
    tail[..., 3] = progress(state["step_count"], max_steps)[:, None]
    return out


def as_planes(flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The grid view of a ``featurized`` tensor: (planes [E, 2, 14, 8, 8], scalars [E, 2, 4]), the same bytes."""
    E = flat.shape[0]
    grid = flat[..., :len(PLANES) * _N].reshape(E, C.NUM_AGENTS, len(PLANES), C.BOARD_SIZE, C.BOARD_SIZE)
    return grid, flat[..., len(PLANES) * _N:]


def global_state(state, max_steps: int = C.MAX_STEPS) -> torch.Tensor:
    """[E, STATE_DIM] bytes for a centralised critic (and SimpleAgent)."""
    E = state.batch_size[0]
    out = torch.empty(E, STATE_DIM, dtype=DTYPE, device=state.device)
    shared_features(state, out[:, :SHARED_DIM])
    _positions(out[:, SHARED_DIM:SHARED_DIM + 2 * _N].view(E, 2, _N), state["agent_pos"],
               torch.ones_like(state["alive"]))
    tail = out[:, (_SHARED + 2) * _N:]
    for i, key in enumerate(("ammo", "blast", "can_kick", "alive")):
        tail[:, i * 2:(i + 1) * 2] = state[key]
    tail[:, -1] = progress(state["step_count"], max_steps)
    return out


def decode_state(state_vec: torch.Tensor) -> dict[str, torch.Tensor]:
    """Invert ``global_state`` into integer tensors: board [B,64] (agents drawn), bomb_blast_strength [B,64],
    position, ammo, blast_strength [B,2] long, can_kick, alive [B,2] bool."""
    B = state_vec.shape[0]
    shared = state_vec[:, :SHARED_DIM].view(B, _SHARED, _N).long()
    values = torch.tensor(BOARD_PLANE_VALUES, device=state_vec.device)
    board = (shared[:, :len(BOARD_PLANES)] * values[None, :, None]).sum(1)
    own = state_vec[:, SHARED_DIM:SHARED_DIM + 2 * _N].view(B, 2, _N)
    tail = state_vec[:, (_SHARED + 2) * _N:].long()
    alive = tail[:, 6:8] > 0
    for i in range(C.NUM_AGENTS):
        board = torch.where((own[:, i] > 0) & alive[:, i:i + 1], C.AGENT0 + i, board)
    return {"board": board, "bomb_blast_strength": shared[:, len(BOARD_PLANES) + 1], "position": own.argmax(-1),
            "ammo": tail[:, 0:2], "blast_strength": tail[:, 2:4], "can_kick": tail[:, 4:6] > 0, "alive": alive}
