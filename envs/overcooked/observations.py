"""Observations equal to overcooked-ai 1.1.0's, for both players (spec §5, §6), and a global state.

featurized: [E, 2, 96] float32, ``featurize_state`` of the reference.
lossless: [E, 2, 26, H, W] float32; entry [e, k, c, y, x] equals the reference's ``lossless_state_encoding`` array
of player k at [x, y, c] (the reference is x-major (W, H, C); here channels come first, as torch's convolutions expect).
"""
from __future__ import annotations

import torch

from .state import OvercookedState
from .tables import DISH, FEATURE_BLOCK, LOSSLESS_CHANNELS, NUM_POT_CODES, ONION, SOUP, SOUP_ONIONS, LayoutTables, pot_code

URGENCY_STEPS = 40
_OTHER = torch.tensor([1, 0])


def player_blocks(state: OvercookedState, tables: LayoutTables) -> torch.Tensor:
    """The 46-entry block of each player [E, 2, 46]."""
    E = state.pos.shape[0]
    node = state.pos * 4 + state.ori
    block = tables.block[node * 4 + state.held]  # static part, held object included
    pots = tables.pot_features[pot_code(state.pot_onions, state.pot_tick)]  # [E, P, 7]
    pots = torch.cat([pots, tables.pot_features[NUM_POT_CODES].expand(E, 1, 7)], 1)  # + the "no pot" row
    slots = tables.pot_slot[node].reshape(E, 4, 1).expand(E, 4, 7)
    per_slot = pots.gather(1, slots).reshape(E, 2, 2, 7)
    block[:, :, 23:30] = per_slot[:, :, 0]
    block[:, :, 33:40] = per_slot[:, :, 1]
    return block


def featurized(state: OvercookedState, tables: LayoutTables, blocks: torch.Tensor | None = None) -> torch.Tensor:
    """[E, 2, 96]: own block, the other's block, (other - own) position, own position."""
    if blocks is None:
        blocks = player_blocks(state, tables)
    E = blocks.shape[0]
    xy = tables.cell_xy[state.pos]  # [E, 2, 2]
    out = torch.empty(E, 2, 96, device=blocks.device)
    out[:, :, :FEATURE_BLOCK] = blocks
    out[:, :, FEATURE_BLOCK:2 * FEATURE_BLOCK] = blocks.flip(1)
    out[:, :, 92:94] = xy.flip(1) - xy
    out[:, :, 94:96] = xy
    return out


def lossless(state: OvercookedState, tables: LayoutTables, horizon: int) -> torch.Tensor:
    """[E, 2, 26, H, W] float32 (see the module docstring for the axis order)."""
    E, N = state.pos.shape[0], tables.num_cells
    dev = state.pos.device
    shared = torch.zeros(E, LOSSLESS_CHANNELS, N, device=dev)
    shared[:, 10:16] = tables.static_layers
    # Objects outside pots: on counters, and held ones at the holder's cell.
    objects = state.objects.scatter(1, state.pos, state.held)
    soup = (objects == SOUP).float()
    shared[:, 18] = soup * SOUP_ONIONS
    shared[:, 21] = soup
    shared[:, 22] = (objects == DISH).float()
    shared[:, 23] = (objects == ONION).float()
    pots = tables.pot_lossless[pot_code(state.pot_onions, state.pot_tick)]  # [E, P, 4] -> channels 16, 18, 20, 21
    for k, ch in enumerate((16, 18, 20, 21)):
        shared[:, ch, tables.pot_cells] = pots[:, :, k]
    shared[:, 25] = (horizon - state.timestep < URGENCY_STEPS).float()[:, None]
    out = shared[:, None].repeat(1, 2, 1, 1)
    own, other = state.pos, state.pos[:, _OTHER.to(dev)]
    own_ori, other_ori = state.ori, state.ori[:, _OTHER.to(dev)]
    index = torch.stack([own, N + other, (2 + own_ori) * N + own, (6 + other_ori) * N + other], -1)  # [E, 2, 4]
    out.view(E, 2, -1).scatter_(2, index, 1.0)
    return out.view(E, 2, LOSSLESS_CHANNELS, tables.layout.height, tables.layout.width)


def global_state(state: OvercookedState, tables: LayoutTables, horizon: int,
                 blocks: torch.Tensor | None = None) -> torch.Tensor:
    """[E, 92 + 4 + 3 * counters + 1]: both players' blocks, both positions, one-hot counter contents
    (onion, dish, soup per counter cell) and the fraction of the horizon elapsed, for a centralised critic."""
    if blocks is None:
        blocks = player_blocks(state, tables)
    E = blocks.shape[0]
    counters = state.objects[:, tables.counter_mask]
    contents = torch.stack([counters == ONION, counters == DISH, counters == SOUP], -1).float().reshape(E, -1)
    return torch.cat([blocks.reshape(E, -1), tables.cell_xy[state.pos].reshape(E, 4), contents,
                      (state.timestep.float() / horizon)[:, None]], 1)


def global_state_size(tables: LayoutTables) -> int:
    return 2 * FEATURE_BLOCK + 4 + 3 * int(tables.counter_mask.sum()) + 1
