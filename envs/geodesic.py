"""Exact geodesic (shortest collision-free path) distances in a grid maze.

Shortest paths around polygonal walls bend only at convex wall corners, so the distance is
computed on a visibility graph: corner-to-corner distances once (Floyd-Warshall), then for a
query pair the direct segment if it is clear, else the best ``p -> corner a ~> corner b -> q``.
Every step is a batched array operation over pairs, corners and wall rectangles. The arrays are
NumPy's (float64) inside and torch at the interface: a maze has a few rectangles and corners,
and the planners ask for a few dozen pairs at a time, where each torch operation's fixed cost
dominated (``bench/geodesic_speed.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from envs.grid_maze import wall_rectangles

_EPS = 1e-6


def _np(x) -> np.ndarray:
    return (x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64))


def _clear(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``segments_clear`` on arrays: ``p, q (..., 2)``, the rectangles' corners ``lo, hi (R, 2)``.

    Slab test, both axes at once, laid out ``(2, R, M)`` with the M segments last: NumPy is slow on short
    last axes, and on small batches each operation's fixed cost is what counts."""
    shape = p.shape[:-1] if p.shape == q.shape else np.broadcast_shapes(p.shape[:-1], q.shape[:-1])
    if p.shape != q.shape:
        p, q = np.broadcast_to(p, (*shape, 2)), np.broadcast_to(q, (*shape, 2))
    a = p.reshape(-1, 2).T[:, None]  # (2, 1, M)
    d = q.reshape(-1, 2).T[:, None] - a
    flat = np.abs(d) < _EPS
    has_flat = flat.any()
    safe_d = np.where(flat, 1.0, d) if has_flat else d
    lo_t, hi_t = lo.T[:, :, None], hi.T[:, :, None]  # (2, R, 1)
    t1, t2 = (lo_t - a) / safe_d, (hi_t - a) / safe_d  # (2, R, M)
    t_lo, t_hi = np.minimum(t1, t2), np.maximum(t1, t2)
    if has_flat:  # parallel to an axis: inside that slab for all t, or never
        inside_slab = (a > lo_t + _EPS) & (a < hi_t - _EPS)
        t_lo = np.where(flat, np.where(inside_slab, -np.inf, np.inf), t_lo)
        t_hi = np.where(flat, np.where(inside_slab, np.inf, -np.inf), t_hi)
    enter = np.maximum(np.maximum(t_lo[0], 0.0), t_lo[1])
    leave = np.minimum(np.minimum(t_hi[0], 1.0), t_hi[1])
    return np.asarray(~((leave - enter) > _EPS).any(0)).reshape(shape)


def segments_clear(p: torch.Tensor, q: torch.Tensor, rects: torch.Tensor) -> torch.Tensor:
    """True where segment ``p -> q`` enters no wall interior. ``p, q (..., 2)``, ``rects (R, 4)``.

    Touching a wall's edge or corner is allowed (the point agent can slide along walls).
    """
    r = _np(rects).reshape(-1, 4)
    return torch.from_numpy(_clear(_np(p), _np(q), r[:, :2], r[:, 2:]))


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


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt((x * x).sum(-1))


