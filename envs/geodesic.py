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


def convex_corners(walls: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Lattice points ``(C, 2)`` with exactly one wall among their four cells.

    ``margin > 0`` moves each corner that far (per axis) away from its wall cell, into free space.
    """
    w = walls.int()
    quads = (w[:-1, :-1], w[:-1, 1:], w[1:, :-1], w[1:, 1:])  # lattice points (1..n-1)
    count = sum(quads)
    idx = torch.nonzero(count == 1)
    corners = (idx + 1).float()
    if margin > 0 and len(idx):
        r, c = idx[:, 0], idx[:, 1]
        # which of the four cells is the wall: (-1, -1), (-1, +1), (+1, -1), (+1, +1) as seen from the corner
        side = torch.tensor([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])
        which = torch.stack([q[r, c] for q in quads], -1).float().argmax(-1)
        corners = corners - margin * side[which]
    return corners


class GeodesicDistance:
    """``d(p, q)``: length of the shortest path from ``p`` to ``q`` that stays in free space.

    Built once per maze (``walls (n_rows, n_cols)`` bool); queries are batched:
    ``__call__(p (N, 2), q (N, 2)) -> (N,)``; ``inf`` where either point lies in a wall.
    ``corner_margin > 0`` routes paths that far off the wall corners (slightly longer than the exact
    distance, but every path point is strictly inside free space): what an agent that follows the
    path (``next_waypoint``, ``walk``) needs.
    """

    def __init__(self, walls: torch.Tensor, chunk_elems: int = 4_000_000, corner_margin: float = 0.0):
        self.walls = walls
        self.rects = wall_rectangles(walls)
        self.corners = convex_corners(walls, corner_margin)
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
            pa, qb = self._to_corners(torch.cat([p, q])).split(len(p))  # (N, C) each
            via_b = (pa.unsqueeze(-1) + self.corner_dist.unsqueeze(0)).amin(1)  # (N, C): p ~> b
            direct = torch.minimum(direct, (via_b + qb).amin(-1))
        blocked = ~(is_free(self.walls, p) & is_free(self.walls, q))
        return torch.where(blocked, torch.full_like(direct, float("inf")), direct)

    def _corners_to(self, q: torch.Tensor) -> torch.Tensor:
        """``(N, 2) -> (N, C)``: path length from each corner to ``q``."""
        return (self.corner_dist.unsqueeze(0) + self._to_corners(q).unsqueeze(1)).amin(-1)

    def next_waypoint(self, p: torch.Tensor, q: torch.Tensor, skip: float = 1e-4,
                      corners_to_q: torch.Tensor | None = None) -> torch.Tensor:
        """First point after ``p`` on the shortest path ``p -> q``: ``q`` itself where it is in
        sight, else the first corner. ``(N, 2), (N, 2) -> (N, 2)``; corners within ``skip`` of ``p``
        are passed (the path is already there). ``corners_to_q``: ``_corners_to(q)``, if the caller
        keeps it."""
        if not len(self.corners):
            return q.clone()
        targets = torch.cat([q.unsqueeze(1), self.corners.unsqueeze(0).expand(len(p), -1, -1)], 1)  # (N, 1 + C, 2)
        clear = segments_clear(p.unsqueeze(1).expand_as(targets), targets, self.rects)
        dist = (targets - p.unsqueeze(1)).norm(dim=-1)
        pa = torch.where(clear[:, 1:] & (dist[:, 1:] >= skip), dist[:, 1:], torch.full_like(dist[:, 1:], float("inf")))
        to_q = self._corners_to(q) if corners_to_q is None else corners_to_q
        best = (pa + to_q).argmin(-1)
        return torch.where(clear[:, :1], q, self.corners[best])

    def walk(self, p: torch.Tensor, q: torch.Tensor, length: torch.Tensor | float) -> torch.Tensor:
        """The point ``length`` along the shortest path from ``p`` toward ``q`` (``q`` if the path is
        shorter). ``(N, 2), (N, 2), (N,) | float -> (N, 2)``."""
        cur = p.clone()
        left = torch.as_tensor(length, dtype=p.dtype, device=p.device).expand(len(p)).clone()
        to_q = self._corners_to(q) if len(self.corners) else None
        for _ in range(len(self.corners) + 1):
            active = left > 0
            if not bool(active.any()):
                break
            w = self.next_waypoint(cur, q, corners_to_q=to_q)
            seg = (w - cur).norm(dim=-1)
            frac = torch.where(seg > left, left / seg.clamp(min=1e-12), torch.ones_like(seg))
            nxt = cur + (w - cur) * frac.unsqueeze(-1)
            cur = torch.where(active.unsqueeze(-1), nxt, cur)
            at_q = (w == q).all(-1)
            left = torch.where(active & ~at_q, left - seg, torch.zeros_like(left))
        return cur
