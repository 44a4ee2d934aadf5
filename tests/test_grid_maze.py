import pytest
import torch

from envs.grid_maze import FOUR_ROOMS, free_cells, is_free, move, parse_maze, sample_free


def test_parse_four_rooms_and_resize():
    w = parse_maze(FOUR_ROOMS)
    assert w.shape == (11, 11)
    assert int((~w).sum()) == 104  # SoRB's FourRooms has 104 free cells
    w5 = parse_maze(FOUR_ROOMS, 5)
    assert w5.shape == (55, 55)
    assert int((~w5).sum()) == 104 * 25
    assert bool(w5[25:30, 0:5].all()) and not bool(w5[25:30, 5:10].any())  # cell (5,0) wall, (5,1) free


@pytest.mark.parametrize("rows, msg", [([], "empty"), (["00", "0"], "equally long"), (["0x"], "characters"),
                                       (["11"], "no free cell")])
def test_parse_errors(rows, msg):
    with pytest.raises(ValueError, match=msg):
        parse_maze(rows)


def test_resize_factor_must_be_positive():
    with pytest.raises(ValueError, match="resize_factor must be >= 1"):
        parse_maze(FOUR_ROOMS, 0)


@pytest.mark.parametrize("resize", [1, 5])
def test_walls_cannot_be_crossed(resize):
    """Random actions (also huge ones, clamped by the env): every substep stays in free space and
    moves along one axis into the same or an edge-adjacent free cell."""
    walls = parse_maze(FOUR_ROOMS, resize)
    g = torch.Generator().manual_seed(0)
    pos = sample_free(walls, 256, g)
    for _ in range(60):
        delta = (torch.rand(256, 2, generator=g) * 2 - 1) * (1 + 2 * torch.rand(256, 1, generator=g))
        delta = delta.clamp(-1, 1)
        new, trace = move(walls, pos, delta, 10, trace=True)
        pts = torch.cat([pos.unsqueeze(0), trace])
        assert bool(is_free(walls, pts).all())
        step = pts[1:] - pts[:-1]
        assert bool(((step != 0).sum(-1) <= 1).all()), "a substep moved both axes at once"
        cells = torch.floor(pts).long()
        assert bool(((cells[1:] - cells[:-1]).abs().sum(-1) <= 1).all()), "a substep skipped a cell"
        assert torch.equal(new, trace[-1])
        pos = new


def test_sliding_along_a_wall():
    walls = parse_maze(FOUR_ROOMS)
    pos = torch.tensor([[0.5, 4.5]])  # room 1, next to wall column 5 (rows 0, 1)
    new = move(walls, pos, torch.tensor([[0.3, 1.0]]), 10)
    assert new[0, 1] < 5.0 and new[0, 1] > 4.9  # blocked along columns, stops at the wall
    assert torch.isclose(new[0, 0], torch.tensor(0.8))  # moved freely along rows


