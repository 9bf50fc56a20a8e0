"""The observations and critic state of ``observations.py``, byte for byte, written by one compiled pass per game.

On CPU the torch version spends most of its time in narrow element-wise passes over [E,64] planes (the eight
board comparisons alone take ~1.6 ms at 4096 games); here each game's 905 + 2 x 900 bytes are written in one
loop, games spread over numba's threads. The torch version stays for other devices and as the reference.
"""
from __future__ import annotations

import numba
import numpy as np
import torch

from . import constants as C
from . import numba_threads  # noqa: F401  (before the first parallel kernel runs)
from .numba_step import PARALLEL_FROM
from .observations import BOARD_PLANE_VALUES, DTYPE, FEATURIZED_DIM, PROGRESS_MAX, SHARED_DIM, STATE_DIM

_N = C.NUM_CELLS
_PLANE_OF_VALUE = np.full(16, -1, dtype=np.int64)  # board value -> its one-hot plane (agents, fog: none)
for _k, _v in enumerate(BOARD_PLANE_VALUES):
    _PLANE_OF_VALUE[_v] = _k
_MAPS = len(BOARD_PLANE_VALUES) * _N  # offset of the bomb life plane; blast, direction and flame life follow


@numba.njit(parallel=True, cache=True, nogil=True)
def _observe(board, flame_max, bomb_pos, bomb_life, bomb_blast, bomb_dir, agent_pos, alive, ammo, blast, can_kick,
             step_count, max_steps, plane_of_value, feat, state):
    for e in numba.prange(board.shape[0]):
        s = state[e]
        for k in range(SHARED_DIM + 2 * _N):  # explicit loops: numba's slice assignment checks for overlap
            s[k] = 0
        for c in range(_N):
            k = plane_of_value[board[e, c]]
            if k >= 0:
                s[k * _N + c] = 1
            s[_MAPS + 3 * _N + c] = flame_max[e, c]
        for j in range(bomb_pos.shape[1]):
            if bomb_life[e, j] > 0:
                c = bomb_pos[e, j]
                s[_MAPS + c] = bomb_life[e, j]
                s[_MAPS + _N + c] = bomb_blast[e, j]
                s[_MAPS + 2 * _N + c] = bomb_dir[e, j]
        progress = min(step_count[e] * PROGRESS_MAX // max_steps, PROGRESS_MAX)
        tail = SHARED_DIM + 2 * _N
        for i in range(2):
            s[SHARED_DIM + i * _N + agent_pos[e, i]] = 1
            s[tail + i] = ammo[e, i]
            s[tail + 2 + i] = blast[e, i]
            s[tail + 4 + i] = can_kick[e, i]
            s[tail + 6 + i] = alive[e, i]
        s[tail + 8] = progress
        for i in range(2):
            f = feat[e, i]
            for k in range(SHARED_DIM):
                f[k] = s[k]
            for k in range(SHARED_DIM, tail):
                f[k] = 0
            f[SHARED_DIM + agent_pos[e, i]] = 1
            if alive[e, 1 - i]:
                f[SHARED_DIM + _N + agent_pos[e, 1 - i]] = 1
            f[tail] = ammo[e, i]
            f[tail + 1] = blast[e, i]
            f[tail + 2] = can_kick[e, i]
            f[tail + 3] = progress


_observe_serial = numba.njit(cache=True, nogil=True)(_observe.py_func)  # for batches too small to share out


def observe(state, max_steps: int = C.MAX_STEPS) -> tuple[torch.Tensor, torch.Tensor]:
    """(featurized [E,2,900], global state [E,905]) as uint8 tensors, equal to ``observations.featurized`` and
    ``observations.global_state`` of the same CPU state."""
    if state.device is not None and state.device.type != "cpu":
        raise ValueError(f"the compiled observation writer runs on CPU tensors, got a state on {state.device}")
    E = state.batch_size[0]
    critic = torch.empty(E, STATE_DIM, dtype=DTYPE)
    feat = torch.empty(E, C.NUM_AGENTS, FEATURIZED_DIM, dtype=DTYPE)
    arrays = [state[k].numpy() for k in ("board", "flame_max", "bomb_pos", "bomb_life", "bomb_blast", "bomb_dir",
                                         "agent_pos", "alive", "ammo", "blast", "can_kick", "step_count")]
    kernel = _observe if E >= PARALLEL_FROM else _observe_serial
    kernel(*arrays, max_steps, _PLANE_OF_VALUE, feat.numpy(), critic.numpy())
    return feat, critic
