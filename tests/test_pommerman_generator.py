"""The board generator keeps every invariant of spec §2 over 10,000 boards, and its "random_corners" start positions
keep them too."""
import hashlib

import pytest
import torch

from envs.pommerman import constants as C
from envs.pommerman.board_generator import (BREATHING_ROOM, CORNER_BLOCKS, agent_cells, generate_boards,
                                            unreachable_passages)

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
    """The acceptance count computed the plain way: passages a grid flood fill from agent 1's corner (6, 6) misses."""
    reached = _reached_by_grid_flood_fill(board, torch.full((len(board),), 6 * 8 + 6))
    return ((board.view(-1, 8, 8) == C.PASSAGE) & ~reached).flatten(1).sum(1)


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


# --- start_positions="random_corners" (the P2R paper's §4.1) -------------------------------------------------------

def _reached_by_grid_flood_fill(board, start):
    """[N,8,8] bool: the cells reachable from cell ``start`` [N] through non-rigid cells, one neighbour shift a time."""
    grid = board.view(-1, 8, 8)
    open_cells = grid != C.RIGID
    seen = torch.zeros_like(open_cells).view(-1, 64)
    seen[torch.arange(len(start)), start] = True
    seen = seen.view(-1, 8, 8) & open_cells
    while True:
        grown = seen.clone()
        grown[:, 1:] |= seen[:, :-1]
        grown[:, :-1] |= seen[:, 1:]
        grown[:, :, 1:] |= seen[:, :, :-1]
        grown[:, :, :-1] |= seen[:, :, 1:]
        grown &= open_cells
        if torch.equal(grown, seen):
            return seen
        seen = grown


def test_default_start_positions_draw_the_boards_drawn_before_the_option():
    """The default is the reference's fixed corners, and it consumes the generator as before the option existed:
    the fingerprint of 300 boards from seed 0 is the one the previous generator gave (computed with it)."""
    fixed = _boards(0, 300)
    default = generate_boards(300, torch.Generator().manual_seed(0), start_positions="fixed")
    assert all(torch.equal(a, b) for a, b in zip(fixed, default))
    digest = hashlib.sha256(fixed[0].numpy().tobytes() + fixed[1].numpy().tobytes()).hexdigest()[:16]
    assert digest == "d369d38479056b30"
    assert (agent_cells(fixed[0]) == torch.tensor([1 * 8 + 1, 6 * 8 + 6])).all()


def test_random_corner_starts_keep_the_invariants_over_6000_boards():
    n = 6000
    board, items = generate_boards(n, torch.Generator().manual_seed(0), start_positions="random_corners")
    cells = agent_cells(board)
    corner_of = torch.full((64,), -1)
    for k, block in enumerate(CORNER_BLOCKS):
        corner_of[block] = k
    corners = corner_of[cells]  # [n, 2]
    assert (corners >= 0).all() and (corners[:, 0] != corners[:, 1]).all()  # near a corner each, distinct corners
    # the 2x2 blocks are the cells within Chebyshev distance 1 of (0,0), (0,7), (7,0), (7,7)
    r, c = cells // 8, cells % 8
    corner_rc = torch.tensor([[0, 0], [0, 7], [7, 0], [7, 7]])[corners]
    assert (torch.maximum((r - corner_rc[..., 0]).abs(), (c - corner_rc[..., 1]).abs()) <= 1).all()
    # the ordered corner pair is uniform over the 12 (expected 500 each, sd ~21)
    pair_counts = torch.bincount(corners[:, 0] * 4 + corners[:, 1], minlength=16).view(4, 4)
    off = ~torch.eye(4, dtype=torch.bool)
    assert ((pair_counts[off] - n / 12).abs() < 0.15 * n / 12).all() and (pair_counts.diagonal() == 0).all()
    assert len(cells.unique()) == 16  # every cell of every block is used by some board
    # terrain as the spec's: counts, symmetry, diagonal and breathing room, items
    terrain = torch.where(board >= C.AGENT0, C.PASSAGE, board)
    grid = terrain.view(-1, 8, 8)
    assert torch.equal(grid, grid.transpose(1, 2))
    assert ((board == C.RIGID).sum(1) == 16).all() and ((board == C.WOOD).sum(1) == 16).all()
    assert ((board == C.PASSAGE).sum(1) == 30).all()
    assert ((board == C.AGENT0).sum(1) == 1).all() and ((board == C.AGENT1).sum(1) == 1).all()
    assert (grid.diagonal(dim1=1, dim2=2) == C.PASSAGE).all()
    for br, bc in BREATHING_ROOM:
        assert (grid[:, br, bc] == C.PASSAGE).all(), (br, bc)
    hidden = items > 0
    assert (hidden.sum(1) == 10).all() and (board[hidden] == C.WOOD).all()
    # free start cells: a Passage cell beside each agent
    passage = (board == C.PASSAGE).view(-1, 8, 8)
    for i in range(2):
        beside = torch.zeros_like(passage)
        rows = torch.arange(n)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r[:, i] + dr, c[:, i] + dc
            inside = (rr >= 0) & (rr < 8) & (cc >= 0) & (cc < 8)
            beside[rows[inside], rr[inside], cc[inside]] = True
        assert (beside & passage).flatten(1).any(1).all(), f"agent {i} starts walled in"
    # reachability from Agent1's cell (an independent flood fill): at most 4 Passage cells cut off, Agent0 reached
    reached = _reached_by_grid_flood_fill(terrain, cells[:, 1]).flatten(1)
    assert (((board == C.PASSAGE) & ~reached).sum(1) <= 4).all()
    assert reached[torch.arange(n), cells[:, 0]].all()


def test_random_corner_starts_are_seeded_and_varied():
    a = generate_boards(64, torch.Generator().manual_seed(1), start_positions="random_corners")
    b = generate_boards(64, torch.Generator().manual_seed(1), start_positions="random_corners")
    c = generate_boards(64, torch.Generator().manual_seed(2), start_positions="random_corners")
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(agent_cells(a[0]), agent_cells(c[0]))
    assert len({tuple(x.tolist()) for x in agent_cells(a[0])}) > 20  # many start pairs, not a few


def test_unknown_start_positions_are_refused():
    with pytest.raises(ValueError, match=r"start_positions='corners'; allowed: \('fixed', 'random_corners'\)"):
        generate_boards(2, torch.Generator().manual_seed(0), start_positions="corners")
    board = _boards(0, 2)[0]
    board[1, 9] = C.PASSAGE
    with pytest.raises(ValueError, match="board 1 must hold Agent0 and Agent1 exactly once"):
        agent_cells(board)
