"""Observations equal to overcooked-ai 1.1.0's, for both players (spec §5, §6), and a global state.

featurized: [E, 2, 96] float32, ``featurize_state`` of the reference.
lossless: [E, 2, 26, H, W] float32; entry [e, k, c, y, x] equals the reference's ``lossless_state_encoding`` array
of player k at [x, y, c] (the reference is x-major (W, H, C); here channels come first, as torch's convolutions expect).
global state: [E, S] with S = 92 + 4 + 3 * counters + 1: both players' 46-entry blocks, both positions (x, y),
one-hot counter contents (onion, dish, soup per counter cell, row-major) and the elapsed fraction of the horizon.
"""
from __future__ import annotations

import torch

from .state import OvercookedState
from .tables import DISH, FEATURE_BLOCK, LOSSLESS_CHANNELS, ONION, SOUP, SOUP_ONIONS, LayoutTables, lookup

URGENCY_STEPS = 40
_OTHER = torch.tensor([1, 0])
_POT_CHANNELS = torch.tensor([16, 18, 20, 21])
_OBJECT_ONE_HOT = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float32)  # onion, dish, soup


def global_state_size(tables: LayoutTables) -> int:
    return 2 * FEATURE_BLOCK + 4 + 3 * len(tables.layout.counter_cells) + 1


def player_blocks(state: OvercookedState, tables: LayoutTables) -> torch.Tensor:
    """The 46-entry block of each player [E, 2, 46]."""
    E = state.pos.shape[0]
    node = state.pos * 4 + state.ori
    block = lookup(tables.block, node * 4 + state.held)  # all but the pots' contents, held object included
    pots = lookup(tables.pot_features, state.pots)  # [E, P + 1, 7]; the scratch column reads "no pot" (zeros)
    slots = lookup(tables.pot_slot, node).reshape(E, 4, 1).expand(E, 4, 7)
    per_slot = pots.gather(1, slots).reshape(E, 2, 2, 7)
    block[:, :, 23:30] = per_slot[:, :, 0]
    block[:, :, 33:40] = per_slot[:, :, 1]
    return block


class Featurizer:
    """Builds the featurized observations and the global state of a batch together (they share the blocks)."""

    def __init__(self, tables: LayoutTables, horizon: int):
        self.tables, self.horizon = tables, horizon
        self.state_size = global_state_size(tables)
        self.one_hot = _OBJECT_ONE_HOT.to(tables.device)

    def __call__(self, state: OvercookedState, with_observation: bool = True):
        """(featurized [E, 2, 96] or None, global state [E, S])."""
        E = state.pos.shape[0]
        blocks = player_blocks(state, self.tables)
        xy = lookup(self.tables.cell_xy, state.pos)  # [E, 2, 2]
        obs = torch.cat([blocks, blocks.flip(1), xy.flip(1) - xy, xy], 2) if with_observation else None
        contents = lookup(self.one_hot, state.objects.index_select(1, self.tables.counter_cells)).reshape(E, -1)
        elapsed = state.timestep.float()[:, None] / self.horizon
        return obs, torch.cat([blocks.reshape(E, -1), xy.reshape(E, 4), contents, elapsed], 1)


def featurized(state: OvercookedState, tables: LayoutTables, horizon: int = 400) -> torch.Tensor:
    """[E, 2, 96]: own block, the other's block, (other - own) position, own position."""
    return Featurizer(tables, horizon)(state)[0]


def global_state(state: OvercookedState, tables: LayoutTables, horizon: int = 400) -> torch.Tensor:
    return Featurizer(tables, horizon)(state, with_observation=False)[1]


def lossless(state: OvercookedState, tables: LayoutTables, horizon: int) -> torch.Tensor:
    """[E, 2, 26, H, W] float32 (see the module docstring for the axis order)."""
    E, N = state.pos.shape[0], tables.num_cells
    dev = state.pos.device
    # Channels 16..25 are the same for both players; build them once.
    dynamic = torch.zeros(E, LOSSLESS_CHANNELS - 16, N, device=dev)
    objects = state.objects.scatter(1, state.pos, state.held)  # held objects lie at the holder's cell
    soup = (objects == SOUP).float()
    dynamic[:, 18 - 16] = soup * SOUP_ONIONS
    dynamic[:, 21 - 16] = soup
    dynamic[:, 22 - 16] = (objects == DISH).float()
    dynamic[:, 23 - 16] = (objects == ONION).float()
    pots = lookup(tables.pot_lossless, state.pots[:, :tables.num_pots])  # [E, P, 4] -> channels 16, 18, 20, 21
    dynamic[:, (_POT_CHANNELS - 16).to(dev)[:, None], tables.pot_cells] = pots.transpose(1, 2)
    dynamic[:, 25 - 16] = (horizon - state.timestep < URGENCY_STEPS).float()[:, None]
    out = torch.empty(E, 2, LOSSLESS_CHANNELS, N, device=dev)
    out[:, :, :10] = 0
    out[:, :, 10:16] = tables.static_layers
    out[:, :, 16:] = dynamic[:, None]
    other = _OTHER.to(dev)
    own, others = state.pos, state.pos[:, other]
    own_ori, other_ori = state.ori, state.ori[:, other]
    index = torch.stack([own, N + others, (2 + own_ori) * N + own, (6 + other_ori) * N + others], -1)  # [E, 2, 4]
    out.view(E, 2, -1).scatter_(2, index, 1.0)
    return out.view(E, 2, LOSSLESS_CHANNELS, tables.layout.height, tables.layout.width)
