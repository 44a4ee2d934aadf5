"""Grid mazes as pure functions of tensors: walls, collision-free motion, free-space sampling.

Coordinates: a position is ``(row, col)`` as floats; the cell ``(i, j)`` covers
``[i, i+1) x [j, j+1)``. Everything outside the grid counts as wall.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from envs.maze_rows import check_rows

# "Search on the Replay Buffer"'s FourRooms layout (1 = wall), rows top to bottom.
FOUR_ROOMS: tuple[str, ...] = (
    "00000100000",
    "00000100000",
    "00000000000",
    "00000100000",
    "00000100000",
    "10111100000",
    "00000111011",
    "00000100000",
    "00000100000",
    "00000000000",
    "00000100000",
)

MAZES: dict[str, tuple[str, ...]] = {"four_rooms": FOUR_ROOMS}


def parse_maze(rows: Sequence[str], resize_factor: int = 1) -> torch.Tensor:
    """ASCII rows ('1'/'#' = wall, '0'/'.' = free) -> bool walls ``(n_rows, n_cols)``.

    ``resize_factor`` repeats every row and column (5 turns 11x11 into 55x55).
    """
    if resize_factor < 1:
        raise ValueError(f"resize_factor must be >= 1, got {resize_factor}")
    check_rows(rows)
    grid = [[c in "1#" for c in row] for row in rows]
    walls = torch.tensor(grid, dtype=torch.bool)
    return walls.repeat_interleave(resize_factor, 0).repeat_interleave(resize_factor, 1)


def is_free(walls: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """``pos (..., 2)`` -> bool ``(...)``: True where the position lies in a free cell."""
    n_rows, n_cols = walls.shape
    cell = torch.floor(pos).long()
    inside = (cell[..., 0] >= 0) & (cell[..., 0] < n_rows) & (cell[..., 1] >= 0) & (cell[..., 1] < n_cols)
    r = cell[..., 0].clamp(0, n_rows - 1)
    c = cell[..., 1].clamp(0, n_cols - 1)
    return inside & ~walls[r, c]


def padded_walls(walls: torch.Tensor) -> torch.Tensor:
    """Walls with a one-cell wall border, flattened ``((n_rows + 2) * (n_cols + 2),)``: a position's
    cell is found with one gather and no bounds tests (see ``move``)."""
    return torch.nn.functional.pad(walls, (1, 1, 1, 1), value=True).reshape(-1)


def move(
    walls: torch.Tensor, pos: torch.Tensor, delta: torch.Tensor, n_substeps: int, trace: bool = False,
    blocked: torch.Tensor | None = None, mostly_free: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Move ``pos (B, 2)`` by ``delta (B, 2)`` in ``n_substeps`` substeps without crossing walls.

    Each substep moves one axis at a time by ``delta / n_substeps``; an axis move that would end in a
    wall is skipped (the point slides along walls). Since a substep is shorter than a cell and
    axes move separately, the point never cuts a wall corner. With ``trace`` also returns every
    intermediate position, ``(2 * n_substeps, B, 2)``. ``blocked``: ``padded_walls(walls)``, if the
    caller keeps it.

    On the CPU the substeps run in NumPy: the same float32 operations, so the same bits, at a
    fraction of torch's cost per operation on the small batches an env step or a planner asks for.
    ``mostly_free``: the caller expects most moves to hit no wall (the oracle's steps along a path): the rows
    that hit none are moved at once (``_substeps_np``, the same bits; 3-4x faster where none hits, 1.4x
    slower where some row hits, as in an env step among walls).
    """
    n_rows, n_cols, n_substeps = *walls.shape, int(n_substeps)
    if blocked is None:
        blocked = padded_walls(walls)
    if (pos.device.type != "cpu" or pos.dtype != torch.float32 or delta.dtype != torch.float32
            or pos.requires_grad or delta.requires_grad):
        return _substeps(torch, blocked, pos, delta, n_rows, n_cols, n_substeps, trace)
    if mostly_free and not trace:
        return torch.from_numpy(_substeps_np(blocked.numpy(), pos.numpy(), delta.numpy(), n_rows, n_cols, n_substeps))
    out = _substeps(np, blocked.numpy(), pos.numpy(), delta.numpy(), n_rows, n_cols, n_substeps, trace)
    return tuple(torch.from_numpy(x) for x in out) if trace else torch.from_numpy(out)


def _substeps_np(blocked, pos, delta, n_rows: int, n_cols: int, n_substeps: int):
    """``_substeps`` in NumPy, the rows that hit no wall at once: every substep's position is the running sum
    (``add.accumulate``: the loop's own float32 additions, in its order), and where no axis move of any substep
    ends in a wall that is the loop's result, bit for bit. The other rows take the loop."""
    stride = n_cols + 2
    step = delta / n_substeps
    path = np.add.accumulate(np.concatenate([pos[None], np.broadcast_to(step, (n_substeps, *step.shape))]), 0)  # (1 + n, B, 2)
    r_cell = (np.minimum(np.maximum(np.floor(path[..., 0]), -1), n_rows) + 1).astype(np.int64)
    c_cell = (np.minimum(np.maximum(np.floor(path[..., 1]), -1), n_cols) + 1).astype(np.int64)
    # substep k moves the row (to cell r[k], the column still at c[k-1]), then the column (r[k], c[k])
    hit = (blocked[r_cell[1:] * stride + c_cell[:-1]] | blocked[r_cell[1:] * stride + c_cell[1:]]).any(0)
    out = path[-1]
    if hit.any():
        out = out.copy()
        out[hit] = _substeps(np, blocked, pos[hit], delta[hit], n_rows, n_cols, n_substeps, False)
    return out


