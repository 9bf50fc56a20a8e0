"""One batched Overcooked transition with the 2019 pot rule (spec §3, §4), in place on an OvercookedState.

Interacts are table lookups (tables.interact_outcome gives the rules): both players are looked up at once on the
state before the step, then player 1 is looked up again, on what player 0 left, where both face the same cell;
the dish-pickup condition of player 1 also sees player 0's changes. This is the reference's order (player 0
first, player 1 on the mutated state) without a loop over players.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .state import OvercookedState
from .tables import (DELIVERED, DISH, INTERACT, NEW_HELD, NEW_OBJECT, NEW_POT, NUM_POT_CODES, PLACED_ONION,
                     TOOK_DISH, TOOK_SOUP, LayoutTables, lookup)

_POT_CODES = NUM_POT_CODES + 1


@dataclass(frozen=True)
class RewardParams:
    """Sparse delivery reward and the shaped rewards of the paper's PPO config (rew_shaping_params 3/3/5)."""

    delivery: float = 20.0
    placement_in_pot: float = 3.0
    dish_pickup: float = 3.0
    soup_pickup: float = 5.0


def step(state: OvercookedState, actions: torch.Tensor, tables: LayoutTables,
         rewards: RewardParams = RewardParams()) -> tuple[torch.Tensor, torch.Tensor]:
    """Advance every game by one joint action [E, 2] (int64, already validated to be in 0..5).

    Returns (sparse, shaped) rewards per player, [E, 2] float32 each.
    """
    out, dish_useful = _interact(state, actions, tables)
    sparse = out[..., DELIVERED] * rewards.delivery
    shaped = (out[..., PLACED_ONION] * rewards.placement_in_pot + dish_useful * rewards.dish_pickup
              + out[..., TOOK_SOUP] * rewards.soup_pickup)
    _move(state, actions, tables)
    state.timestep += 1
    state.pots = lookup(tables.cook, state.pots)  # 3 onions start cooking by themselves; cooking pots tick up to 20
    return sparse.float(), shaped.float()


def _interact(state: OvercookedState, actions: torch.Tensor, tables: LayoutTables):
    node = state.pos * 4 + state.ori
    target = lookup(tables.front, node)  # faced cell [E, 2]
    terrain = lookup(tables.terrain, target) * (actions == INTERACT)  # floor (no effect) unless interacting
    counter_col = lookup(tables.counter_of_cell, target)
    obj = state.counters.gather(1, counter_col)
    pot_col = lookup(tables.pot_of_cell, target)
    pot = state.pots.gather(1, pot_col)
    base = (terrain * 4 + state.held) * 4
    out = lookup(tables.interaction, (base + obj) * _POT_CODES + pot)  # [E, 2, 7], both on the state before the step
    # Player 1 acts on what player 0 left: redo its lookup where both face the same cell.
    same = target[:, 0] == target[:, 1]
    obj1 = torch.where(same, out[:, 0, NEW_OBJECT], obj[:, 1])
    pot1 = torch.where(same, out[:, 0, NEW_POT], pot[:, 1])
    out[:, 1] = lookup(tables.interaction, (base[:, 1] + obj1) * _POT_CODES + pot1)

    # Dish pickup pays if no dish lies on a counter and fewer dishes are held than useful pots (pots from before the
    # interacts; counters and hands as they are when the player acts, so after player 0 for player 1).
    useful_pots = lookup(tables.useful_pot, state.pots).sum(1)
    dishes_on_counters = (state.counters == DISH).sum(1)
    after_p0 = dishes_on_counters + (out[:, 0, NEW_OBJECT] == DISH).long() - (obj[:, 0] == DISH).long()
    counter_dishes = torch.stack([dishes_on_counters, after_p0], 1)
    other_hand = torch.stack([state.held[:, 1], out[:, 0, NEW_HELD]], 1)  # the taker's own hand is empty
    dish_useful = (out[..., TOOK_DISH].bool() & (counter_dishes == 0)
                   & ((other_hand == DISH).long() < useful_pots[:, None]))

    state.held = out[..., NEW_HELD].contiguous()
    # On a shared cell player 1's result is the final one: write it for both, so the scatter has no conflict.
    final = torch.where(same[:, None, None], out[:, 1:], out)
    state.counters.scatter_(1, counter_col, final[..., NEW_OBJECT])
    state.pots.scatter_(1, pot_col, final[..., NEW_POT])
    return out, dish_useful


def _move(state: OvercookedState, actions: torch.Tensor, tables: LayoutTables) -> None:
    old = state.pos
    new = lookup(tables.move, old * 6 + actions)
    state.ori = lookup(tables.turn, state.ori * 6 + actions)
    # Same target cell, or a swap: both players go back (their orientations still turn).
    collide = (new[:, 0] == new[:, 1]) | ((new[:, 0] == old[:, 1]) & (new[:, 1] == old[:, 0]))
    state.pos = torch.where(collide[:, None], old, new)
