"""Overcooked layouts: the five paper grids by name, or any grid given as rows of the spec's characters.

Characters (spec §1): ``X`` counter, ``P`` pot, ``O`` onion dispenser, ``D`` dish dispenser, ``S`` serving
window, ``' '`` floor, ``1``/``2`` the start cells of player 0/1 (floor). Coordinates are (x, y), x the column,
y the row growing downward; cells are numbered row-major, ``cell = y * width + x``.
"""
from __future__ import annotations

from dataclasses import dataclass

# Terrain codes, shared by the simulator's tensors.
FLOOR, COUNTER, POT, ONION_DISPENSER, DISH_DISPENSER, SERVING = range(6)
TERRAIN_OF_CHAR = {" ": FLOOR, "1": FLOOR, "2": FLOOR, "X": COUNTER, "P": POT, "O": ONION_DISPENSER,
                   "D": DISH_DISPENSER, "S": SERVING}

PAPER_LAYOUTS = {
    "cramped_room": ("XXPXX", "O  2O", "X1  X", "XDXSX"),
    "asymmetric_advantages": ("XXXXXXXXX", "O XSXOX S", "X   P 1 X", "X2  P   X", "XXXDXDXXX"),
    "coordination_ring": ("XXXPX", "X 1 P", "D2X X", "O   X", "XOSXX"),
    "forced_coordination": ("XXXPX", "O X1P", "O2X X", "D X X", "XXXSX"),
    "counter_circuit": ("XXXPPXXX", "X  2   X", "D XXXX S", "X  1   X", "XXXOOXXX"),
}


@dataclass(frozen=True)
class Layout:
    """A validated grid. ``terrain`` is row-major (``terrain[y * width + x]``); lists are in row-major order."""

    name: str
    rows: tuple[str, ...]
    width: int
    height: int
    terrain: tuple[int, ...]
    start_cells: tuple[int, int]

    def cells_of(self, code: int) -> list[int]:
        return [c for c, t in enumerate(self.terrain) if t == code]

    def xy(self, cell: int) -> tuple[int, int]:
        return cell % self.width, cell // self.width

    def cell(self, x: int, y: int) -> int:
        return y * self.width + x

    @property
    def pot_cells(self) -> list[int]:
        return self.cells_of(POT)

    @property
    def counter_cells(self) -> list[int]:
        return self.cells_of(COUNTER)


def get_layout(layout: str | Layout | list[str] | tuple[str, ...]) -> Layout:
    """A paper layout by name, a Layout as is, or rows of characters (validated)."""
    if isinstance(layout, Layout):
        return layout
    if isinstance(layout, str):
        if layout not in PAPER_LAYOUTS:
            raise ValueError(f"unknown Overcooked layout {layout!r}; known layouts: {sorted(PAPER_LAYOUTS)} "
                             "(or pass the grid as a list of row strings)")
        return parse_layout(PAPER_LAYOUTS[layout], name=layout)
    if isinstance(layout, (list, tuple)):
        return parse_layout(layout)
    raise TypeError(f"layout must be a layout name, a Layout or a list of row strings, got {type(layout).__name__}")


def parse_layout(rows, name: str = "custom") -> Layout:
    """Validate rows of the spec's characters and build a Layout; every problem raises a ValueError naming it."""
    rows = tuple(rows)
    if len(rows) < 3 or not all(isinstance(r, str) for r in rows):
        raise ValueError(f"layout {name!r}: expected at least 3 row strings, got {rows!r}")
    width = len(rows[0])
    if width < 3 or any(len(r) != width for r in rows):
        raise ValueError(f"layout {name!r}: rows must all have the same length (>= 3), got lengths "
                         f"{[len(r) for r in rows]}")
    bad = sorted({ch for r in rows for ch in r if ch not in TERRAIN_OF_CHAR})
    if bad:
        hint = " (tomato dispensers 'T' are not supported: the 2019 rules here cook onion soups only)" if "T" in bad else ""
        raise ValueError(f"layout {name!r}: unknown characters {bad}; allowed: {sorted(TERRAIN_OF_CHAR)}{hint}")
    height = len(rows)
    starts = []
    for digit in "12":
        found = [(x, y) for y, r in enumerate(rows) for x, ch in enumerate(r) if ch == digit]
        if len(found) != 1:
            raise ValueError(f"layout {name!r}: expected exactly one start cell {digit!r} (player {int(digit) - 1}), "
                             f"found {len(found)} at {found}")
        starts.append(found[0][1] * width + found[0][0])
    for y, r in enumerate(rows):
        for x, ch in enumerate(r):
            on_border = x in (0, width - 1) or y in (0, height - 1)
            if on_border and TERRAIN_OF_CHAR[ch] == FLOOR:
                raise ValueError(f"layout {name!r}: the border must be closed, but cell (x={x}, y={y}) is floor {ch!r}")
    terrain = tuple(TERRAIN_OF_CHAR[ch] for r in rows for ch in r)
    for code, what in ((POT, "a pot 'P'"), (ONION_DISPENSER, "an onion dispenser 'O'"),
                       (DISH_DISPENSER, "a dish dispenser 'D'"), (SERVING, "a serving window 'S'")):
        if code not in terrain:
            raise ValueError(f"layout {name!r}: needs at least {what}")
    return Layout(name=name, rows=rows, width=width, height=height, terrain=terrain, start_cells=tuple(starts))
