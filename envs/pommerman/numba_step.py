"""The Pommerman step compiled for the CPU: spec §3 P0-P10 and §4 as the reference's sequential loops, one game at
a time, many games in parallel threads.

``step_`` has exactly ``forward_model.step``'s semantics and leaves the state bit-identical to what that returns
(same bomb slots, creation numbers and flame grids), but it writes the new state into the given tensors. The
torch step stays the path for other devices; on CPU its hundreds of small whole-batch operations cost far more
than this loop over the handful of entities in each game.

Per game the loops follow the reference literally: agents in id order, bombs in creation order (ascending
``bomb_seq`` among the occupied slots), the P3 edge registry, the P4 and P6 fixed points with occupancy counters
that are never decremented, the queued P5 kicks and the P8 chain loop. Flames are the per-cell grids of
``state.py`` (newest and oldest observed life), updated as ``forward_model.step`` does. Games are independent and
every game's scratch is reset before use, so results do not depend on the number of threads.
"""
from __future__ import annotations

import numba
import numpy as np
import torch
from tensordict import TensorDict

from . import constants as C
from . import numba_threads  # noqa: F401  (the threading layer, set before the first parallel kernel runs)
from .forward_model import INCOMPLETE, TIE, WIN

# The dtypes the kernel is compiled for: those of state.empty_state.
STATE_DTYPES = {
    "board": torch.int8, "flame_max": torch.int8, "flame_min": torch.int8, "items": torch.int8,
    "agent_pos": torch.int64, "alive": torch.bool, "ammo": torch.int64, "blast": torch.int64,
    "can_kick": torch.bool,
    "bomb_pos": torch.int64, "bomb_life": torch.int16, "bomb_blast": torch.int16, "bomb_dir": torch.int16,
    "bomb_owner": torch.int16, "bomb_seq": torch.int16,
    "next_seq": torch.int64, "step_count": torch.int64,
}
_TRAILING = {"board": C.NUM_CELLS, "flame_max": C.NUM_CELLS, "flame_min": C.NUM_CELLS, "items": C.NUM_CELLS,
             "agent_pos": C.NUM_AGENTS, "alive": C.NUM_AGENTS, "ammo": C.NUM_AGENTS, "blast": C.NUM_AGENTS,
             "can_kick": C.NUM_AGENTS}
_BOMB_KEYS = ("bomb_pos", "bomb_life", "bomb_blast", "bomb_dir", "bomb_owner", "bomb_seq")

_NEIGHBOURS = C.NEIGHBOURS.numpy()  # [65, 6]: the cell each action leads to, OFF_BOARD past the edge
_WORDS = C.NUM_CELLS // 8  # a flame grid row read as 8 uint64 words: games without flames skip them at once
_GAMES_PER_TASK = 64  # games per parallel task: each task allocates its scratch once
# Starting numba's parallel workers costs ~0.2 ms a call, the time of ~1000 games' steps on one thread: smaller
# batches are stepped on the calling thread.
PARALLEL_FROM = 1024

_OFF, _RIGID, _WOOD, _PASSAGE, _BOMB, _FLAMES = C.OFF_BOARD, C.RIGID, C.WOOD, C.PASSAGE, C.BOMB, C.FLAMES
_EXTRA, _RANGE, _KICK = C.EXTRA_BOMB, C.INCR_RANGE, C.KICK
_FLAME_SHOWN = C.FLAME_LIFE_WHEN_CREATED + 1


@numba.njit(cache=True, nogil=True, inline="always")
def _blocks_roll(value) -> bool:
    """A rolling or kicked bomb cannot enter walls (the off-board cell reads Rigid) or power-ups."""
    return value == _RIGID or value == _WOOD or (value >= _EXTRA and value <= _KICK)


@numba.njit(cache=True, nogil=True, inline="always")
def _edge(a, b):
    """An id for the border between adjacent cells a and b, the same in both directions."""
    return min(a, b) * 2 + (1 if abs(a - b) == C.BOARD_SIZE else 0)


