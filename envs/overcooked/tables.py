"""Per-layout lookup tables, computed once at construction so that a batched step is gathers and compares only.

The featurized observation's "closest" targets depend only on the static grid (objects on counters can never be
goals, spec §6.1), so for every (cell, orientation) start node the closest onion dispenser, dish dispenser,
serving window and the two closest pots are found here by BFS over the planner's (cell, orientation) graph.
"""
from __future__ import annotations

from collections import deque

import torch

from .layouts import COUNTER, DISH_DISPENSER, FLOOR, ONION_DISPENSER, POT, SERVING, Layout

# Object codes (held by a player or lying on a counter). A soup outside a pot is always 3 onions, ready.
NOTHING, ONION, DISH, SOUP = range(4)
OBJECT_NAMES = ("nothing", "onion", "dish", "soup")
STAY, INTERACT = 4, 5
NUM_ACTIONS = 6
COOK_TIME = 20
SOUP_ONIONS = 3
# Directions N, S, E, W as (dx, dy); the action index of a move equals its direction index.
DIRECTIONS = ((0, -1), (0, 1), (1, 0), (-1, 0))
OPPOSITE = (1, 0, 3, 2)
FEATURE_BLOCK = 46
FEATURIZED_SIZE = 96
LOSSLESS_CHANNELS = 26
NUM_POT_CODES = 22 * 4  # (tick + 1) in 0..21 times onions in 0..3
NO_POT = NUM_POT_CODES  # the code of the scratch pot column that stands for "no pot here"