def test_sample_free_is_uniform_over_free_cells_and_seeded():
    walls = parse_maze(FOUR_ROOMS)
    a = sample_free(walls, 20000, torch.Generator().manual_seed(3))
    b = sample_free(walls, 20000, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    assert bool(is_free(walls, a).all())
    cells = torch.floor(a).long()
    counts = torch.zeros_like(walls, dtype=torch.long)
    counts.index_put_((cells[:, 0], cells[:, 1]), torch.ones(len(a), dtype=torch.long), accumulate=True)
    free = free_cells(walls)
    per_cell = counts[free[:, 0], free[:, 1]].float()
    assert per_cell.min() > 0.6 * per_cell.mean() and per_cell.max() < 1.4 * per_cell.mean()


# FOUR_ROOMS: row 5 is wall at columns 0, 2-5; column 5 is wall at rows 0-1, 3-8, 10
@pytest.mark.parametrize("pos, delta, end, free_axes", [
    ((2.5, 2.5), (0.3, 0.3), (2.8, 2.8), (0, 1)),  # open space: both axes move the whole way
    ((0.5, 4.5), (0.3, 1.0), (0.8, 5.0), (0,)),    # the column move is blocked: slides along rows
    ((4.5, 3.5), (1.0, 0.3), (5.0, 3.8), (1,)),    # the row move is blocked: slides along columns
    ((4.5, 4.5), (1.0, 1.0), (5.0, 5.0), ()),      # both blocked (a corner): stops at both walls
])
def test_move_slides_along_walls_at_every_substep(pos, delta, end, free_axes):
    walls = parse_maze(FOUR_ROOMS)
    new, trace = move(walls, torch.tensor([pos]), torch.tensor([delta]), 10, trace=True)
    assert new[0].tolist() == pytest.approx(end, abs=1e-4) and bool(is_free(walls, new).all())
    pts = torch.cat([torch.tensor([pos]).unsqueeze(0), trace])[:, 0]  # (21, 2): start, then each axis move
    for axis in free_axes:  # a free axis advances by delta / 10 at each of its substeps
        moved = pts[1 + axis :: 2, axis] - pts[axis:-1:2, axis]
        assert moved.tolist() == pytest.approx([delta[axis] / 10] * 10, abs=1e-5)


def test_move_on_the_cpu_runs_in_numpy_with_torchs_bits():
    """On the CPU ``move`` runs its substeps in NumPy: the positions (and traces) are torch's bit for
    bit, float32, also against walls, on cell edges and from outside the grid; with long steps (many
    hit walls, the substep loop) and short ones (most hit none: with ``mostly_free``, the running sum at once)."""
    from envs.grid_maze import _substeps, padded_walls

    for rf in (1, 3):
        walls = parse_maze(FOUR_ROOMS, rf)
        blocked, (n_rows, n_cols) = padded_walls(walls), walls.shape
        g = torch.Generator().manual_seed(rf)
        for B, length in ((1, 3.0), (9, 3.0), (500, 3.0), (500, 0.4), (1, 0.4)):
            p = sample_free(walls, B, g)
            p[: B // 3] = torch.floor(p[: B // 3])  # on cell corners
            p[-1] = torch.tensor([-0.5, float(n_cols) + 0.2])  # outside the grid
            d = (torch.rand(B, 2, generator=g) * 2 - 1) * length  # long steps: many hit walls
            for trace, mostly_free in ((False, False), (True, False), (False, True)):
                got = move(walls, p, d, 10, trace=trace, mostly_free=mostly_free)
                want = _substeps(torch, blocked, p, d, n_rows, n_cols, 10, trace)
                for x, y in zip(got, want) if trace else ((got, want),):
                    assert x.dtype == torch.float32 and torch.equal(x, y)
            moved = move(walls, p, d, 10)[: B - 1]  # (the last one, outside, cannot move)
            assert bool(is_free(walls, moved).all()) and (B == 1 or not torch.equal(moved, p[: B - 1]))


def test_move_slides_along_a_wall_by_hand_and_keeps_float32_and_gradients_apart():
    """Hand-made cases, apart from either array module: in FourRooms the point at (0.5, 4.5) pushed by
    (0, 2) stops short of the wall column 5; pushed by (1, 2) it slides down along the wall; pushed by
    (2, 2) it slides down to the door row 2 and then goes through it. A NumPy integer substep count keeps
    float32, and inputs that need gradients stay on torch's path (with their graph)."""
    import numpy as np

    walls = parse_maze(FOUR_ROOMS)
    p = torch.tensor([[0.5, 4.5]] * 3)
    d = torch.tensor([[0.0, 2.0], [1.0, 2.0], [2.0, 2.0]])
    got = move(walls, p, d, 10)
    assert got[0].tolist() == pytest.approx([0.5, 4.9], abs=1e-5)  # 0.2 a substep: 4.7, 4.9, then 5.1 is wall
    assert got[1].tolist() == pytest.approx([1.5, 4.9], abs=1e-5)  # the row goes on, the column stops at the wall
    assert got[2].tolist() == pytest.approx([2.5, 5.5], abs=1e-5)  # row 2.1 after 8 substeps: the door, 5.1 .. 5.5
    assert move(walls, p, d, np.int64(10)).dtype == torch.float32
    assert torch.equal(move(walls, p, d, torch.tensor(10)), got)
    q = p.clone().requires_grad_(True)
    out = move(walls, q, d, 10)
    assert out.requires_grad and torch.equal(out.detach(), got)
    assert move(walls, p[:0], d[:0], 10).shape == (0, 2)
