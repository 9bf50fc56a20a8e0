"""The board generator keeps every invariant of spec §2 over 10,000 boards."""
import torch

from envs.pommerman import constants as C
from envs.pommerman.board_generator import BREATHING_ROOM, generate_boards, unreachable_passages

NUM_BOARDS = 10_000


def _boards(seed=0, n=NUM_BOARDS):
    return generate_boards(n, torch.Generator().manual_seed(seed))


def test_generator_invariants_over_10000_boards():
    board, items = _boards()
    grid = board.view(-1, 8, 8)
    terrain = torch.where(board >= C.AGENT0, C.PASSAGE, board).view(-1, 8, 8)
    assert torch.equal(terrain, terrain.transpose(1, 2))
    assert ((board == C.RIGID).sum(1) == 16).all()
    assert ((board == C.WOOD).sum(1) == 16).all()
    assert ((board == C.PASSAGE).sum(1) == 30).all()
    assert (grid[:, 1, 1] == C.AGENT0).all() and (grid[:, 6, 6] == C.AGENT1).all()
    assert ((board == C.AGENT0).sum(1) == 1).all() and ((board == C.AGENT1).sum(1) == 1).all()
    diagonal = grid.diagonal(dim1=1, dim2=2)
    assert ((diagonal == C.PASSAGE) | (diagonal >= C.AGENT0)).all()
    for r, c in BREATHING_ROOM:
        assert (grid[:, r, c] == C.PASSAGE).all(), (r, c)
    hidden = items > 0
    assert (hidden.sum(1) == 10).all()
    assert (board[hidden] == C.WOOD).all()
    assert set(items[hidden].unique().tolist()) == set(C.POWERUPS)
    assert (unreachable_passages(board) <= 4).all()


def test_reachability_counts_wood_as_passable_and_rigid_as_blocking():
    board = torch.zeros(1, 64, dtype=torch.long)
    board[0, 6 * 8 + 6] = C.AGENT1
    board[0, [5 * 8 + 6, 6 * 8 + 5, 7 * 8 + 6, 6 * 8 + 7]] = C.WOOD
    assert unreachable_passages(board) == 0
    board[0, [5 * 8 + 6, 6 * 8 + 5, 7 * 8 + 6, 6 * 8 + 7]] = C.RIGID
    assert unreachable_passages(board) == 64 - 5


def _unreachable_by_grid_flood_fill(board):
    """The acceptance count computed the plain way: a flood fill over [8,8] grids, one neighbour shift at a time."""
    grid = board.view(-1, 8, 8)
    open_cells = grid != C.RIGID
    seen = torch.zeros_like(open_cells)
    seen[:, 6, 6] = open_cells[:, 6, 6]
    while True:
        grown = seen.clone()
        grown[:, 1:] |= seen[:, :-1]
        grown[:, :-1] |= seen[:, 1:]
        grown[:, :, 1:] |= seen[:, :, :-1]
        grown[:, :, :-1] |= seen[:, :, 1:]
        grown &= open_cells
        if torch.equal(grown, seen):
            return ((grid == C.PASSAGE) & ~seen).flatten(1).sum(1)
        seen = grown


def test_bitboard_reachability_equals_a_grid_flood_fill():
    gen = torch.Generator().manual_seed(0)
    for rigid_share in (0.2, 0.4, 0.6):  # random boards, not only generated ones: walls anywhere, edges included
        board = torch.where(torch.rand(2000, 64, generator=gen) < rigid_share, C.RIGID,
                            torch.randint(0, 3, (2000, 64), generator=gen))
        assert torch.equal(unreachable_passages(board), _unreachable_by_grid_flood_fill(board))


def test_generator_is_seeded_and_varied():
    a, ia = _boards(1, 64)
    b, ib = _boards(1, 64)
    c, _ = _boards(2, 64)
    assert torch.equal(a, b) and torch.equal(ia, ib)
    assert not torch.equal(a, c)
    assert len({tuple(x.tolist()) for x in a}) == 64


def test_item_types_and_rigid_layouts_are_spread():
    board, items = _boards(3, 3000)
    counts = torch.stack([(items == v).sum() for v in C.POWERUPS]).double()
    assert (counts / counts.sum() - 1 / 3).abs().max() < 0.02
    # every candidate pair is used as rigid by some board (no cell is systematically excluded)
    rigid_frequency = (board == C.RIGID).double().mean(0).view(8, 8)
    off_diagonal = ~torch.eye(8, dtype=torch.bool)
    for r, c in BREATHING_ROOM:
        off_diagonal[r, c] = False
    assert (rigid_frequency[off_diagonal] > 0.1).all()