def lookup(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``table[index]`` for a table indexed on its first dimension; index_select is several times faster than
    advanced indexing on CPU."""
    return table.index_select(0, index.reshape(-1)).view(*index.shape, *table.shape[1:])


def pot_code(onions, tick):
    """One integer per pot state (tick -1 idle, 0..20, 20 = ready); works on ints and tensors alike."""
    return (tick + 1) * 4 + onions


def pot_onions_tick(code: int) -> tuple[int, int]:
    return code % 4, code // 4 - 1


def _pot_status(onions: int, tick: int) -> dict:
    """The reference's classification of one pot (get_pot_states, SoupState)."""
    has_soup = onions > 0 or tick >= 0
    ready = has_soup and tick >= COOK_TIME
    cooking = has_soup and 0 <= tick < COOK_TIME
    idle = has_soup and tick < 0
    return dict(has_soup=has_soup, ready=ready, cooking=cooking, idle=idle,
                full=cooking or ready or (idle and onions >= SOUP_ONIONS),
                remaining=COOK_TIME - tick if (cooking or ready) else 0)


# Columns of the interaction table.
NEW_HELD, NEW_OBJECT, NEW_POT, DELIVERED, PLACED_ONION, TOOK_SOUP, TOOK_DISH = range(7)


def interact_outcome(terrain: int, held: int, obj: int, pot: int) -> tuple[int, ...]:
    """One player's INTERACT (spec §3.1) on the faced cell: its terrain, the object lying there and the pot code
    there (NO_POT if none). Returns the table columns above."""
    new_held, new_obj, new_pot, delivered, placed, took_soup, took_dish = held, obj, pot, 0, 0, 0, 0
    if terrain == COUNTER:
        if held != NOTHING and obj == NOTHING:  # place anything, soups included
            new_held, new_obj = NOTHING, held
        elif held == NOTHING and obj != NOTHING:
            new_held, new_obj = obj, NOTHING
    elif terrain == ONION_DISPENSER and held == NOTHING:
        new_held = ONION
    elif terrain == DISH_DISPENSER and held == NOTHING:
        new_held, took_dish = DISH, 1
    elif terrain == POT and pot != NO_POT:
        onions, tick = pot_onions_tick(pot)
        if held == DISH and tick >= COOK_TIME:
            new_held, new_pot, took_soup = SOUP, pot_code(0, -1), 1
        elif held == ONION and tick < 0 and onions < SOUP_ONIONS:
            new_held, new_pot, placed = NOTHING, pot_code(onions + 1, -1), 1
    elif terrain == SERVING and held == SOUP:
        new_held, delivered = NOTHING, 1
    return new_held, new_obj, new_pot, delivered, placed, took_soup, took_dish


def cook(pot: int) -> int:
    """Environment effect on one pot (old dynamics): 3 idle onions start cooking, then a cooking pot ticks."""
    if pot == NO_POT:
        return pot
    onions, tick = pot_onions_tick(pot)
    if onions >= SOUP_ONIONS and tick < 0:
        tick = 0
    if 0 <= tick < COOK_TIME:
        tick += 1
    return pot_code(onions, tick)


class LayoutTables:
    """Static tensors of one layout on one device."""

    def __init__(self, layout: Layout, device: torch.device | str = "cpu"):
        self.layout = layout
        W, H = layout.width, layout.height
        N = W * H
        self.num_cells = N
        terrain = layout.terrain
        self.pot_cells_list = layout.pot_cells
        self.num_pots = len(self.pot_cells_list)

        def neighbour(cell, d):
            x, y = layout.xy(cell)
            dx, dy = DIRECTIONS[d]
            return layout.cell(x + dx, y + dy) if 0 <= x + dx < W and 0 <= y + dy < H else None

        # Movement: a move turns the player and enters the cell only if it is floor (spec §3.2).
        move = [[c] * NUM_ACTIONS for c in range(N)]
        front = [[c] * 4 for c in range(N)]
        for c in range(N):
            for d in range(4):
                n = neighbour(c, d)
                if n is not None:
                    front[c][d] = n
                    if terrain[n] == FLOOR:
                        move[c][d] = n
        turn = [[o if a >= STAY else a for a in range(NUM_ACTIONS)] for o in range(4)]

        # BFS over (cell, orientation) nodes; node = cell * 4 + orientation; every edge costs 1.
        inf = float("inf")
        num_nodes = N * 4
        dist = [[inf] * num_nodes for _ in range(num_nodes)]
        floor = [c for c in range(N) if terrain[c] == FLOOR]
        for c in floor:
            for o in range(4):
                src = c * 4 + o
                dist[src][src] = 0
                queue = deque([src])
                while queue:
                    u = queue.popleft()
                    for d in range(4):
                        v = move[u // 4][d] * 4 + d
                        if dist[src][v] == inf:
                            dist[src][v] = dist[src][u] + 1
                            queue.append(v)

        def goals(target):
            """(cell, orientation) nodes facing the target from an adjacent floor cell, offsets N, S, E, W."""
            if terrain[target] == COUNTER:  # counters are never valid motion goals (NO_COUNTERS_PARAMS)
                return []
            out = []
            for d in range(4):
                q = neighbour(target, d)
                if q is not None and terrain[q] == FLOOR:
                    out.append(q * 4 + OPPOSITE[d])
            return out

        def closest(node, targets):
            """The first target of strictly smallest path cost, or None when none is reachable."""
            best, best_cost = None, inf
            for t in targets:
                for g in goals(t):
                    if dist[node][g] < best_cost:
                        best, best_cost = t, dist[node][g]
            return best

        # Static part of the 46-entry block, per player code = (floor index * 4 + orientation) * 4 + held object.
        onion_d, dish_d, serving = (layout.cells_of(k) for k in (ONION_DISPENSER, DISH_DISPENSER, SERVING))
        F = len(floor)
        block = torch.zeros(F, 4, 4, FEATURE_BLOCK)
        pot_slot = torch.full((F, 4, 2), self.num_pots, dtype=torch.long)  # num_pots means "no such pot"
        for f, c in enumerate(floor):
            x, y = layout.xy(c)
            walls = [0 if terrain[neighbour(c, d)] == FLOOR else 1 for d in range(4)]
            for o in range(4):
                node = c * 4 + o
                row = torch.zeros(FEATURE_BLOCK)
                row[o] = 1
                for offset, targets in ((8, onion_d), (12, dish_d), (18, serving)):
                    t = closest(node, targets)
                    if t is not None:
                        tx, ty = layout.xy(t)
                        row[offset], row[offset + 1] = tx - x, ty - y
                remaining = list(self.pot_cells_list)
                for slot in range(2):
                    t = closest(node, remaining)
                    if t is None:
                        continue
                    remaining.remove(t)
                    pot_slot[f, o, slot] = self.pot_cells_list.index(t)
                    tx, ty = layout.xy(t)
                    base = 22 + 10 * slot
                    row[base] = 1
                    row[base + 8], row[base + 9] = tx - x, ty - y
                row[42:46] = torch.tensor(walls, dtype=row.dtype)
                for held in range(4):
                    r = row.clone()
                    if held == ONION:
                        r[4], r[8], r[9] = 1, 0, 0
                    elif held == SOUP:
                        r[5], r[14], r[15], r[16] = 1, 0, 0, SOUP_ONIONS
                    elif held == DISH:
                        r[6], r[12], r[13] = 1, 0, 0
                    block[f, o, held] = r
        block = block.reshape(F * 16, FEATURE_BLOCK)

        # The featurized vector of player i, [block_i, block_j, pos_j - pos_i, pos_i], is two 48-entry halves:
        # first = block_i + block_j[0:2] (j's north/south flags), second = block_j[2:] + pos_j - pos_i + pos_i.
        # Both come from small tables, so one row lookup per half builds the whole observation.
        xy = torch.tensor([layout.xy(c) for c in floor], dtype=torch.float32)
        north_south = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # j faces N, S, or E/W
        first = torch.cat([block[:, None].expand(-1, 3, -1), north_south.expand(F * 16, 3, 2)], 2).reshape(-1, 48)
        f_j = torch.arange(F * 16) // 16
        second = torch.cat([block[:, None, 2:].expand(-1, F, -1), (xy[f_j][:, None] - xy[None]),
                            xy[None].expand(F * 16, F, 2)], 2).reshape(-1, 48)
        halves = torch.cat([first, second])

        # Pot entries +1..+7 of a pot block, and the pot's lossless channels 16, 18, 20, 21, per pot code.
        pot_features = torch.zeros(NUM_POT_CODES + 1, 7)  # the row NO_POT stays zero
        pot_lossless = torch.zeros(NUM_POT_CODES + 1, 4)
        useful_pot = torch.zeros(NUM_POT_CODES + 1, dtype=torch.long)
        for tick in range(-1, COOK_TIME + 1):
            for n in range(4):
                s = _pot_status(n, tick)
                k = pot_code(n, tick)
                pot_features[k] = torch.tensor([not s["has_soup"], s["full"], s["cooking"], s["ready"], n, 0,
                                                s["remaining"]], dtype=torch.float32)
                pot_lossless[k] = torch.tensor([n if s["idle"] else 0, n if not s["idle"] and s["has_soup"] else 0,
                                                s["remaining"], s["ready"]], dtype=torch.float32)
                # Counted by the dish-pickup condition: ready, cooking, or idle with 1..2 onions.
                useful_pot[k] = s["ready"] or s["cooking"] or (s["idle"] and 0 < n < SOUP_ONIONS)
        codes = range(NUM_POT_CODES + 1)
        interaction = torch.tensor([interact_outcome(t, h, o, p) for t in range(6) for h in range(4)
                                    for o in range(4) for p in codes], dtype=torch.long)

        static_layers = torch.zeros(6, N)  # lossless channels 10..15: pot, counter, onion, tomato, dish, serving
        for ch, code in ((0, POT), (1, COUNTER), (2, ONION_DISPENSER), (4, DISH_DISPENSER), (5, SERVING)):
            static_layers[ch, layout.cells_of(code)] = 1

        dev = torch.device(device)
        self.device = dev
        self.terrain = torch.tensor(terrain, dtype=torch.long, device=dev)
        self.move = torch.tensor(move, dtype=torch.long, device=dev).flatten()  # [N * 6] destination, cell * 6 + action
        self.turn = torch.tensor(turn, dtype=torch.long, device=dev).flatten()  # [4 * 6] orientation, ori * 6 + action
        self.front = torch.tensor(front, dtype=torch.long, device=dev).flatten()  # [N * 4] faced cell per node
        pot_of_cell = [self.num_pots] * N  # the scratch pot column where there is no pot
        for i, c in enumerate(self.pot_cells_list):
            pot_of_cell[c] = i
        self.pot_of_cell = torch.tensor(pot_of_cell, dtype=torch.long, device=dev)
        self.pot_cells = torch.tensor(self.pot_cells_list, dtype=torch.long, device=dev)
        self.counter_cells = torch.tensor(layout.counter_cells, dtype=torch.long, device=dev)
        self.num_counters = len(layout.counter_cells)
        counter_of_cell = [self.num_counters] * N  # the scratch counter column where there is no counter
        for k, c in enumerate(layout.counter_cells):
            counter_of_cell[c] = k
        self.counter_of_cell = torch.tensor(counter_of_cell, dtype=torch.long, device=dev)
        self.num_floor = F
        floor_index = [-1] * N
        for f, c in enumerate(floor):
            floor_index[c] = f
        self.floor_index = torch.tensor(floor_index, dtype=torch.long, device=dev)
        self.halves = halves.to(dev)  # first halves at code * 3 + (N, S or E/W of j); second at SECOND + code_j * F + f_i
        self.second_half_offset = F * 16 * 3
        self.north_south = torch.tensor([0, 1, 2, 2], dtype=torch.long, device=dev)  # orientation -> row of first half
        self.pot_slot = pot_slot.reshape(F * 4, 2).to(dev)  # index floor index * 4 + orientation
        self.pot_features = pot_features.to(dev)
        self.pot_lossless = pot_lossless.to(dev)
        self.useful_pot = useful_pot.to(dev)
        self.cook = torch.tensor([cook(p) for p in codes], dtype=torch.long, device=dev)
        # index ((terrain * 4 + held) * 4 + object) * (NUM_POT_CODES + 1) + pot
        self.interaction = interaction.to(dev)
        self.static_layers = static_layers.to(dev)
        self.cell_xy = torch.tensor([layout.xy(c) for c in range(N)], dtype=torch.float32, device=dev)
        self.start_cells = torch.tensor(layout.start_cells, dtype=torch.long, device=dev)
