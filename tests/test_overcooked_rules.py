"""The tricky rules of the 2019 Overcooked, one transition at a time (spec §3, §4)."""
import torch

from envs.overcooked.conformance import state_from_records, state_records
from envs.overcooked.dynamics import step
from envs.overcooked.layouts import get_layout
from envs.overcooked.tables import LayoutTables

N, S, E, W, STAY, INTERACT = range(6)
SOUP = {"name": "soup", "onions": 3, "tomatoes": 0, "tick": 20, "ready": True}


def make(rows_or_name, players, pots=None, counters=(), timestep=0):
    """A one-game state: players as (x, y, orientation, held), pots as (onions, tick) in row-major order."""
    layout = get_layout(rows_or_name)
    tables = LayoutTables(layout)
    pot_cells = layout.pot_cells
    pots = pots or [(0, -1)] * len(pot_cells)
    record = {"timestep": timestep,
              "players": [{"pos": [x, y], "or": o, "held": h} for x, y, o, h in players],
              "pots": [{"pos": list(layout.xy(c)), "onions": n, "tick": t} for c, (n, t) in zip(pot_cells, pots)],
              "counters": [list(c) for c in counters]}
    return layout, tables, state_from_records([record], layout, tables)


def act(layout, tables, state, a0, a1):
    sparse, shaped = step(state, torch.tensor([[a0, a1]]), tables)
    return state_records(state, layout)[0], sparse[0].tolist(), shaped[0].tolist()


def players(rec):
    return [(p["pos"], p["or"], p["held"]) for p in rec["players"]]


# Collisions and swaps (cramped_room: floor (1,1) (2,1) (3,1) / (1,2) (2,2) (3,2)) ------------------------------

def test_same_target_cell_both_stay_and_turn():
    layout, tables, s = make("cramped_room", [(1, 1, N, None), (3, 1, N, None)])
    rec, _, _ = act(layout, tables, s, E, W)  # both into (2,1)
    assert players(rec) == [([1, 1], E, None), ([3, 1], W, None)]


def test_swap_is_blocked():
    layout, tables, s = make("cramped_room", [(1, 1, N, None), (2, 1, N, None)])
    rec, _, _ = act(layout, tables, s, E, W)
    assert players(rec) == [([1, 1], E, None), ([2, 1], W, None)]


def test_moving_into_a_player_who_stays_is_blocked():
    layout, tables, s = make("cramped_room", [(1, 1, N, None), (2, 1, N, None)])
    rec, _, _ = act(layout, tables, s, E, STAY)
    assert players(rec) == [([1, 1], E, None), ([2, 1], N, None)]


def test_following_is_allowed():
    layout, tables, s = make("cramped_room", [(1, 1, N, None), (2, 1, N, None)])
    rec, _, _ = act(layout, tables, s, E, E)
    assert players(rec) == [([2, 1], E, None), ([3, 1], E, None)]


def test_a_wall_turns_without_moving():
    layout, tables, s = make("cramped_room", [(1, 1, S, None), (3, 1, N, None)])
    rec, _, _ = act(layout, tables, s, W, N)  # (0,1) is an onion dispenser, (3,0) a counter
    assert players(rec) == [([1, 1], W, None), ([3, 1], N, None)]


# Simultaneous interacts: player 0 first, player 1 on the mutated state ----------------------------------------
SHARED_COUNTER = ["XPXXX", "O1X2D", "X   X", "XXSXX"]  # both players face the counter (2,1)


def test_player0_places_and_player1_picks_up_in_the_same_step():
    layout, tables, s = make(SHARED_COUNTER, [(1, 1, E, "onion"), (3, 1, W, None)])
    rec, _, _ = act(layout, tables, s, INTERACT, INTERACT)
    assert players(rec) == [([1, 1], E, None), ([3, 1], W, "onion")]
    assert rec["counters"] == []


def test_player1_cannot_pick_up_what_player0_has_not_placed():
    layout, tables, s = make(SHARED_COUNTER, [(1, 1, E, None), (3, 1, W, "dish")])
    rec, _, _ = act(layout, tables, s, INTERACT, INTERACT)
    assert players(rec) == [([1, 1], E, None), ([3, 1], W, None)]
    assert rec["counters"] == [[2, 1, "dish"]]


def test_player0_takes_the_counter_first():
    layout, tables, s = make(SHARED_COUNTER, [(1, 1, E, "onion"), (3, 1, W, "dish")])
    rec, _, _ = act(layout, tables, s, INTERACT, INTERACT)
    assert players(rec) == [([1, 1], E, None), ([3, 1], W, "dish")]
    assert rec["counters"] == [[2, 1, "onion"]]


def test_player1_cannot_add_to_the_pot_player0_just_filled():
    rows = ["XXXXX", "XP1 X", "X2  X", "XODSX"]  # both players face the pot (1,1)
    layout, tables, s = make(rows, [(2, 1, W, "onion"), (1, 2, N, "onion")], pots=[(2, -1)])
    rec, _, shaped = act(layout, tables, s, INTERACT, INTERACT)
    assert shaped == [3.0, 0.0]
    assert players(rec) == [([2, 1], W, None), ([1, 2], N, "onion")]
    assert (rec["pots"][0]["onions"], rec["pots"][0]["tick"], rec["pots"][0]["cooking"]) == (3, 1, True)


# Counters hold any object ---------------------------------------------------------------------------------------

def test_counters_hold_onions_dishes_and_soups():
    for held in ("onion", "dish", SOUP):
        layout, tables, s = make("cramped_room", [(1, 2, W, held), (3, 1, N, None)])
        rec, _, _ = act(layout, tables, s, INTERACT, STAY)
        assert rec["counters"] == [[0, 2, held]] and rec["players"][0]["held"] is None
        rec, _, _ = act(layout, tables, s, INTERACT, STAY)
        assert rec["counters"] == [] and rec["players"][0]["held"] == held


