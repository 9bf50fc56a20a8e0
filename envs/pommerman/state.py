"""The batched game state: one TensorDict of batch [E] with every game's board, agents, bombs, flames and hidden items.

Layout (cells are flat ``row * 8 + col``; spec §3):
  board       [E,64]  int8 Item values as the reference shows them after a step (agents and bombs drawn)
  flame_max   [E,64]  observed flame life (internal + 1, 0 = no flame) of the newest flame on the cell
  flame_min   [E,64]  observed life of the oldest flame on the cell; when it dies a hidden item there is popped
  items       [E,64]  hidden power-up under wood or under live flames (0 = none)
  agent_pos   [E,2]   flat cell; alive, can_kick [E,2] bool; ammo, blast [E,2]
  bomb_*      [E,K]   K bomb slots (positions int64 for indexing, the rest int16); bomb_life 0 marks an empty slot; bomb_seq is the creation order
  next_seq    [E]     creation number of the next bomb; step_count [E]
Bombs keep their creation number instead of a list position: the batched step resolves collisions as order-free
fixed points, and the number restores the reference's list order when a state is written out.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict

from . import constants as C

# ExtraBomb pickups are the only way to raise ammo + bombs in play, and 10 items hide under the wood.
DEFAULT_BOMB_SLOTS = C.START_AMMO * C.NUM_AGENTS + 10

_ITEM_VALUES = {C.PASSAGE, C.RIGID, C.WOOD, C.BOMB, C.FLAMES, *C.POWERUPS, C.AGENT0, C.AGENT1}


def empty_state(num_envs: int, bomb_slots: int = DEFAULT_BOMB_SLOTS, device="cpu") -> TensorDict:
    E, K, N = num_envs, bomb_slots, C.NUM_CELLS

    def z(*shape, dtype=torch.long):
        return torch.zeros(*shape, dtype=dtype, device=device)

    small = torch.int8  # cell values and flame lives fit a byte; narrow grids make the step's passes cheap
    return TensorDict(
        board=z(E, N, dtype=small), flame_max=z(E, N, dtype=small), flame_min=z(E, N, dtype=small),
        items=z(E, N, dtype=small),
        agent_pos=z(E, 2), alive=z(E, 2, dtype=torch.bool), ammo=z(E, 2), blast=z(E, 2),
        can_kick=z(E, 2, dtype=torch.bool),
        bomb_pos=torch.full((E, K), C.OFF_BOARD, dtype=torch.long, device=device),
        bomb_life=z(E, K, dtype=torch.int16), bomb_blast=z(E, K, dtype=torch.int16),
        bomb_dir=z(E, K, dtype=torch.int16), bomb_owner=z(E, K, dtype=torch.int16),
        bomb_seq=z(E, K, dtype=torch.int16),
        next_seq=z(E), step_count=z(E),
        batch_size=[E], device=device,
    )


def bomb_slots_needed(record: Mapping) -> int:
    """Slots that can never overflow from this state on: bombs in play + ammo + every ExtraBomb still to be found."""
    board_extra = sum(v == C.EXTRA_BOMB for row in record["board"] for v in row)
    hidden_extra = sum(1 for _, _, v in record["items"] if v == C.EXTRA_BOMB)
    return len(record["bombs"]) + sum(a["ammo"] for a in record["agents"]) + board_extra + hidden_extra


class MalformedStateError(ValueError):
    """A state record that does not describe a Pommerman OneVsOne position."""


def _cell(pos, what: str) -> int:
    if not (isinstance(pos, Sequence) and len(pos) == 2 and all(isinstance(v, int) for v in pos)):
        raise MalformedStateError(f"{what}: position must be [row, col] integers, got {pos!r}")
    r, c = pos
    if not (0 <= r < C.BOARD_SIZE and 0 <= c < C.BOARD_SIZE):
        raise MalformedStateError(f"{what}: position {pos!r} is off the 8x8 board (rows and cols 0..7)")
    return r * C.BOARD_SIZE + c


def _grid(record: Mapping, key: str) -> list[int]:
    grid = record.get(key)
    if not (isinstance(grid, Sequence) and len(grid) == C.BOARD_SIZE
            and all(isinstance(row, Sequence) and len(row) == C.BOARD_SIZE for row in grid)):
        raise MalformedStateError(f"state[{key!r}] must be an 8x8 list of lists")
    flat = [v for row in grid for v in row]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in flat):
        raise MalformedStateError(f"state[{key!r}] must hold integers")
    return flat


def _check_range(value, lo, hi, what):
    if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi):
        raise MalformedStateError(f"{what} = {value!r}; allowed: integers {lo}..{hi}")
    return value


def load_records(records: Sequence[Mapping], bomb_slots: int | None = None, device="cpu") -> TensorDict:
    """Stack state records (the conformance format, spec §9) into one batched state; raises MalformedStateError."""
    need = max((bomb_slots_needed(r) for r in records), default=0) if records else 0
    K = max(bomb_slots or DEFAULT_BOMB_SLOTS, need)
    out = empty_state(len(records), K)
    for e, rec in enumerate(records):
        _load_one(out, e, rec)
    return out.to(device)


def _load_one(out: TensorDict, e: int, rec: Mapping) -> None:
    missing = {"board", "agents", "bombs", "flames", "items", "step_count"} - set(rec)
    if missing:
        raise MalformedStateError(f"state record lacks {sorted(missing)}")
    board = _grid(rec, "board")
    bad = sorted({v for v in board} - _ITEM_VALUES)
    if bad:
        raise MalformedStateError(f"board holds {bad}; allowed item values: {sorted(_ITEM_VALUES)}")
    out["board"][e] = torch.tensor(board)

    agents = rec["agents"]
    if not (isinstance(agents, Sequence) and [a.get("id") for a in agents] == [0, 1]):
        raise MalformedStateError("state['agents'] must list agents with ids 0 and 1, in that order")
    for i, a in enumerate(agents):
        cell = _cell(a["position"], f"agent {i}")
        out["agent_pos"][e, i] = cell
        out["alive"][e, i] = bool(a["alive"])
        out["ammo"][e, i] = _check_range(a["ammo"], 0, C.AMMO_CAP, f"agent {i} ammo")
        out["blast"][e, i] = _check_range(a["blast_strength"], 1, C.BLAST_CAP, f"agent {i} blast_strength")
        out["can_kick"][e, i] = bool(a["can_kick"])
        if a["alive"] and board[cell] != C.AGENT0 + i:
            raise MalformedStateError(f"agent {i} is alive at {a['position']} but the board shows {board[cell]} there")

    bombs = rec["bombs"]
    if len(bombs) > out["bomb_life"].shape[1]:
        raise MalformedStateError(f"{len(bombs)} bombs exceed the {out['bomb_life'].shape[1]} bomb slots")
    life_map, blast_map, dir_map = (_grid(rec, k) for k in ("bomb_life", "bomb_blast_strength", "bomb_moving_direction"))
    seen = set()
    for j, b in enumerate(bombs):
        cell = _cell(b["position"], f"bomb {j}")
        if cell in seen:
            raise MalformedStateError(f"two bombs at {b['position']}")
        seen.add(cell)
        life = _check_range(b["life"], 1, C.BOMB_LIFE_WHEN_LAID, f"bomb {j} life")
        blast = _check_range(b["blast_strength"], 1, C.BLAST_CAP, f"bomb {j} blast_strength")
        direction = _check_range(b["moving_direction"], 0, 4, f"bomb {j} moving_direction")
        owner = _check_range(b["bomber_id"], 0, 1, f"bomb {j} bomber_id")
        if (life_map[cell], blast_map[cell], dir_map[cell]) != (life, blast, direction):
            raise MalformedStateError(f"bomb {j} at {b['position']} disagrees with the bomb maps")
        out["bomb_pos"][e, j], out["bomb_life"][e, j], out["bomb_blast"][e, j] = cell, life, blast
        out["bomb_dir"][e, j], out["bomb_owner"][e, j], out["bomb_seq"][e, j] = direction, owner, j
    out["next_seq"][e] = len(bombs)

    fmax = [0] * C.NUM_CELLS
    fmin = [0] * C.NUM_CELLS
    for f in rec["flames"]:
        cell = _cell(f["position"], "flame")
        shown = _check_range(f["life"], 0, C.FLAME_LIFE_WHEN_CREATED, "flame life") + 1
        fmax[cell] = max(fmax[cell], shown)
        fmin[cell] = shown if fmin[cell] == 0 else min(fmin[cell], shown)
        if board[cell] != C.FLAMES:
            raise MalformedStateError(f"flame at {f['position']} but the board shows {board[cell]} there")
    if fmax != _grid(rec, "flame_life"):
        raise MalformedStateError("state['flame_life'] disagrees with state['flames']")
    out["flame_max"][e] = torch.tensor(fmax)
    out["flame_min"][e] = torch.tensor(fmin)

    for entry in rec["items"]:
        if not (isinstance(entry, Sequence) and len(entry) == 3):
            raise MalformedStateError(f"hidden item {entry!r} must be [row, col, value]")
        r, c, v = entry
        cell = _cell([r, c], "hidden item")
        if v not in C.POWERUPS:
            raise MalformedStateError(f"hidden item value {v!r} at {[r, c]}; allowed: {list(C.POWERUPS)}")
        if board[cell] not in (C.WOOD, C.FLAMES):
            raise MalformedStateError(f"hidden item at {[r, c]} lies under {board[cell]}, not under wood or flames")
        out["items"][e, cell] = v
    out["step_count"][e] = _check_range(rec["step_count"], 0, 10**9, "step_count")


def to_records(state: TensorDict) -> list[dict]:
    """The inverse of load_records: one conformance-format dict per game (flames one entry per cell)."""
    s = state.to("cpu")
    out = []
    for e in range(s.batch_size[0]):
        board = s["board"][e].tolist()
        life, blast, direction = [0] * C.NUM_CELLS, [0] * C.NUM_CELLS, [0] * C.NUM_CELLS
        bombs = []
        slots = [j for j in range(s["bomb_life"].shape[1]) if s["bomb_life"][e, j] > 0]
        for j in sorted(slots, key=lambda j: int(s["bomb_seq"][e, j])):
            cell = int(s["bomb_pos"][e, j])
            life[cell], blast[cell], direction[cell] = (int(s[k][e, j]) for k in ("bomb_life", "bomb_blast", "bomb_dir"))
            bombs.append({"position": list(divmod(cell, C.BOARD_SIZE)), "bomber_id": int(s["bomb_owner"][e, j]),
                          "life": life[cell], "blast_strength": blast[cell], "moving_direction": direction[cell]})
        fmax = s["flame_max"][e].tolist()
        grid = lambda flat: [flat[r * C.BOARD_SIZE:(r + 1) * C.BOARD_SIZE] for r in range(C.BOARD_SIZE)]  # noqa: E731
        out.append({
            "board": grid(board), "bomb_life": grid(life), "bomb_blast_strength": grid(blast),
            "bomb_moving_direction": grid(direction), "flame_life": grid(fmax),
            "agents": [{"id": i, "position": list(divmod(int(s["agent_pos"][e, i]), C.BOARD_SIZE)),
                        "alive": bool(s["alive"][e, i]), "ammo": int(s["ammo"][e, i]),
                        "blast_strength": int(s["blast"][e, i]), "can_kick": bool(s["can_kick"][e, i])}
                       for i in range(C.NUM_AGENTS)],
            "bombs": bombs,
            "flames": [{"position": list(divmod(c, C.BOARD_SIZE)), "life": v - 1} for c, v in enumerate(fmax) if v],
            "items": [[*divmod(c, C.BOARD_SIZE), v] for c, v in enumerate(s["items"][e].tolist()) if v],
            "step_count": int(s["step_count"][e]),
        })
    return out


def initial_state(board: torch.Tensor, items: torch.Tensor, bomb_slots: int = DEFAULT_BOMB_SLOTS) -> TensorDict:
    """Fresh games on generated boards (board [N,64] with the agents drawn, hidden items [N,64]): spec §1 starts."""
    N = board.shape[0]
    state = empty_state(N, bomb_slots, device=board.device)
    state["board"] = board.to(torch.int8)
    state["items"] = items.to(torch.int8)
    state["agent_pos"] = torch.tensor([r * C.BOARD_SIZE + c for r, c in C.START_POSITIONS],
                                      device=board.device).expand(N, 2).clone()
    state["alive"].fill_(True)
    state["ammo"].fill_(C.START_AMMO)
    state["blast"].fill_(C.START_BLAST)
    return state
