"""One batched Overcooked transition with the 2019 pot rule (spec §3, §4), in place on an OvercookedState."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .layouts import COUNTER, DISH_DISPENSER, ONION_DISPENSER, POT, SERVING
from .state import OvercookedState
from .tables import COOK_TIME, DISH, INTERACT, NOTHING, ONION, SOUP, SOUP_ONIONS, LayoutTables


@dataclass(frozen=True)
class RewardParams:
    """Sparse delivery reward and the shaped rewards of the paper's PPO config (rew_shaping_params 3/3/5)."""

    delivery: float = 20.0
    placement_in_pot: float = 3.0
    dish_pickup: float = 3.0
    soup_pickup: float = 5.0


def step(state: OvercookedState, actions: torch.Tensor, tables: LayoutTables,
         rewards: RewardParams = RewardParams()) -> tuple[torch.Tensor, torch.Tensor]:
    """Advance every game by one joint action [E, 2]; returns (sparse, shaped) rewards per player [E, 2].

    Actions must already be validated (int64 in 0..5).
    """
    E = actions.shape[0]
    sparse = torch.zeros(E, 2, device=actions.device)
    shaped = torch.zeros(E, 2, device=actions.device)
    # Pot classification once, before any interact (used by the dish-pickup condition): ready + cooking + 1..2 idle.
    useful_pots = ((state.pot_tick >= 0) | ((state.pot_onions > 0) & (state.pot_onions < SOUP_ONIONS))).sum(1)
    interacting = actions == INTERACT
    if bool(interacting.any()):
        for i in (0, 1):  # player 0 first, then player 1 on the mutated state
            _interact(state, i, interacting[:, i], tables, useful_pots, rewards, sparse, shaped)
    _move(state, actions, tables)
    # Environment effects: time, then automatic cooking at 3 onions and ticking up to the cook time.
    state.timestep += 1
    tick = state.pot_tick
    tick.masked_fill_((state.pot_onions >= SOUP_ONIONS) & (tick < 0), 0)
    tick += ((tick >= 0) & (tick < COOK_TIME)).long()
    return sparse, shaped


def _interact(state, i, active, tables, useful_pots, rewards, sparse, shaped):
    target = tables.front[state.pos[:, i], state.ori[:, i]]  # the faced cell [E]
    terrain = torch.where(active, tables.terrain[target], -1)
    held = state.held[:, i].clone()  # a copy: the hand is overwritten below
    empty_handed = held == NOTHING
    on_counter = state.objects.gather(1, target[:, None]).squeeze(1)
    at_counter = terrain == COUNTER
    place = at_counter & ~empty_handed & (on_counter == NOTHING)
    pick = at_counter & empty_handed & (on_counter != NOTHING)
    take_onion = (terrain == ONION_DISPENSER) & empty_handed
    take_dish = (terrain == DISH_DISPENSER) & empty_handed
    # Dish pickup pays only if no dish lies on a counter and fewer dishes are held than useful pots.
    dish_useful = (take_dish & ~(state.objects == DISH).any(1)
                   & ((state.held == DISH).sum(1) < useful_pots))
    pot = tables.pot_of_cell[target].clamp(min=0)[:, None]
    onions = state.pot_onions.gather(1, pot).squeeze(1)
    tick = state.pot_tick.gather(1, pot).squeeze(1)
    at_pot = terrain == POT
    take_soup = at_pot & (held == DISH) & (tick >= COOK_TIME)
    add_onion = at_pot & (held == ONION) & (tick < 0) & (onions < SOUP_ONIONS)
    deliver = (terrain == SERVING) & (held == SOUP)

    new_held = torch.where(place | add_onion | deliver, NOTHING, held)
    new_held = torch.where(pick, on_counter, new_held)
    new_held = torch.where(take_onion, ONION, new_held)
    new_held = torch.where(take_dish, DISH, new_held)
    new_held = torch.where(take_soup, SOUP, new_held)
    state.held[:, i] = new_held
    new_on_counter = torch.where(place, held, torch.where(pick, NOTHING, on_counter))
    state.objects.scatter_(1, target[:, None], new_on_counter[:, None])
    state.pot_onions.scatter_(1, pot, torch.where(take_soup, 0, onions + add_onion.long())[:, None])
    state.pot_tick.scatter_(1, pot, torch.where(take_soup, -1, tick)[:, None])
    sparse[:, i] = deliver * rewards.delivery
    shaped[:, i] = (add_onion * rewards.placement_in_pot + dish_useful * rewards.dish_pickup
                    + take_soup * rewards.soup_pickup)


def _move(state, actions, tables):
    old = state.pos
    new = tables.move[old, actions]
    state.ori = tables.turn[state.ori, actions]
    # Same target cell, or a swap: both players go back (their orientations still turn).
    collide = (new[:, 0] == new[:, 1]) | ((new[:, 0] == old[:, 1]) & (new[:, 1] == old[:, 0]))
    state.pos = torch.where(collide[:, None], old, new)
