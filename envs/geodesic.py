"""Exact geodesic (shortest collision-free path) distances in a grid maze.

Shortest paths around polygonal walls bend only at convex wall corners, so the distance is
computed on a visibility graph: corner-to-corner distances once (Floyd-Warshall), then for a
query pair the direct segment if it is clear, else the best ``p -> corner a ~> corner b -> q``.
Every step is a batched tensor operation over pairs, corners and wall rectangles.
"""

from __future__ import annotations

import torch

from envs.grid_maze import is_free, wall_rectangles

_EPS = 1e-6


def segments_clear(p: torch.Tensor, q: torch.Tensor, rects: torch.Tensor) -> torch.Tensor:
    """True where segment ``p -> q`` enters no wall interior. ``p, q (..., 2)``, ``rects (R, 4)``.

    Touching a wall's edge or corner is allowed (the point agent can slide along walls).
    """
    p = p.unsqueeze(-2)  # (..., 1, 2)
    d = q.unsqueeze(-2) - p
    lo, hi = rects[:, :2], rects[:, 2:]  # (R, 2)
    flat = d.abs() < _EPS
    safe_d = torch.where(flat, torch.ones_like(d), d)
    t1 = (lo - p) / safe_d
    t2 = (hi - p) / safe_d
    inside_slab = (p > lo + _EPS) & (p < hi - _EPS)
    inf = torch.full_like(t1, float("inf"))
    t_lo = torch.where(flat, torch.where(inside_slab, -inf, inf), torch.minimum(t1, t2))
    t_hi = torch.where(flat, torch.where(inside_slab, inf, -inf), torch.maximum(t1, t2))
    enter = t_lo.amax(-1).clamp(min=0.0)
    leave = t_hi.amin(-1).clamp(max=1.0)
    return ~((leave - enter) > _EPS).any(-1)


def convex_corners(walls: torch.Tensor) -> torch.Tensor:
    """Lattice points ``(C, 2)`` with exactly one wall among their four cells."""
    n_rows, n_cols = walls.shape
    w = walls.int()
    count = w[:-1, :-1] + w[:-1, 1:] + w[1:, :-1] + w[1:, 1:]  # lattice points (1..n-1)
    idx = torch.nonzero(count == 1)
    return (idx + 1).float()


class GeodesicDistance:
    """``d(p, q)``: length of the shortest path from ``p`` to ``q`` that stays in free space.

    Built once per maze (``walls (n_rows, n_cols)`` bool); queries are batched:
    ``__call__(p (N, 2), q (N, 2)) -> (N,)``; ``inf`` where either point lies in a wall.
    """

    def __init__(self, walls: torch.Tensor, chunk_elems: int = 4_000_000):
        self.walls = walls
        self.rects = wall_rectangles(walls)
        self.corners = convex_corners(walls)
        self.chunk_elems = chunk_elems
        c = self.corners
        dist = torch.cdist(c, c)
        clear = segments_clear(c.unsqueeze(1).expand(-1, len(c), -1), c.unsqueeze(0).expand(len(c), -1, -1), self.rects)
        graph = torch.where(clear, dist, torch.full_like(dist, float("inf")))
        for k in range(len(c)):  # Floyd-Warshall, one row/column at a time
            graph = torch.minimum(graph, graph[:, k : k + 1] + graph[k : k + 1, :])
        self.corner_dist = graph  # (C, C)

    def _to_corners(self, p: torch.Tensor) -> torch.Tensor:
        """``(N, 2) -> (N, C)`` straight distance to each visible corner, ``inf`` if hidden."""
        c = self.corners
        clear = segments_clear(p.unsqueeze(1).expand(-1, len(c), -1), c.unsqueeze(0).expand(len(p), -1, -1), self.rects)
        d = torch.cdist(p, c)
        return torch.where(clear, d, torch.full_like(d, float("inf")))

    def __call__(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        p = torch.as_tensor(p, dtype=torch.float32).reshape(-1, 2)
        q = torch.as_tensor(q, dtype=torch.float32).reshape(-1, 2)
        if p.shape != q.shape:
            raise ValueError(f"p and q must hold the same number of points, got {tuple(p.shape)} and {tuple(q.shape)}")
        n_c = max(len(self.corners), 1)
        per = max(1, self.chunk_elems // (n_c * max(n_c, len(self.rects))))
        out = [self._query(p[i : i + per], q[i : i + per]) for i in range(0, len(p), per)]
        return torch.cat(out) if out else torch.zeros(0)

    def _query(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        direct = torch.where(
            segments_clear(p, q, self.rects), (p - q).norm(dim=-1), torch.full((len(p),), float("inf"))
        )
        if len(self.corners):
            pa = self._to_corners(p)  # (N, C)
            qb = self._to_corners(q)
            via_b = (pa.unsqueeze(-1) + self.corner_dist.unsqueeze(0)).amin(1)  # (N, C): p ~> b
            direct = torch.minimum(direct, (via_b + qb).amin(-1))
        blocked = ~(is_free(self.walls, p) & is_free(self.walls, q))
        return torch.where(blocked, torch.full_like(direct, float("inf")), direct)
