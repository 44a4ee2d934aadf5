import heapq
import math

import pytest
import torch

from envs.geodesic import GeodesicDistance, segments_clear
from envs.grid_maze import FOUR_ROOMS, is_free, parse_maze, sample_free, wall_rectangles


@pytest.fixture(scope="module")
def geo():
    return GeodesicDistance(parse_maze(FOUR_ROOMS))


def test_known_pairs(geo):
    p = torch.tensor([[0.5, 0.5], [2.5, 0.5], [0.5, 0.5], [7.5, 7.5]])
    q = torch.tensor([[3.5, 4.5], [2.5, 10.5], [0.5, 10.5], [7.5, 7.5]])
    d = geo(p, q)
    assert d[0] == pytest.approx(5.0, abs=1e-5)  # same room: straight line
    assert d[1] == pytest.approx(10.0, abs=1e-5)  # row 2 is open end to end
    # around the wall through the door cell (2, 5): corners (2, 5) and (2, 6)
    assert d[2] == pytest.approx(2 * math.hypot(1.5, 4.5) + 1.0, abs=1e-5)
    assert d[3] == 0.0


def test_symmetric_and_scales_with_resize(geo):
    g = torch.Generator().manual_seed(0)
    walls = parse_maze(FOUR_ROOMS)
    p, q = sample_free(walls, 200, g), sample_free(walls, 200, g)
    d = geo(p, q)
    assert torch.allclose(d, geo(q, p), atol=1e-4)
    geo5 = GeodesicDistance(parse_maze(FOUR_ROOMS, 5))
    assert torch.allclose(geo5(p * 5, q * 5), 5 * d, rtol=1e-4, atol=1e-3)


def test_points_in_walls_are_infinite(geo):
    d = geo(torch.tensor([[0.5, 5.5], [0.5, 0.5]]), torch.tensor([[0.5, 0.5], [-1.0, 0.5]]))
    assert torch.isinf(d).all()


def _grid_dijkstra(walls, res, src, dst):
    """Reference: 8-connected Dijkstra over a fine grid of cell-subdivision centres (an upper bound)."""
    n_r, n_c = walls.shape[0] * res, walls.shape[1] * res
    free = ~walls.repeat_interleave(res, 0).repeat_interleave(res, 1)
    s = tuple((src * res).long().tolist())
    t = tuple((dst * res).long().tolist())
    dist = {s: 0.0}
    heap = [(0.0, s)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) == t:
            break
        if d > dist[(r, c)]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < n_r and 0 <= cc < n_c and free[rr, cc]:
                    if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                        continue
                    nd = d + math.hypot(dr, dc) / res
                    if nd < dist.get((rr, cc), float("inf")):
                        dist[(rr, cc)] = nd
                        heapq.heappush(heap, (nd, (rr, cc)))
    # from the source/target points to their sub-cell centres
    return dist[t] + float((src - (torch.tensor(s) + 0.5) / res).norm() + (dst - (torch.tensor(t) + 0.5) / res).norm())


def test_between_euclidean_and_a_fine_grid_path(geo):
    walls = parse_maze(FOUR_ROOMS)
    g = torch.Generator().manual_seed(1)
    p, q = sample_free(walls, 6, g), sample_free(walls, 6, g)
    d = geo(p, q)
    for k in range(6):
        assert d[k] >= (p[k] - q[k]).norm() - 1e-5
        ref = _grid_dijkstra(walls, 4, p[k], q[k])
        assert d[k] <= ref + 1e-4  # exact geodesic is never longer than a grid path
        assert d[k] >= 0.9 * ref - 0.5  # and the grid path is only a little longer
    assert bool(is_free(walls, p).all())


def test_segments_clear_on_hand_made_segments():
    walls = parse_maze(FOUR_ROOMS)  # (row, col): wall cells (0, 5), (1, 5) and row 5 at columns 0 and 2-5, among others
    rects = wall_rectangles(walls)
    p = torch.tensor([[0.5, 5.0], [0.5, 4.5], [0.5, 0.5], [4.5, 2.5], [4.5, 2.2], [4.5, 0.5]])
    q = torch.tensor([[1.5, 5.0], [0.5, 5.5], [3.5, 3.5], [6.5, 2.5], [6.5, 3.1], [5.5, 1.5]])
    # along a wall's edge (touching is allowed), into that wall, diagonally in a room, axis-parallel across
    # the wall of row 5, diagonally across it, and through the corner point (5, 1) of wall cell (5, 0) only
    assert segments_clear(p, q, rects).tolist() == [True, False, True, False, False, True]
    assert segments_clear(p[2], q[2], rects).shape == () and bool(segments_clear(p[1], q[1], rects)) is False  # one segment


def test_segments_clear_agrees_with_dense_sampling_of_the_segment():
    walls = parse_maze(FOUR_ROOMS)
    rects = wall_rectangles(walls)
    g = torch.Generator().manual_seed(3)
    p, q = torch.rand(400, 2, generator=g) * 11, torch.rand(400, 2, generator=g) * 11
    q[:100, 0] = p[:100, 0]  # a quarter parallel to an axis (the slab test's special case)
    clear = segments_clear(p, q, rects)
    t = torch.linspace(0, 1, 2001).view(-1, 1, 1)
    pts = p + t * (q - p)  # (T, N, 2)
    lo, hi = rects[:, :2], rects[:, 2:]
    depth = torch.minimum(pts.unsqueeze(-2) - lo, hi - pts.unsqueeze(-2)).amin(-1)  # (T, N, R): > 0 inside a rectangle
    enters = depth.amax(-1).amax(0)  # the deepest any sample goes into a wall
    assert not bool((clear & (enters > 1e-3)).any())  # a clear segment never enters a wall
    assert float((~clear & (enters <= 0)).float().mean()) < 0.01  # a blocked one does (sampling may miss a clip)
    assert 0.2 < float(clear.float().mean()) < 0.8


@pytest.mark.parametrize("maze", ["spiral", "comb"])
@pytest.mark.parametrize("margin", [0.0, 0.15])
def test_a_walk_stops_on_the_shortest_path_its_length_along(maze, margin):
    """``walk(p, q, L)`` lands L along a shortest path from p to q (q itself when the path is shorter): the
    path's two parts are no longer than L and d(p, q) - L, and with no corner margin (taut paths) exactly
    so; with a margin every point walked to is in free space. Walks of many hops (the spiral)."""
    from tests.mazes import HELD_OUT

    walls = parse_maze(HELD_OUT[maze])
    geo = GeodesicDistance(walls, corner_margin=margin)
    g = torch.Generator().manual_seed(3)
    p, q = sample_free(walls, 300, g), sample_free(walls, 300, g)
    full = geo(p, q)
    for length in (0.7, 3.0, 9.0, 100.0):
        w = geo.walk(p, q, length)
        free = is_free(walls, w)  # with no margin a walk can stop on a wall's edge, which the cell test counts as wall
        assert bool(free.all()) or margin == 0
        assert float(free.float().mean()) > 0.5
        part = torch.minimum(full, torch.tensor(length))[free]
        to_w, from_w = geo(p[free], w[free]), geo(w[free], q[free])
        assert bool((to_w <= part + 1e-3).all()) and bool((from_w <= full[free] - part + 1e-3).all())
        if margin == 0:
            assert torch.allclose(to_w, part, atol=1e-3) and torch.allclose(to_w + from_w, full[free], atol=1e-3)
    assert float(full.max()) > 15.0  # some walks bend round several corners