class GeodesicDistance:
    """``d(p, q)``: length of the shortest path from ``p`` to ``q`` that stays in free space.

    Built once per maze (``walls (n_rows, n_cols)`` bool); queries are batched:
    ``__call__(p (N, 2), q (N, 2)) -> (N,)``; ``inf`` where either point lies in a wall.
    ``corner_margin > 0`` routes paths that far off the wall corners (slightly longer than the exact
    distance, but every path point is strictly inside free space): what an agent that follows the
    path (``next_waypoint``, ``walk``) needs. Results are float32 CPU tensors.
    """

    def __init__(self, walls: torch.Tensor, chunk_elems: int = 4_000_000, corner_margin: float = 0.0):
        self.walls = walls
        self.rects = wall_rectangles(walls)
        self.corners = convex_corners(walls, corner_margin)
        self.chunk_elems = chunk_elems
        self._walls = walls.cpu().numpy().astype(bool)
        r = self.rects.double().numpy()
        self._lo, self._hi = r[:, :2], r[:, 2:]
        c = self._c = self.corners.double().numpy().reshape(-1, 2)
        dist = _norm(c[:, None] - c[None])
        graph = np.where(_clear(np.broadcast_to(c[:, None], dist.shape + (2,)), np.broadcast_to(c[None], dist.shape + (2,)),
                                self._lo, self._hi), dist, np.inf)
        self._hop = np.where(np.eye(len(c), dtype=bool) | (dist < 1e-4), np.inf, graph)  # (C, C) corner -> other visible corner
        for k in range(len(c)):  # Floyd-Warshall, one row/column at a time
            graph = np.minimum(graph, graph[:, k : k + 1] + graph[k : k + 1, :])
        self._corner_dist = graph  # (C, C)
        self.corner_dist = torch.from_numpy(graph).float()

    # -- arrays inside ---------------------------------------------------------------------
    def _free(self, p: np.ndarray) -> np.ndarray:
        n_rows, n_cols = self._walls.shape
        cell = np.floor(p).astype(np.int64)
        inside = (cell[..., 0] >= 0) & (cell[..., 0] < n_rows) & (cell[..., 1] >= 0) & (cell[..., 1] < n_cols)
        r, c = np.minimum(np.maximum(cell[..., 0], 0), n_rows - 1), np.minimum(np.maximum(cell[..., 1], 0), n_cols - 1)
        return inside & ~self._walls[r, c]

    def _to_corners(self, p: np.ndarray) -> np.ndarray:
        """``(N, 2) -> (N, C)`` straight distance to each visible corner, ``inf`` if hidden."""
        c = self._c
        shape = (len(p), len(c), 2)
        clear = _clear(np.broadcast_to(p[:, None], shape), np.broadcast_to(c[None], shape), self._lo, self._hi)
        return np.where(clear, _norm(p[:, None] - c[None]), np.inf)

    def _corners_to(self, q: np.ndarray) -> np.ndarray:
        """``(N, 2) -> (N, C)``: path length from each corner to ``q``."""
        return (self._corner_dist[None] + self._to_corners(q)[:, None]).min(-1)

    def _query(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        direct = np.where(_clear(p, q, self._lo, self._hi), _norm(p - q), np.inf)
        if len(self._c):
            pa, qb = np.split(self._to_corners(np.concatenate([p, q])), 2)  # (N, C) each
            via_b = (pa[:, :, None] + self._corner_dist[None]).min(1)  # (N, C): p ~> b
            direct = np.minimum(direct, (via_b + qb).min(-1))
        return np.where(self._free(p) & self._free(q), direct, np.inf)

    def _sight(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """From each ``p (N, 2)`` to its ``q`` and to every corner: segment clear and straight length, ``(N, 1 + C)`` each."""
        targets = np.concatenate([q[:, None], np.broadcast_to(self._c[None], (len(p), len(self._c), 2))], 1)  # (N, 1 + C, 2)
        return _clear(np.broadcast_to(p[:, None], targets.shape), targets, self._lo, self._hi), _norm(targets - p[:, None])

    def _first_hop(self, p: np.ndarray, q: np.ndarray, to_q: np.ndarray, skip: float) -> tuple[np.ndarray, np.ndarray]:
        """The next waypoint from ``p`` toward ``q`` ``(N, 2)`` and which corner it is ``(N,)`` (-1: ``q`` itself)."""
        clear, dist = self._sight(p, q)
        pa = np.where(clear[:, 1:] & (dist[:, 1:] >= skip), dist[:, 1:], np.inf)
        best = np.where(clear[:, 0], -1, (pa + to_q).argmin(-1))
        return np.where(clear[:, :1], q, self._c[best.clip(0)]), best

    def _start(self, p: np.ndarray, q: np.ndarray, skip: float):
        """What a walk from ``p`` to ``q`` needs, from one visibility test of both ends (p to q and the
        corners, q to the corners): ``q_to_c (N, C)`` straight distance from q to each corner it sees
        (inf if hidden), ``to_q (N, C)`` path length from each corner to q, and the first waypoint
        ``w (N, 2)`` from p and which corner it is ``at (N,)`` (-1: q), and whether a path joins p and q
        ``(N,)`` (both free, and q in sight or a corner in sight that leads to q). The maze has corners."""
        n, n_c = len(p), len(self._c)
        c = np.broadcast_to(self._c[None], (n, n_c, 2))
        starts = np.concatenate([np.broadcast_to(p[:, None], (n, 1 + n_c, 2)), np.broadcast_to(q[:, None], (n, n_c, 2))], 1)
        ends = np.concatenate([q[:, None], c, c], 1)  # (N, 1 + 2C, 2): p -> q, p -> corners, q -> corners
        clear = _clear(starts, ends, self._lo, self._hi)
        dist = _norm(ends - starts)
        q_to_c = np.where(clear[:, 1 + n_c :], dist[:, 1 + n_c :], np.inf)
        to_q = (self._corner_dist[None] + q_to_c[:, None]).min(-1)
        sees = clear[:, 1 : 1 + n_c]
        pa = np.where(sees & (dist[:, 1 : 1 + n_c] >= skip), dist[:, 1 : 1 + n_c], np.inf)
        at = np.where(clear[:, 0], -1, (pa + to_q).argmin(-1))
        joined = (clear[:, 0] | (sees & np.isfinite(to_q)).any(-1)) & self._free(p) & self._free(q)
        return q_to_c, to_q, np.where(clear[:, :1], q, self._c[at.clip(0)]), at, joined

    def _to_goals(self, p: np.ndarray, goals: WalkGoals) -> np.ndarray:
        """``(N,)`` path length from each ``p (N, 2)`` to the goals of an earlier walk, whose corner
        distances ``to_q`` are reused: one visibility test, from p to q and the corners."""
        q = goals.q
        if goals.to_q is None:  # no corners: the straight segment or nothing
            d = np.where(_clear(p, q, self._lo, self._hi), _norm(p - q), np.inf)
        else:
            clear, dist = self._sight(p, q)
            dist = np.where(clear, dist, np.inf)
            d = np.minimum(dist[:, 0], (dist[:, 1:] + goals.to_q).min(-1))
        return np.where(self._free(p) & self._free(q), d, np.inf)

    # -- torch at the interface -------------------------------------------------------------
    def __call__(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        p, q = _np(p).reshape(-1, 2), _np(q).reshape(-1, 2)
        if p.shape != q.shape:
            raise ValueError(f"p and q must hold the same number of points, got {tuple(p.shape)} and {tuple(q.shape)}")
        n_c = max(len(self._c), 1)
        per = max(1, self.chunk_elems // (n_c * max(n_c, len(self._lo))))
        out = [self._query(p[i : i + per], q[i : i + per]) for i in range(0, len(p), per)]
        return torch.from_numpy(np.concatenate(out)).float() if out else torch.zeros(0)

    def next_waypoint(self, p: torch.Tensor, q: torch.Tensor, skip: float = 1e-4) -> torch.Tensor:
        """First point after ``p`` on the shortest path ``p -> q``: ``q`` itself where it is in
        sight, else the first corner. ``(N, 2), (N, 2) -> (N, 2)``; corners within ``skip`` of ``p``
        are passed (the path is already there)."""
        if not len(self._c):
            return q.clone()
        p2, q2 = _np(p), _np(q)
        return torch.from_numpy(self._first_hop(p2, q2, self._corners_to(q2), skip)[0]).float()

    def walk(self, p: torch.Tensor, q: torch.Tensor, length: torch.Tensor | float, info: bool = False):
        """The point ``length`` along the shortest path from ``p`` toward ``q`` (``q`` if the path is
        shorter). ``(N, 2), (N, 2), (N,) | float -> (N, 2)``.

        ``info=True`` also returns the ``WalkGoals`` handle that ``distance_to`` takes to measure other
        points to the same ``q`` (what the walk computed for q is not computed again), which also says
        where a path joins p and q."""
        cur, q2 = _np(p).copy(), _np(q)
        left = np.broadcast_to(_np(length), (len(cur),)).copy()
        if len(self._c):
            q_to_c, to_q, w, at, joined = self._start(cur, q2, 1e-4)  # the one visibility test: the path's later hops
            rows = np.arange(len(cur))                            # start at corners, whose visibility is precomputed
        else:
            w, at, to_q = q2, np.full(len(cur), -1), None
            joined = _clear(cur, q2, self._lo, self._hi) & self._free(cur) & self._free(q2)
        for _ in range(len(self._c) + 1):
            active = left > 0
            if not active.any():
                break
            seg = _norm(w - cur)
            frac = np.where(seg > left, left / np.maximum(seg, 1e-12), 1.0)
            cur = np.where(active[:, None], cur + (w - cur) * frac[:, None], cur)
            left = np.where(active & (at >= 0), left - seg, 0.0)
            if not (left > 0).any():
                break
            a = at.clip(0)  # from corner a: q if it sees q, else the visible corner that leaves the shortest path
            sees_q = np.isfinite(q_to_c[rows, a])
            nxt = (self._hop[a] + to_q).argmin(-1)
            at = np.where(sees_q, -1, nxt)
            w = np.where(sees_q[:, None], q2, self._c[nxt])
        out = torch.from_numpy(cur).float()
        return (out, WalkGoals(q2, to_q, joined)) if info else out

    def distance_to(self, p: torch.Tensor, goals: WalkGoals) -> torch.Tensor:
        """``d(p, q) (N,)`` (float64) for ``p (N, 2)`` and the goals ``q`` of an earlier ``walk(..., info=True)``."""
        return torch.from_numpy(self._to_goals(_np(p).reshape(-1, 2), goals))


class WalkGoals(NamedTuple):
    """The goals of a ``GeodesicDistance.walk`` (``q (N, 2)``) with each corner's path length to its
    goal (``to_q (N, C)``; None in a maze without corners), for ``distance_to``; ``joined (N,)``: a path
    joins the walk's start and its goal (else the walk went nowhere real)."""

    q: np.ndarray
    to_q: np.ndarray | None
    joined: np.ndarray