@numba.njit(cache=True, nogil=True)
def _step_games(lo, hi, board, fmax, fmin, fmax_words, fmin_words, items, apos, alive, ammo, blast, can_kick,
                bpos, blife, bblast, bdir, bowner, bseq, next_seq, step_count, act, max_steps,
                rewards, done, result, nb):
    """Games lo..hi-1, one after the other, with scratch allocated once."""
    K = bpos.shape[1]
    bd = np.empty(C.NUM_CELLS + 1, np.int8)  # the board, padded with the off-board cell
    occA = np.empty(C.NUM_CELLS + 1, np.int32)
    occB = np.empty(C.NUM_CELLS + 1, np.int32)
    des = np.empty(C.NUM_AGENTS, np.int64)
    was_alive = np.empty(C.NUM_AGENTS, np.bool_)
    bdes = np.empty(K, np.int64)
    order = np.empty(K, np.int64)  # occupied slots in creation order
    kicker = np.empty(K, np.int64)
    kicked_bomb = np.empty(C.NUM_AGENTS, np.int64)
    queue_j = np.empty((2, K), np.int64)
    queue_v = np.empty((2, K), np.int64)
    reg_key = np.empty(C.NUM_AGENTS + K, np.int64)
    reg_who = np.empty(C.NUM_AGENTS + K, np.int64)
    exploded = np.zeros(C.NUM_CELLS + 1, np.bool_)  # each game clears the cells it marked
    blasted = np.empty(C.NUM_CELLS + 1, np.int64)  # the marked cells, in marking order
    fire = np.empty(K, np.bool_)
    gone = np.empty(K, np.bool_)
    kept = np.empty(K, np.bool_)
    for e in range(lo, hi):
        for c in range(C.NUM_CELLS):
            bd[c] = board[e, c]
        bd[_OFF] = _RIGID

        # P0: flames tick; the oldest flame on a cell pops its hidden item, which shows only if no flame is left there.
        for w in range(_WORDS):
            if fmax_words[e, w] == 0 and fmin_words[e, w] == 0:
                continue
            for c in range(w * 8, w * 8 + 8):
                fx, fn = fmax[e, c], fmin[e, c]
                if fx == 0 and fn == 0:
                    continue
                pop = fn == 1
                revealed = 0
                if pop:
                    revealed = items[e, c]
                    items[e, c] = 0
                if fx == 1:
                    bd[c] = revealed if revealed > 0 else _PASSAGE
                nfx = max(fx - 1, 0)
                fmax[e, c] = nfx
                fmin[e, c] = nfx if pop else max(fn - 1, 0)
                if nfx > 0:
                    bd[c] = _FLAMES

        # P1: agent intents (alive agents in id order), bomb laying into the first free slot.
        laid = 0
        for i in range(C.NUM_AGENTS):
            was_alive[i] = alive[e, i]
            des[i] = apos[e, i]
        for i in range(C.NUM_AGENTS):
            if not was_alive[i]:
                continue
            p = apos[e, i]
            a = act[e, i]
            if a == C.BOMB_ACTION:
                on_bomb = False
                for j in range(K):
                    if blife[e, j] > 0 and bpos[e, j] == p:
                        on_bomb = True
                if not on_bomb and ammo[e, i] > 0:
                    for j in range(K):
                        if blife[e, j] == 0:
                            bpos[e, j] = p
                            blife[e, j] = C.BOMB_LIFE_WHEN_LAID
                            bblast[e, j] = blast[e, i]
                            bdir[e, j] = 0
                            bowner[e, j] = i
                            bseq[e, j] = next_seq[e] + laid
                            break
                    ammo[e, i] -= 1
                    laid += 1
            elif a >= C.UP and a <= C.RIGHT:
                t = nb[p, a]
                if bd[t] != _RIGID and bd[t] != _WOOD:
                    des[i] = t
            bd[p] = _PASSAGE
        next_seq[e] += laid

        # Bombs in creation order.
        n = 0
        for j in range(K):
            if blife[e, j] > 0:
                k = n
                while k > 0 and bseq[e, order[k - 1]] > bseq[e, j]:
                    order[k] = order[k - 1]
                    k -= 1
                order[k] = j
                n += 1

        # P2: bomb intents; a rolling bomb stops at walls, the edge and power-ups, and rolls into flames.
        for q in range(n):
            j = order[q]
            p = bpos[e, j]
            bdes[j] = p
            bd[p] = _PASSAGE
            if bdir[e, j] > 0:
                t = nb[p, bdir[e, j]]
                if not _blocks_roll(bd[t]):
                    bdes[j] = t

        # P3: crossings. reg_who is agent i as i, bomb j as NUM_AGENTS + j.
        n_reg = 0
        for i in range(C.NUM_AGENTS):
            if des[i] == apos[e, i]:
                continue
            key = _edge(apos[e, i], des[i])
            holder = -1
            for r in range(n_reg):
                if reg_key[r] == key:
                    holder = reg_who[r]
            if holder >= 0:
                des[i] = apos[e, i]
                des[holder] = apos[e, holder]
            else:
                reg_key[n_reg] = key
                reg_who[n_reg] = i
                n_reg += 1
        for q in range(n):
            j = order[q]
            if bdes[j] == bpos[e, j]:
                continue
            key = _edge(bpos[e, j], bdes[j])
            holder = -1
            for r in range(n_reg):
                if reg_key[r] == key:
                    holder = reg_who[r]
            if holder >= 0:
                bdes[j] = bpos[e, j]
                if holder >= C.NUM_AGENTS:
                    h = holder - C.NUM_AGENTS
                    bdes[h] = bpos[e, h]
            else:
                reg_key[n_reg] = key
                reg_who[n_reg] = C.NUM_AGENTS + j
                n_reg += 1

        # P4: same-target fixed point; counters are never decremented.
        occA[:] = 0
        occB[:] = 0
        for i in range(C.NUM_AGENTS):
            if was_alive[i]:
                occA[des[i]] += 1
        for q in range(n):
            occB[bdes[order[q]]] += 1
        change = True
        while change:
            change = False
            for i in range(C.NUM_AGENTS):
                if was_alive[i] and des[i] != apos[e, i] and (occA[des[i]] > 1 or occB[des[i]] > 1):
                    des[i] = apos[e, i]
                    occA[des[i]] += 1
                    change = True
            for q in range(n):
                j = order[q]
                if bdes[j] != bpos[e, j] and (occB[bdes[j]] > 1 or occA[bdes[j]] > 1):
                    bdes[j] = bpos[e, j]
                    occB[bdes[j]] += 1
                    change = True

        # P5: agent-bomb contacts and kicks; updates are queued (bombs first in queue_*[0], agents in queue_*[1]).
        for j in range(K):
            kicker[j] = -1
        for i in range(C.NUM_AGENTS):
            kicked_bomb[i] = -1
        nq_bomb = 0
        nq_agent = 0
        for q in range(n):
            j = order[q]
            c = bdes[j]
            if occA[c] == 0:
                continue
            i = -1
            for a in range(C.NUM_AGENTS):
                if was_alive[a] and des[a] == c and i < 0:
                    i = a
            if i < 0:
                continue
            if des[i] == apos[e, i]:
                if c != bpos[e, j]:
                    queue_j[0, nq_bomb] = j
                    queue_v[0, nq_bomb] = bpos[e, j]
                    nq_bomb += 1
                continue
            t = nb[c, act[e, i]]
            if can_kick[e, i] and occA[t] == 0 and occB[t] == 0 and not _blocks_roll(bd[t]):
                occB[c] = 0
                queue_j[0, nq_bomb] = j
                queue_v[0, nq_bomb] = t
                nq_bomb += 1
                kicker[j] = i
                kicked_bomb[i] = j
                bdir[e, j] = act[e, i]
            else:
                queue_j[0, nq_bomb] = j
                queue_v[0, nq_bomb] = bpos[e, j]
                nq_bomb += 1
                queue_j[1, nq_agent] = i
                queue_v[1, nq_agent] = apos[e, i]
                nq_agent += 1
        for q in range(nq_bomb):
            bdes[queue_j[0, q]] = queue_v[0, q]
            occB[queue_v[0, q]] += 1
        for q in range(nq_agent):
            des[queue_j[1, q]] = queue_v[1, q]
            occA[queue_v[1, q]] += 1

        # P6: late collisions, only if P5 queued anything; a reverted kick takes its partner back with it.
        change = nq_bomb + nq_agent > 0
        while change:
            change = False
            for i in range(C.NUM_AGENTS):
                if was_alive[i] and des[i] != apos[e, i] and (occA[des[i]] > 1 or occB[des[i]] != 0):
                    des[i] = apos[e, i]
                    occA[des[i]] += 1
                    j = kicked_bomb[i]
                    if j >= 0:
                        bdes[j] = bpos[e, j]
                        occB[bdes[j]] += 1
                        kicker[j] = -1
                        kicked_bomb[i] = -1
                    change = True
            for q in range(n):
                j = order[q]
                if bdes[j] == bpos[e, j] and kicker[j] < 0:
                    continue
                if occB[bdes[j]] > 1 or occA[bdes[j]] != 0:
                    bdes[j] = bpos[e, j]
                    occB[bdes[j]] += 1
                    i = kicker[j]
                    if i >= 0:
                        des[i] = apos[e, i]
                        occA[des[i]] += 1
                        kicked_bomb[i] = -1
                        kicker[j] = -1
                    change = True

        # P7: apply moves; a bomb that did not move and was not kicked stops; agents pick up power-ups.
        for q in range(n):
            j = order[q]
            if bdes[j] == bpos[e, j] and kicker[j] < 0:
                bdir[e, j] = 0
            else:
                bpos[e, j] = bdes[j]
        for i in range(C.NUM_AGENTS):
            if was_alive[i] and des[i] != apos[e, i]:
                apos[e, i] = des[i]
                found = bd[des[i]]
                if found == _EXTRA:
                    ammo[e, i] = min(ammo[e, i] + 1, C.AMMO_CAP)
                elif found == _RANGE:
                    blast[e, i] = min(blast[e, i] + 1, C.BLAST_CAP)
                elif found == _KICK:
                    can_kick[e, i] = True

        # P8: fuses and chained explosions; each exploding bomb returns one ammo to its bomber, dead or alive.
        n_blasted = 0
        kept[:] = False
        burning = False
        for q in range(n):
            j = order[q]
            blife[e, j] -= 1
            fire[q] = blife[e, j] == 0 or bd[bpos[e, j]] == _FLAMES
            gone[q] = False
            burning = burning or fire[q]
        while burning:
            burning = False
            for q in range(n):
                if not fire[q] or gone[q]:
                    continue
                j = order[q]
                owner = bowner[e, j]
                ammo[e, owner] = min(ammo[e, owner] + 1, C.AMMO_CAP)
                centre = bpos[e, j]
                if not exploded[centre]:
                    exploded[centre] = True
                    blasted[n_blasted] = centre
                    n_blasted += 1
                for d in range(C.UP, C.RIGHT + 1):
                    cur = centre
                    for _ in range(bblast[e, j] - 1):
                        cur = nb[cur, d]
                        if bd[cur] == _RIGID:
                            break
                        if not exploded[cur]:
                            exploded[cur] = True
                            blasted[n_blasted] = cur
                            n_blasted += 1
                        if bd[cur] == _WOOD:
                            break
                gone[q] = True
            for q in range(n):
                if not gone[q] and exploded[bpos[e, order[q]]]:
                    fire[q] = True
                    burning = True

        # P9: redraw the remaining bombs, empty the slots of the others, add the new flames (a second flame on a cell
        # keeps the older one's pop time).
        for q in range(n):
            j = order[q]
            if not gone[q]:
                bd[bpos[e, j]] = _BOMB
                kept[j] = True
        for j in range(K):
            if not kept[j]:
                bpos[e, j] = _OFF
                blife[e, j] = 0
                bblast[e, j] = 0
                bdir[e, j] = 0
                bowner[e, j] = 0
                bseq[e, j] = 0
        for q in range(n_blasted):
            c = blasted[q]
            exploded[c] = False  # clean for the next game
            if fmax[e, c] == 0:
                fmin[e, c] = _FLAME_SHOWN
            fmax[e, c] = _FLAME_SHOWN
        for w in range(_WORDS):
            if fmax_words[e, w] != 0:
                for c in range(w * 8, w * 8 + 8):
                    if fmax[e, c] > 0:
                        bd[c] = _FLAMES

        # P10: agents on flames die; survivors are drawn.
        n_alive = 0
        for i in range(C.NUM_AGENTS):
            if not was_alive[i]:
                continue
            if bd[apos[e, i]] == _FLAMES:
                alive[e, i] = False
            else:
                bd[apos[e, i]] = C.AGENT0 + i
                n_alive += 1
        for c in range(C.NUM_CELLS):
            board[e, c] = bd[c]

        # §4: done, rewards, result.
        step_count[e] += 1
        timeout = step_count[e] >= max_steps
        done[e] = timeout or n_alive <= 1
        for i in range(C.NUM_AGENTS):
            if n_alive == 1:
                rewards[e, i] = 1 if alive[e, i] else -1
            else:
                rewards[e, i] = -1 if timeout else 0
        if n_alive == 1:
            result[e] = WIN
        elif n_alive == 0 or timeout:
            result[e] = TIE
        else:
            result[e] = INCOMPLETE


