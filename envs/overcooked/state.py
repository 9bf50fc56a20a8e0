"""The state of E Overcooked games as tensors (spec §3.6)."""
from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from .tables import NO_POT, LayoutTables, pot_code


@dataclass
class OvercookedState:
    """Batched game state; every field has the env batch as its first dimension.

    pos [E, 2] cell index of each player; ori [E, 2] orientation 0 N, 1 S, 2 E, 3 W; held [E, 2] object code;
    counters [E, C + 1] object code on each counter cell (row-major counter order), the last column a scratch slot
    that always reads NOTHING, written by interacts that face no counter; pots [E, P + 1] pot codes
    (tables.pot_code of onions and tick, in row-major pot order), the last column a scratch slot that always reads
    NO_POT, written by interacts that face no pot; timestep [E].
    """

    pos: torch.Tensor
    ori: torch.Tensor
    held: torch.Tensor
    counters: torch.Tensor
    pots: torch.Tensor
    timestep: torch.Tensor

    @classmethod
    def start(cls, tables: LayoutTables, num_envs: int) -> "OvercookedState":
        """The standard start state: start cells, facing north, empty hands, empty pots and counters, t = 0."""
        dev = tables.device
        long = dict(dtype=torch.long, device=dev)
        return cls(pos=tables.start_cells.expand(num_envs, 2).clone(), ori=torch.zeros(num_envs, 2, **long),
                   held=torch.zeros(num_envs, 2, **long), counters=torch.zeros(num_envs, tables.num_counters + 1, **long),
                   pots=torch.tensor([pot_code(0, -1)] * tables.num_pots + [NO_POT], **long).expand(num_envs, -1).clone(),
                   timestep=torch.zeros(num_envs, **long))

    def assign(self, mask: torch.Tensor, other: "OvercookedState") -> None:
        """Copy the games of ``other`` into this state where ``mask`` [E] is True (in place)."""
        for f in fields(self):
            dst, src = getattr(self, f.name), getattr(other, f.name)
            m = mask.view(-1, *([1] * (dst.dim() - 1)))
            dst.copy_(torch.where(m, src, dst))

    def cell_objects(self, tables: LayoutTables) -> torch.Tensor:
        """[E, N] the object code lying on each cell of the grid (counters only)."""
        grid = torch.zeros(self.pos.shape[0], tables.num_cells, dtype=torch.long, device=self.pos.device)
        return grid.index_copy_(1, tables.counter_cells, self.counters[:, :tables.num_counters])

    def clone(self) -> "OvercookedState":
        return OvercookedState(**{f.name: getattr(self, f.name).clone() for f in fields(self)})
