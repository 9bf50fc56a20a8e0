"""Pommerman OneVsOne constants (spec §1) and the cell-neighbour tables the batched step indexes into.

Cells are flat indices ``row * 8 + col``. Index ``OFF_BOARD`` (64) is one extra cell that stands for everything
outside the board: the padded board holds Rigid there, so a move, a roll, a kick or a blast towards the edge is
blocked by the same test that blocks it at a rigid wall.
"""
import functools

import torch

BOARD_SIZE = 8
NUM_CELLS = BOARD_SIZE * BOARD_SIZE
OFF_BOARD = NUM_CELLS
NUM_AGENTS = 2
NUM_ACTIONS = 6
MAX_STEPS = 800

# Item values (constants.py `Item`).
PASSAGE, RIGID, WOOD, BOMB, FLAMES, FOG = 0, 1, 2, 3, 4, 5
EXTRA_BOMB, INCR_RANGE, KICK = 6, 7, 8
AGENT_DUMMY, AGENT0, AGENT1 = 9, 10, 11
POWERUPS = (EXTRA_BOMB, INCR_RANGE, KICK)

# Actions (constants.py `Action`).
STOP, UP, DOWN, LEFT, RIGHT, BOMB_ACTION = 0, 1, 2, 3, 4, 5
ACTION_NAMES = ("stop", "up", "down", "left", "right", "bomb")
ACTION_DELTAS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (0, 0))

AMMO_CAP = 10
BLAST_CAP = 10
BOMB_LIFE_WHEN_LAID = 10  # DEFAULT_BOMB_LIFE + 1, ticked in the laying step
FLAME_LIFE_WHEN_CREATED = 2  # internal life; the observation shows life + 1
START_AMMO, START_BLAST = 1, 2
START_POSITIONS = ((1, 1), (6, 6))


def _neighbour_table() -> torch.Tensor:
    """[65, 6]: the cell reached from each cell by each action (itself for Stop and Bomb, OFF_BOARD past the edge)."""
    table = torch.full((NUM_CELLS + 1, NUM_ACTIONS), OFF_BOARD, dtype=torch.long)
    for cell in range(NUM_CELLS):
        r, c = divmod(cell, BOARD_SIZE)
        for a, (dr, dc) in enumerate(ACTION_DELTAS):
            rr, cc = r + dr, c + dc
            if 0 <= rr < BOARD_SIZE and 0 <= cc < BOARD_SIZE:
                table[cell, a] = rr * BOARD_SIZE + cc
    return table


def _ray_table() -> torch.Tensor:
    """[65, 4, 7]: the cells 1..7 steps away from each cell towards up, down, left, right (OFF_BOARD past the edge)."""
    nb = _neighbour_table()
    rays = torch.full((NUM_CELLS + 1, 4, BOARD_SIZE - 1), OFF_BOARD, dtype=torch.long)
    for cell in range(NUM_CELLS):
        for d, action in enumerate((UP, DOWN, LEFT, RIGHT)):
            cur = cell
            for k in range(BOARD_SIZE - 1):
                cur = int(nb[cur, action])
                rays[cell, d, k] = cur
    return rays


NEIGHBOURS = _neighbour_table()
RAYS = _ray_table()


@functools.lru_cache(maxsize=None)
def tables(device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(NEIGHBOURS flattened to [65*6], RAYS) on ``device``, copied there once."""
    return NEIGHBOURS.to(device).view(-1), RAYS.to(device)