@numba.njit(parallel=True, cache=True, nogil=True)
def _step_all(board, fmax, fmin, fmax_words, fmin_words, items, apos, alive, ammo, blast, can_kick,
              bpos, blife, bblast, bdir, bowner, bseq, next_seq, step_count, act, max_steps,
              rewards, done, result, nb):
    E = board.shape[0]
    tasks = (E + _GAMES_PER_TASK - 1) // _GAMES_PER_TASK
    for task in numba.prange(tasks):
        _step_games(task * _GAMES_PER_TASK, min(E, (task + 1) * _GAMES_PER_TASK),
                    board, fmax, fmin, fmax_words, fmin_words, items, apos, alive, ammo, blast, can_kick,
                    bpos, blife, bblast, bdir, bowner, bseq, next_seq, step_count, act, max_steps,
                    rewards, done, result, nb)


def _check(state: TensorDict, actions: torch.Tensor) -> None:
    if not isinstance(state, TensorDict) or len(state.batch_size) != 1:
        what = f"batch {list(state.batch_size)}" if isinstance(state, TensorDict) else type(state).__name__
        raise TypeError(f"state must be a TensorDict of batch [E] (state.empty_state's layout), got {what}")
    E = state.batch_size[0]
    missing = sorted(set(STATE_DTYPES) - set(state.keys()))
    if missing:
        raise KeyError(f"state lacks {missing}; its layout is state.empty_state's")
    slots = state.get("bomb_pos").shape[-1]
    for key, dtype in STATE_DTYPES.items():
        value = state.get(key)
        if value.device.type != "cpu":
            raise ValueError(f"state[{key!r}] is on {value.device}; numba_step.step_ runs on CPU tensors only "
                             "(use forward_model.step on other devices)")
        if value.dtype != dtype:
            raise TypeError(f"state[{key!r}] has dtype {value.dtype}; the compiled step takes {dtype}")
        want = (E, _TRAILING[key]) if key in _TRAILING else (E, slots) if key in _BOMB_KEYS else (E,)
        if tuple(value.shape) != want:
            raise ValueError(f"state[{key!r}] has shape {tuple(value.shape)}; expected {want}")
        if not value.is_contiguous():  # the kernel writes through plain row-major views, one game per row
            raise ValueError(f"state[{key!r}] is not contiguous (strides {value.stride()}); pass state.contiguous()")
    if not isinstance(actions, torch.Tensor) or actions.device.type != "cpu" or actions.dtype != torch.int64:
        what = f"{actions.dtype} on {actions.device}" if isinstance(actions, torch.Tensor) else type(actions).__name__
        raise TypeError(f"actions must be an int64 CPU tensor, got {what}")
    if tuple(actions.shape) != (E, C.NUM_AGENTS):
        raise ValueError(f"actions has shape {tuple(actions.shape)}; expected {(E, C.NUM_AGENTS)}")


