"""Pictures of one game of a batch: an ASCII view and an RGB array (save it with ``save_png``)."""
from __future__ import annotations

import numpy as np

from .layouts import COUNTER, DISH_DISPENSER, FLOOR, ONION_DISPENSER, POT, SERVING, Layout
from .state import OvercookedState
from .tables import COOK_TIME, DISH, NOTHING, OBJECT_NAMES, ONION, SOUP, pot_onions_tick

_TERRAIN_CHAR = {FLOOR: " ", COUNTER: "X", POT: "P", ONION_DISPENSER: "O", DISH_DISPENSER: "D", SERVING: "S"}
_OBJECT_CHAR = {NOTHING: " ", ONION: "o", DISH: "d", SOUP: "s"}
_ARROW = "^v><"
_DIRECTION_NAMES = ("north", "south", "east", "west")


def _game(state: OvercookedState, layout: Layout, index: int):
    pos, ori, held = state.pos[index].tolist(), state.ori[index].tolist(), state.held[index].tolist()
    objects = [NOTHING] * len(layout.terrain)
    for c, obj in zip(layout.counter_cells, state.counters[index].tolist()):
        objects[c] = obj
    return pos, ori, held, objects, state.pots[index].tolist(), int(state.timestep[index])


def _pot_text(code: int) -> str:
    onions, tick = pot_onions_tick(code)
    if tick >= COOK_TIME:
        return f"{onions} onions, ready"
    if tick >= 0:
        return f"{onions} onions, cooking {tick}/{COOK_TIME}"
    return f"{onions} onions, idle" if onions else "empty"


def ascii_view(state: OvercookedState, layout: Layout, index: int = 0) -> str:
    """Two characters per cell: terrain then content (counter object, pot onions with * cooking / ! ready);
    players as their number then an arrow for the facing direction; a legend below."""
    pos, ori, held, objects, pots, t = _game(state, layout, index)
    pot_of = {c: k for k, c in enumerate(layout.pot_cells)}
    lines = []
    for y in range(layout.height):
        row = []
        for x in range(layout.width):
            c = layout.cell(x, y)
            if c in pos:
                k = pos.index(c)
                row.append(f"{k + 1}{_ARROW[ori[k]]}")
            elif c in pot_of:
                onions, tick = pot_onions_tick(pots[pot_of[c]])
                row.append("P" + ("!" if tick >= COOK_TIME else "*" if tick >= 0 else str(onions) if onions else " "))
            else:
                row.append(_TERRAIN_CHAR[layout.terrain[c]] + _OBJECT_CHAR[objects[c]])
        lines.append("".join(row).rstrip())
    lines.append(f"timestep {t}")
    for k in range(2):
        x, y = layout.xy(pos[k])
        lines.append(f"player {k + 1} at ({x},{y}) facing {_DIRECTION_NAMES[ori[k]]}, holding {OBJECT_NAMES[held[k]]}")
    for k, c in enumerate(layout.pot_cells):
        lines.append(f"pot at {layout.xy(c)}: {_pot_text(pots[k])}")
    return "\n".join(lines)


_TERRAIN_RGB = {FLOOR: (236, 226, 206), COUNTER: (150, 105, 60), POT: (70, 70, 70), ONION_DISPENSER: (200, 170, 40),
                DISH_DISPENSER: (210, 210, 225), SERVING: (80, 160, 90)}
_OBJECT_RGB = {ONION: (245, 210, 40), DISH: (250, 250, 250), SOUP: (235, 120, 30)}
_PLAYER_RGB = ((40, 90, 220), (210, 50, 50))


def rgb_array(state: OvercookedState, layout: Layout, index: int = 0, cell: int = 48) -> np.ndarray:
    """[H * cell, W * cell, 3] uint8: terrain, objects on counters, players (a disc with a nose pointing where they
    face, the held object as a small disc on top), pots with one dot per onion and a timer bar (orange while
    cooking, green when ready)."""
    pos, ori, held, objects, pots, _ = _game(state, layout, index)
    img = np.zeros((layout.height * cell, layout.width * cell, 3), dtype=np.uint8)
    yy, xx = np.mgrid[0:cell, 0:cell] + 0.5

    def disc(x, y, cx, cy, r, rgb):
        tile = img[y * cell:(y + 1) * cell, x * cell:(x + 1) * cell]
        tile[(xx - cx * cell) ** 2 + (yy - cy * cell) ** 2 <= (r * cell) ** 2] = rgb

    for c, terrain in enumerate(layout.terrain):
        x, y = layout.xy(c)
        tile = img[y * cell:(y + 1) * cell, x * cell:(x + 1) * cell]
        tile[:] = _TERRAIN_RGB[terrain]
        tile[0, :] = tile[:, 0] = (0.7 * np.array(_TERRAIN_RGB[terrain])).astype(np.uint8)  # grid lines
        if terrain == ONION_DISPENSER:
            disc(x, y, 0.5, 0.5, 0.22, _OBJECT_RGB[ONION])
        elif terrain == DISH_DISPENSER:
            disc(x, y, 0.5, 0.5, 0.25, _OBJECT_RGB[DISH])
        elif terrain == SERVING:
            tile[cell // 3:2 * cell // 3, cell // 6:5 * cell // 6] = (250, 250, 250)
        if objects[c] != NOTHING:
            disc(x, y, 0.5, 0.5, 0.2, _OBJECT_RGB[objects[c]])
    for k, c in enumerate(layout.pot_cells):
        x, y = layout.xy(c)
        onions, tick = pot_onions_tick(pots[k])
        for j in range(onions):
            disc(x, y, 0.25 + 0.25 * j, 0.4, 0.1, _OBJECT_RGB[ONION])
        if tick >= 0:
            tile = img[y * cell:(y + 1) * cell, x * cell:(x + 1) * cell]
            width = int(round((cell - 4) * min(tick, COOK_TIME) / COOK_TIME))
            tile[int(0.75 * cell):int(0.9 * cell), 2:2 + width] = (80, 200, 80) if tick >= COOK_TIME else (240, 140, 30)
    for k in range(2):
        x, y = layout.xy(pos[k])
        dx, dy = ((0, -1), (0, 1), (1, 0), (-1, 0))[ori[k]]
        disc(x, y, 0.5, 0.5, 0.3, _PLAYER_RGB[k])
        disc(x, y, 0.5 + 0.33 * dx, 0.5 + 0.33 * dy, 0.1, (20, 20, 20))  # the nose: facing direction
        if held[k] != NOTHING:
            disc(x, y, 0.5, 0.5, 0.14, _OBJECT_RGB[held[k]])
    return img


def save_png(path, image: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    plt.imsave(path, image)
