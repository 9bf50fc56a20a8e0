"""ASCII and RGB pictures of one game of a batched state."""
from __future__ import annotations

import numpy as np

from . import constants as C

ASCII = {C.PASSAGE: ".", C.RIGID: "#", C.WOOD: "+", C.BOMB: "o", C.FLAMES: "*", C.FOG: "?",
         C.EXTRA_BOMB: "b", C.INCR_RANGE: "r", C.KICK: "k", C.AGENT_DUMMY: "d", C.AGENT0: "0", C.AGENT1: "1"}
COLOURS = {C.PASSAGE: (235, 235, 220), C.RIGID: (90, 90, 90), C.WOOD: (160, 110, 60), C.BOMB: (20, 20, 20),
           C.FLAMES: (250, 120, 20), C.FOG: (180, 180, 200), C.EXTRA_BOMB: (120, 200, 120),
           C.INCR_RANGE: (120, 160, 240), C.KICK: (220, 120, 220), C.AGENT_DUMMY: (200, 200, 0),
           C.AGENT0: (220, 40, 40), C.AGENT1: (40, 60, 220)}


def _board(state, index: int) -> np.ndarray:
    E = state.batch_size[0]
    if not 0 <= index < E:
        raise IndexError(f"game index {index} out of range for a batch of {E}")
    return state["board"][index].view(C.BOARD_SIZE, C.BOARD_SIZE).cpu().numpy()


def render_ascii(state, index: int = 0) -> str:
    """One line per board row, then the step and each agent's ammo, blast strength, kick and life."""
    rows = ["".join(ASCII[int(v)] for v in row) for row in _board(state, index)]
    agents = [f"agent {i}: {'alive' if state['alive'][index, i] else 'dead'} ammo {int(state['ammo'][index, i])} "
              f"blast {int(state['blast'][index, i])} kick {bool(state['can_kick'][index, i])}" for i in range(2)]
    return "\n".join(rows + [f"step {int(state['step_count'][index])}"] + agents)


def render_rgb(state, index: int = 0, cell_pixels: int = 16) -> np.ndarray:
    """[8*cell, 8*cell, 3] uint8 picture; a bomb under an agent shows as a dark border around the agent."""
    board = _board(state, index)
    palette = np.zeros((max(COLOURS) + 1, 3), dtype=np.uint8)
    for value, rgb in COLOURS.items():
        palette[value] = rgb
    image = palette[board].repeat(cell_pixels, 0).repeat(cell_pixels, 1)
    valid = (state["bomb_life"][index] > 0).cpu().numpy()
    for cell in state["bomb_pos"][index].cpu().numpy()[valid]:
        r, c = divmod(int(cell), C.BOARD_SIZE)
        if board[r, c] != C.BOMB:
            block = image[r * cell_pixels:(r + 1) * cell_pixels, c * cell_pixels:(c + 1) * cell_pixels]
            block[:2], block[-2:], block[:, :2], block[:, -2:] = (COLOURS[C.BOMB],) * 4
    return image
