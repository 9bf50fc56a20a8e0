"""One batched step of the Pommerman forward model: spec §3 P0-P10 and §4, for E games at once.

The reference resolves movement with sequential loops over agents (id order) and bombs (creation order). Every
revert there only ever raises an occupancy counter, and every revert test is monotone in those counters, so each
loop reaches the least fixed point of a monotone map whatever the order; the step below computes the same fixed
points with whole-batch (Jacobi) sweeps. The P5 kick loop is order-free too: its one in-loop write (the bomb
counter of a kicked bomb's cell) can only matter to a later kick aimed at that cell, which the kicker's own
occupancy already forbids.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict

from . import constants as C

TRASH = C.NUM_CELLS + 1  # scatter target for entities that must not touch the board (dead agents, empty slots)
_NO_EDGE = 2 * C.NUM_CELLS  # edge id of an entity that is not moving

INCOMPLETE, WIN, TIE = 0, 1, 2
RESULT_NAMES = ("Incomplete", "Win", "Tie")


def _padded(board: torch.Tensor) -> torch.Tensor:
    """[E,64] -> [E,66]: cell 64 is Rigid (off the board), cell 65 is scratch."""
    E = board.shape[0]
    return torch.cat([board, board.new_full((E, 1), C.RIGID), board.new_zeros((E, 1))], 1)


def _blocks_roll(value: torch.Tensor) -> torch.Tensor:
    """Cells a rolling or kicked bomb cannot enter: walls (and the off-board cell) and power-ups."""
    return (value == C.RIGID) | (value == C.WOOD) | ((value >= C.EXTRA_BOMB) & (value <= C.KICK))


def _edge(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """An id for the border between adjacent cells a and b, the same in both directions."""
    return torch.minimum(a, b) * 2 + ((a - b).abs() == C.BOARD_SIZE).long()


_COUNT = torch.int8  # occupancy and edge counters stay far below 127 (at most 14 entities, 4 bumps each)


def _sel(cond: torch.Tensor, a, b) -> torch.Tensor:
    """torch.where(cond, a, b), by arithmetic on 8/16-bit tensors and logic on bool ones: on CPU torch.where
    costs ten to thirty times more than these narrow passes."""
    ref = b if isinstance(b, torch.Tensor) else a
    if ref.dtype == torch.bool:
        return (cond & a) | (~cond & b)
    if ref.dtype in (torch.int8, torch.int16):
        if isinstance(a, torch.Tensor) and a.dtype != ref.dtype:
            a = a.to(ref.dtype)
        return b + cond.to(ref.dtype) * (a - b)
    return torch.where(cond, a, b)


def _count(index: torch.Tensor, mask: torch.Tensor, size: int) -> torch.Tensor:
    """Per-row histogram of ``index`` where ``mask`` (the last bin, size - 1, collects the rest)."""
    counts = torch.zeros(index.shape[0], size, dtype=_COUNT, device=index.device)
    return counts.scatter_add_(1, _sel(mask, index.long(), size - 1), torch.ones(index.shape, dtype=_COUNT,
                                                                                 device=index.device))


def _bump(counts: torch.Tensor, index: torch.Tensor, mask: torch.Tensor) -> None:
    """counts[index] += 1 where mask, in place."""
    counts.scatter_add_(1, _sel(mask, index, TRASH), torch.ones(index.shape, dtype=_COUNT, device=index.device))


def _next_cell(nb_flat: torch.Tensor, cell: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """NEIGHBOURS[cell, action] through one flat lookup (two-tensor advanced indexing is slow)."""
    return nb_flat[cell * C.NUM_ACTIONS + action]


def step(state: TensorDict, actions: torch.Tensor, max_steps: int = C.MAX_STEPS):
    """Advance every game by one step. Returns (next_state, rewards [E,2] long, done [E] bool, result [E] long)."""
    dev = actions.device
    E = state.batch_size[0]
    NB, rays = C.tables(str(dev))
    act = actions
    cells = C.NUM_CELLS + 2

    board = _padded(state["board"])
    items = state["items"].clone()
    fmax, fmin = state["flame_max"], state["flame_min"]

    # P0: flames tick; the oldest flame on a cell pops its hidden item, which shows only if no flame is left there.
    pop = fmin == 1
    revealed = _sel(pop, items, 0)
    items = _sel(pop, 0, items)
    gone = fmax == 1
    inner = board[:, :C.NUM_CELLS]
    inner = _sel(gone, _sel(revealed > 0, revealed, C.PASSAGE), inner)
    fmax = (fmax - 1).clamp_min(0)
    fmin = _sel(pop, fmax, (fmin - 1).clamp_min(0))
    board[:, :C.NUM_CELLS] = _sel(fmax > 0, C.FLAMES, inner)

    # P1: agent intents and bomb laying.
    pos, alive = state["agent_pos"], state["alive"]
    ammo, blast, can_kick = state["ammo"], state["blast"], state["can_kick"]
    bpos, blife, bblast = state["bomb_pos"], state["bomb_life"], state["bomb_blast"]
    bdir, bowner, bseq = state["bomb_dir"], state["bomb_owner"], state["bomb_seq"]
    next_seq = state["next_seq"]
    valid = blife > 0

    on_bomb = ((bpos[:, :, None] == pos[:, None, :]) & valid[:, :, None]).any(1)
    lay = alive & (act == C.BOMB_ACTION) & ~on_bomb & (ammo > 0)
    free = ~valid
    rank = free.long().cumsum(1) - 1
    lay0, lay1 = lay[:, :1], lay[:, 1:]
    slot0 = free & (rank == 0) & lay0
    slot1 = free & (rank == lay0.long()) & lay1
    new = slot0 | slot1
    bpos = _sel(slot0, pos[:, :1], _sel(slot1, pos[:, 1:], bpos))
    blife = _sel(new, C.BOMB_LIFE_WHEN_LAID, blife)
    bblast = _sel(slot0, blast[:, :1], _sel(slot1, blast[:, 1:], bblast))
    bdir = _sel(new, 0, bdir)
    bowner = _sel(slot0, 0, _sel(slot1, 1, bowner))
    seq = next_seq[:, None]
    bseq = _sel(slot0, seq, _sel(slot1, seq + lay0.long(), bseq))
    next_seq = next_seq + lay.long().sum(1)
    ammo = ammo - lay.long()
    valid = valid | new

    target = _next_cell(NB, pos, act)
    tval = board.gather(1, target)
    moves = alive & (act >= C.UP) & (act <= C.RIGHT) & (tval != C.RIGID) & (tval != C.WOOD)
    des = _sel(moves, target, pos)
    board.scatter_(1, _sel(alive, pos, TRASH), C.PASSAGE)

    # P2: bomb intents.
    board.scatter_(1, _sel(valid, bpos, TRASH), C.PASSAGE)
    btarget = _next_cell(NB, bpos, bdir)
    rolls = valid & (bdir > 0) & ~_blocks_roll(board.gather(1, btarget))
    bdes = _sel(rolls, btarget, bpos)

    # P3: crossings. Agents swapping both stay; a bomb on a border used by any mover, agent or bomb, stays.
    amov, bmov = des != pos, bdes != bpos
    aedge = _sel(amov, _edge(pos, des), _NO_EDGE)
    bedge = _sel(bmov, _edge(bpos, bdes), _NO_EDGE)
    swap = amov.all(1, keepdim=True) & (aedge[:, :1] == aedge[:, 1:])
    des = _sel(swap, pos, des)
    edges = _NO_EDGE + 1
    agent_edges = _count(aedge, amov, edges)
    bomb_edges = _count(bedge, bmov, edges)
    crossed = bmov & ((agent_edges.gather(1, bedge) > 0) | (bomb_edges.gather(1, bedge) > 1))
    bdes = _sel(crossed, bpos, bdes)

    # P4: same-target fixed point; counters are never decremented.
    occA = _count(des, alive, cells)
    occB = _count(bdes, valid, cells)
    for _ in range(C.NUM_AGENTS + bpos.shape[1] + 1):
        ra = (des != pos) & ((occA.gather(1, des) > 1) | (occB.gather(1, des) > 1))
        rb = (bdes != bpos) & ((occB.gather(1, bdes) > 1) | (occA.gather(1, bdes) > 1))
        if not (ra.any() or rb.any()):
            break
        des = _sel(ra, pos, des)
        _bump(occA, pos, ra)
        bdes = _sel(rb, bpos, bdes)
        _bump(occB, bpos, rb)

    # P5: agent-bomb contacts and kicks, queued and applied after the loop.
    meets = valid[:, :, None] & alive[:, None, :] & (bdes[:, :, None] == des[:, None, :])
    has_agent = meets.any(2)
    who = meets.long().argmax(2)
    who_moves = des.gather(1, who) != pos.gather(1, who)
    who_kicks = can_kick.gather(1, who)
    who_act = act.gather(1, who)
    kick_t = _next_cell(NB, bdes, who_act)
    kick_ok = ((occA.gather(1, kick_t) == 0) & (occB.gather(1, kick_t) == 0)
               & ~_blocks_roll(board.gather(1, kick_t)))
    pushes = has_agent & who_moves
    kicked = pushes & who_kicks & kick_ok
    agent_back = pushes & ~kicked
    bomb_back = agent_back | (has_agent & ~who_moves & (bdes != bpos))
    queued = (kicked | bomb_back).any(1)
    occB.scatter_(1, _sel(kicked, bdes, TRASH), 0)
    bdes = _sel(kicked, kick_t, _sel(bomb_back, bpos, bdes))
    _bump(occB, bdes, kicked | bomb_back)
    ra = _count(who, agent_back, 3)[:, :2] > 0
    des = _sel(ra, pos, des)
    _bump(occA, pos, ra)

    # P6: late collisions, only where P5 queued anything; a reverted kick takes its partner back with it.
    gate = queued[:, None]
    for _ in range(C.NUM_AGENTS + bpos.shape[1] + 1):
        ra = gate & (des != pos) & ((occA.gather(1, des) > 1) | (occB.gather(1, des) != 0))
        rb = gate & ((bdes != bpos) | kicked) & ((occB.gather(1, bdes) > 1) | (occA.gather(1, bdes) != 0))
        rb = rb | (kicked & ra.gather(1, who))
        ra = ra | (_count(who, kicked & rb, 3)[:, :2] > 0)
        if not (ra.any() or rb.any()):
            break
        des = _sel(ra, pos, des)
        _bump(occA, pos, ra)
        bdes = _sel(rb, bpos, bdes)
        _bump(occB, bpos, rb)
        kicked = kicked & ~rb

    # P7: apply moves; a bomb that did not move and was not kicked stops; agents pick up power-ups.
    bdir = _sel((bdes == bpos) & ~kicked, 0, _sel(kicked, who_act, bdir))
    bpos = bdes
    moved = des != pos
    pos = des
    found = _sel(moved, board.gather(1, pos), C.PASSAGE)
    ammo = _sel(found == C.EXTRA_BOMB, (ammo + 1).clamp_max(C.AMMO_CAP), ammo)
    blast = _sel(found == C.INCR_RANGE, (blast + 1).clamp_max(C.BLAST_CAP), blast)
    can_kick = can_kick | (found == C.KICK)

    # P8: fuses and chained explosions; each exploding bomb returns one ammo to its bomber, dead or alive.
    blife = _sel(valid, blife - 1, 0)
    fire = valid & ((blife == 0) | (board.gather(1, bpos) == C.FLAMES))
    remaining = valid & ~fire
    exploded = torch.zeros(E, cells, dtype=torch.bool, device=dev)
    reach = torch.arange(1, C.BOARD_SIZE, device=dev)
    while fire.any():
        returned = _count(bowner, fire, 3)[:, :2].long()
        ammo = _sel(returned > 0, (ammo + returned).clamp_max(C.AMMO_CAP), ammo)
        env_i, slot_j = fire.nonzero(as_tuple=True)
        centre = bpos[env_i, slot_j]
        ray = rays[centre]  # [N,4,7]
        seen = board[env_i[:, None, None], ray]
        rigid = (seen == C.RIGID).long().cumsum(-1) > 0
        wood = (seen == C.WOOD).long().cumsum(-1)
        wood_before = torch.cat([torch.zeros_like(wood[..., :1]), wood[..., :-1]], -1) > 0
        marked = (reach <= (bblast[env_i, slot_j] - 1)[:, None, None]) & ~rigid & ~wood_before
        exploded[env_i, centre] = True
        exploded[env_i[:, None, None].expand_as(ray), _sel(marked, ray, TRASH)] = True
        fire = remaining & exploded.gather(1, bpos)
        remaining = remaining & ~fire

    # P9: redraw bombs, then add the new flames (a second flame on a cell keeps the older one's pop time).
    board.scatter_(1, _sel(remaining, bpos, TRASH), C.BOMB)
    blast_cells = exploded[:, :C.NUM_CELLS]
    shown = C.FLAME_LIFE_WHEN_CREATED + 1
    fmin = _sel(blast_cells & (fmax == 0), shown, fmin)
    fmax = _sel(blast_cells, shown, fmax)
    board[:, :C.NUM_CELLS] = _sel(fmax > 0, C.FLAMES, board[:, :C.NUM_CELLS])

    # P10: agents on flames die; survivors are drawn.
    dies = alive & (board.gather(1, pos) == C.FLAMES)
    alive = alive & ~dies
    agent_values = torch.tensor([C.AGENT0, C.AGENT1], dtype=board.dtype, device=dev).expand(E, 2)
    board.scatter_(1, _sel(alive, pos, TRASH), agent_values)

    step_count = state["step_count"] + 1
    n_alive = alive.long().sum(1)
    timeout = step_count >= max_steps
    done = timeout | (n_alive <= 1)
    win = n_alive == 1
    rewards = torch.where(win[:, None], torch.where(alive, 1, -1), torch.where(timeout[:, None], -1, 0).expand(E, 2))
    result = torch.where(win, WIN, torch.where((n_alive == 0) | timeout, TIE, INCOMPLETE))

    empty = ~remaining
    next_state = TensorDict(
        board=board[:, :C.NUM_CELLS], flame_max=fmax, flame_min=fmin, items=items,
        agent_pos=pos, alive=alive, ammo=ammo, blast=blast, can_kick=can_kick,
        bomb_pos=_sel(empty, C.OFF_BOARD, bpos), bomb_life=_sel(empty, 0, blife),
        bomb_blast=_sel(empty, 0, bblast), bomb_dir=_sel(empty, 0, bdir),
        bomb_owner=_sel(empty, 0, bowner), bomb_seq=_sel(empty, 0, bseq),
        next_seq=next_seq, step_count=step_count,
        batch_size=state.batch_size, device=state.device,
    )
    return next_state, rewards, done, result