# Cooking timing: ready 20 steps after the third onion -------------------------------------------------------------

def test_soup_is_ready_twenty_steps_after_the_third_onion():
    layout, tables, s = make("cramped_room", [(2, 1, N, "onion"), (3, 1, N, None)], pots=[(2, -1)])
    rec, _, shaped = act(layout, tables, s, INTERACT, STAY)  # the 3rd onion, applied to s_t
    assert shaped == [3.0, 0.0]
    assert (rec["pots"][0]["tick"], rec["pots"][0]["cooking"], rec["pots"][0]["ready"]) == (1, True, False)
    ticks = [rec["pots"][0]["tick"]]
    s.held[0, 0] = 2  # player 0 now holds a dish; interacting on a cooking pot does nothing
    for _ in range(18):
        rec, _, shaped = act(layout, tables, s, INTERACT, STAY)
        assert shaped == [0.0, 0.0] and rec["players"][0]["held"] == "dish"
        ticks.append(rec["pots"][0]["tick"])
    rec, _, _ = act(layout, tables, s, STAY, STAY)  # s_{t+20}
    ticks.append(rec["pots"][0]["tick"])
    assert ticks == list(range(1, 21)) and rec["pots"][0]["ready"] and not rec["pots"][0]["cooking"]
    rec, _, _ = act(layout, tables, s, STAY, STAY)  # ready soups stay ready
    assert rec["pots"][0]["tick"] == 20
    rec, sparse, shaped = act(layout, tables, s, INTERACT, STAY)
    assert shaped == [5.0, 0.0] and rec["players"][0]["held"] == SOUP
    assert rec["pots"][0] == {"pos": [2, 0], "onions": 0, "tomatoes": 0, "tick": -1, "cooking": False, "ready": False}


def test_delivery_pays_twenty_to_the_server():
    layout, tables, s = make("cramped_room", [(1, 1, N, None), (3, 2, S, SOUP)])
    rec, sparse, shaped = act(layout, tables, s, STAY, INTERACT)
    assert sparse == [0.0, 20.0] and shaped == [0.0, 0.0] and rec["players"][1]["held"] is None


def test_an_onion_is_not_added_to_a_cooking_pot():
    layout, tables, s = make("cramped_room", [(2, 1, N, "onion"), (3, 1, N, None)], pots=[(3, 5)])
    rec, _, shaped = act(layout, tables, s, INTERACT, STAY)
    assert shaped == [0.0, 0.0] and rec["players"][0]["held"] == "onion" and rec["pots"][0]["tick"] == 6


# The dish-pickup shaping condition -------------------------------------------------------------------------------
SHARED_DISHES = ["XPXPX", "O1D2X", "X   X", "XXSXX"]  # both players face the dish dispenser (2,1); two pots


def dish_rewards(rows, players_, pots, counters=(), actions=(INTERACT, INTERACT)):
    layout, tables, s = make(rows, players_, pots=pots, counters=counters)
    _, _, shaped = act(layout, tables, s, *actions)
    return shaped


def test_dish_pickup_needs_a_useful_pot():
    me = [(1, 1, E, None), (3, 1, N, None)]
    assert dish_rewards(SHARED_DISHES, me, [(0, -1), (0, -1)]) == [0.0, 0.0]  # nothing in the pots
    for pot in [(1, -1), (2, -1), (3, 7), (3, 20)]:  # partially full, cooking, ready
        assert dish_rewards(SHARED_DISHES, me, [pot, (0, -1)]) == [3.0, 0.0]


def test_dish_pickup_counts_the_dishes_already_held():
    one_pot = [(3, 7), (0, -1)]
    assert dish_rewards(SHARED_DISHES, [(1, 1, E, None), (3, 1, N, "dish")], one_pot) == [0.0, 0.0]
    # same step: player 0 takes the one useful dish, player 1 then sees it in player 0's hand
    assert dish_rewards(SHARED_DISHES, [(1, 1, E, None), (3, 1, W, None)], one_pot) == [3.0, 0.0]
    assert dish_rewards(SHARED_DISHES, [(1, 1, E, None), (3, 1, W, None)], [(3, 7), (1, -1)]) == [3.0, 3.0]


def test_no_dish_pickup_reward_while_a_dish_lies_on_a_counter():
    assert dish_rewards(SHARED_DISHES, [(1, 1, E, None), (3, 1, N, None)], [(3, 7), (0, -1)],
                        counters=[(0, 2, "dish")]) == [0.0, 0.0]
    # a dish placed on a counter by player 0 in the same step counts against player 1
    rows = ["XPXPX", "O1X2D", "X   X", "XXSXX"]  # player 0 faces counter (2,1), player 1 the dispenser (4,1)
    assert dish_rewards(rows, [(1, 1, E, "dish"), (3, 1, E, None)], [(3, 7), (3, 9)]) == [0.0, 0.0]
    assert dish_rewards(rows, [(1, 1, E, "dish"), (3, 1, E, None)], [(3, 7), (3, 9)], actions=(STAY, INTERACT)) \
        == [0.0, 3.0]


def test_dish_pickup_uses_the_pots_from_before_the_interacts():
    rows = ["XXOXX", "P1X2D", "X   X", "XXSXX"]  # player 0 faces the pot (0,1), player 1 the dish dispenser
    # player 0 takes the only soup first; the pot still counts for player 1's dish
    assert dish_rewards(rows, [(1, 1, W, "dish"), (3, 1, E, None)], [(3, 20)]) == [5.0, 3.0]