def step_(state: TensorDict, actions: torch.Tensor, max_steps: int = C.MAX_STEPS):
    """Advance every game of ``state`` (CPU tensors, state.empty_state's layout) by one step, in place.

    ``actions`` [E,2] int64 must hold valid actions (0..5; the env checks them). Returns (rewards [E,2] int64,
    done [E] bool, result [E] int64 of INCOMPLETE/WIN/TIE), as forward_model.step does.
    """
    _check(state, actions)
    if not (isinstance(max_steps, int) and max_steps >= 1):
        raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
    E = state.batch_size[0]
    rewards = torch.empty(E, C.NUM_AGENTS, dtype=torch.int64)
    done = torch.empty(E, dtype=torch.bool)
    result = torch.empty(E, dtype=torch.int64)
    arrays = [state.get(key).numpy() for key in STATE_DTYPES]  # views: the kernel writes into the state
    flame_words = [grid.view(np.uint64) for grid in arrays[1:3]]  # the same memory, 8 cells a word
    args = (*arrays[:3], *flame_words, *arrays[3:], actions.contiguous().numpy(), max_steps,
            rewards.numpy(), done.numpy(), result.numpy(), _NEIGHBOURS)
    if E < PARALLEL_FROM:
        _step_games(0, E, *args)
    else:
        _step_all(*args)
    return rewards, done, result
