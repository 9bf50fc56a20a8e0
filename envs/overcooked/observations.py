"""Observations equal to overcooked-ai 1.1.0's, for both players (spec §5, §6), and a global state.

featurized: [E, 2, 96] float32, ``featurize_state`` of the reference.
lossless: [E, 2, 26, H, W] float32; entry [e, k, c, y, x] equals the reference's ``lossless_state_encoding`` array
of player k at [x, y, c] (the reference is x-major (W, H, C); here channels come first, as torch's convolutions expect).
global state: [E, S] with S = 96 + 3 * counters + 1: player 0's featurized vector (both players' blocks and
positions), one-hot counter contents (onion, dish, soup per counter cell, row-major) and the elapsed fraction of
the horizon.
"""
from __future__ import annotations

import torch

from .state import OvercookedState
from .tables import DISH, FEATURIZED_SIZE, LOSSLESS_CHANNELS, ONION, SOUP, SOUP_ONIONS, LayoutTables, lookup

URGENCY_STEPS = 40
_OTHER = torch.tensor([1, 0])
_POT_CHANNELS = torch.tensor([16, 18, 20, 21])
_OBJECT_ONE_HOT = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float32)  # onion, dish, soup


def global_state_size(tables: LayoutTables) -> int:
    return FEATURIZED_SIZE + 3 * len(tables.layout.counter_cells) + 1


class Featurizer:
    """Builds the featurized observations and the global state of a batch together."""

    def __init__(self, tables: LayoutTables, horizon: int):
        self.tables, self.horizon = tables, horizon
        self.state_size = global_state_size(tables)
        self.one_hot = _OBJECT_ONE_HOT.to(tables.device)

    def __call__(self, state: OvercookedState, with_observation: bool = True):
        """(featurized [E, 2, 96], global state [E, S]); with_observation=False returns None for the first."""
        t = self.tables
        E = state.pos.shape[0]
        floor = lookup(t.floor_index, state.pos)  # [E, 2]
        node = floor * 4 + state.ori
        code = node * 4 + state.held
        first = code * 3 + lookup(t.north_south, state.ori).flip(1)
        second = t.second_half_offset + code.flip(1) * t.num_floor + floor
        obs = lookup(t.halves, torch.stack([first, second], -1)).view(E, 2, FEATURIZED_SIZE)
        # The pots' contents: slot k of player i's block sits at 23 + 10k, of the other's block at 69 + 10k.
        pots = lookup(t.pot_features, state.pots)  # [E, P + 1, 7]; the scratch column reads "no pot" (zeros)
        slots = lookup(t.pot_slot, node).reshape(E, 4, 1).expand(E, 4, 7)
        per_slot = pots.gather(1, slots).reshape(E, 2, 2, 7)
        other = per_slot.flip(1)
        for k in range(2):
            obs[:, :, 23 + 10 * k:30 + 10 * k] = per_slot[:, :, k]
            obs[:, :, 69 + 10 * k:76 + 10 * k] = other[:, :, k]
        contents = lookup(self.one_hot, state.counters[:, :t.num_counters]).reshape(E, -1)
        elapsed = state.timestep.float()[:, None] / self.horizon
        return (obs if with_observation else None), torch.cat([obs[:, 0], contents, elapsed], 1)


def featurized(state: OvercookedState, tables: LayoutTables, horizon: int = 400) -> torch.Tensor:
    """[E, 2, 96]: own block, the other's block, (other - own) position, own position."""
    return Featurizer(tables, horizon)(state)[0]


def lossless(state: OvercookedState, tables: LayoutTables, horizon: int) -> torch.Tensor:
    """[E, 2, 26, H, W] float32 (see the module docstring for the axis order)."""
    E, N = state.pos.shape[0], tables.num_cells
    dev = state.pos.device
    # Channels 16..25 are the same for both players; build them once.
    dynamic = torch.zeros(E, LOSSLESS_CHANNELS - 16, N, device=dev)
    objects = state.cell_objects(tables).scatter_(1, state.pos, state.held)  # held ones lie at the holder's cell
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