def _substeps(xp, blocked, pos, delta, n_rows: int, n_cols: int, n_substeps: int, trace: bool):
    """``move``'s substeps with the array module ``xp`` (``torch`` or ``numpy``; the same operations)."""
    stride = n_cols + 2
    if xp is np:  # two ufuncs: ndarray.clip's Python wrapper costs more than the arithmetic on these small arrays
        def cell(x, n: int):  # padded cell index along one axis
            return (np.minimum(np.maximum(np.floor(x), -1), n) + 1).astype(np.int64)
    else:
        def cell(x, n: int):
            return (xp.floor(x).clip(-1, n) + 1).long()

    row, col = pos[:, 0], pos[:, 1]
    r_cell, c_cell = cell(row, n_rows), cell(col, n_cols)
    step_r, step_c = delta[:, 0] / n_substeps, delta[:, 1] / n_substeps
    points = []
    for _ in range(n_substeps):
        for axis in (0, 1):
            if axis == 0:
                cand = row + step_r
                cand_cell = cell(cand, n_rows)
                ok = ~blocked[cand_cell * stride + c_cell]
                row, r_cell = xp.where(ok, cand, row), xp.where(ok, cand_cell, r_cell)
            else:
                cand = col + step_c
                cand_cell = cell(cand, n_cols)
                ok = ~blocked[r_cell * stride + cand_cell]
                col, c_cell = xp.where(ok, cand, col), xp.where(ok, cand_cell, c_cell)
            if trace:
                points.append(xp.stack([row, col], -1))
    new = xp.stack([row, col], -1)
    return (new, xp.stack(points)) if trace else new


def free_cells(walls: torch.Tensor) -> torch.Tensor:
    """Indices ``(F, 2)`` of the free cells."""
    return torch.nonzero(~walls)


def sample_free(walls: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """``n`` positions drawn uniformly over free space, ``(n, 2)`` float on the walls' device.

    Drawn on the generator's device (CPU or CUDA), so a seed gives the same points either way.
    """
    dev = generator.device if generator is not None else walls.device
    cells = free_cells(walls).to(dev)
    idx = torch.randint(len(cells), (n,), generator=generator, device=dev)
    offset = torch.rand((n, 2), generator=generator, device=dev)
    return (cells[idx].float() + offset).to(walls.device)


def wall_rectangles(walls: torch.Tensor) -> torch.Tensor:
    """Walls as few rectangles ``(R, 4)`` ``(r0, c0, r1, c1)``: horizontal runs of wall cells, merged
    with the same run in the rows below (a resized maze has as many rectangles as the original)."""
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> r0 of the rectangle still growing
    rects = []
    rows = walls.tolist()
    for r, row in enumerate([*rows, [False] * walls.shape[1]]):
        runs, c = set(), 0
        while c < len(row):
            if row[c]:
                start = c
                while c < len(row) and row[c]:
                    c += 1
                runs.add((start, c))
            else:
                c += 1
        for run in list(open_runs):
            if run not in runs:
                rects.append((open_runs.pop(run), run[0], r, run[1]))
        for run in runs:
            open_runs.setdefault(run, r)
    rects.sort()
    return torch.tensor(rects, dtype=torch.float32).reshape(-1, 4)


def room_labels(rows: Sequence[str], resize_factor: int = 1) -> torch.Tensor:
    """Room index of every cell, ``(n_rows, n_cols)`` long: -1 for walls and doors.

    Rooms are found on the map as given (before resizing): a door is a free cell with walls on two
    opposite sides; the rooms are the 4-connected regions of the remaining free cells. Resizing
    repeats the labels, so a position's room is ``labels[floor(row), floor(col)]``.
    """
    walls = parse_maze(rows, 1)
    n_rows, n_cols = walls.shape
    wall = lambda r, c: not (0 <= r < n_rows and 0 <= c < n_cols) or bool(walls[r, c])
    labels = [[-1] * n_cols for _ in range(n_rows)]
    door = [[(not wall(r, c)) and ((wall(r - 1, c) and wall(r + 1, c)) or (wall(r, c - 1) and wall(r, c + 1)))
             for c in range(n_cols)] for r in range(n_rows)]
    room = 0
    for r0 in range(n_rows):
        for c0 in range(n_cols):
            if wall(r0, c0) or door[r0][c0] or labels[r0][c0] >= 0:
                continue
            stack = [(r0, c0)]
            labels[r0][c0] = room
            while stack:
                r, c = stack.pop()
                for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                    if not wall(rr, cc) and not door[rr][cc] and labels[rr][cc] < 0:
                        labels[rr][cc] = room
                        stack.append((rr, cc))
            room += 1
    t = torch.tensor(labels, dtype=torch.long)
    return t.repeat_interleave(resize_factor, 0).repeat_interleave(resize_factor, 1)


def room_of(labels: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """``pos (..., 2)`` -> room index ``(...)`` (-1 in walls, doors and outside)."""
    n_rows, n_cols = labels.shape
    cell = torch.floor(pos).long()
    inside = (cell[..., 0] >= 0) & (cell[..., 0] < n_rows) & (cell[..., 1] >= 0) & (cell[..., 1] < n_cols)
    lab = labels.to(pos.device)[cell[..., 0].clamp(0, n_rows - 1), cell[..., 1].clamp(0, n_cols - 1)]
    return torch.where(inside, lab, torch.full_like(lab, -1))
